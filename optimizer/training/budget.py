"""A latency training's time budget, shared by the phases that execute queries.

Those phases run in order (observe cardinalities, fine-tune plans, measure the hint-set arms), and each of them
alone could use up any budget: one deadline for all of them left the arm model untrained whenever plan
fine-tuning reached it first (JOB at 90 s: no arm executed in any fold, so nothing was served). So each phase
gets an equal share of what is left among the phases still to run, and what one leaves unused passes on. Only
these phases spend it: pre-training on the cost model is CPU work that no execution waits for.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass


@dataclass
class ExecutionBudget:
    left_s: float | None  # None: no budget
    phases: int  # executing phases still to run
    clock: Callable[[], float] = time.monotonic

    @contextmanager
    def phase(self) -> Iterator[float | None]:
        """The deadline (a `clock` value) of the next phase, which runs inside the block; None without a budget.

        A phase may finish its last query past the deadline; the overrun comes out of the later phases' shares.
        """
        if self.left_s is None:
            yield None
            return
        began = self.clock()
        try:
            yield began + self.left_s / max(self.phases, 1)
        finally:
            self.left_s = max(0.0, self.left_s - (self.clock() - began))
            self.phases = max(self.phases - 1, 0)
