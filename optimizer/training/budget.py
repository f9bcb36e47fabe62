"""A latency training's time budget, shared by the phases that execute queries.

Those phases run in order (observe cardinalities, fine-tune plans, measure the hint-set arms), and each of them
alone could use up any budget: one deadline for all of them left the arm model untrained whenever plan
fine-tuning reached it first (JOB at 90 s: no arm executed in any fold, so nothing was served). So each phase
gets an equal share of what is left among the phases still to run, and what one leaves unused passes on. A phase
checks its deadline only before each query and may run over (a last slow query, fine-tuning's gradient steps
after its executions), so each phase also gets at least half of an equal share of the whole budget: the last
phase still runs after an overrun, and the training may then take up to half the budget longer. Only these
phases spend it: pre-training on the cost model is CPU work that no execution waits for.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field


@dataclass
class ExecutionBudget:
    left_s: float | None  # None: no budget
    phases: int  # executing phases still to run
    clock: Callable[[], float] = time.monotonic
    _floor_s: float = field(init=False, default=0.0)  # half an equal share of the whole budget

    def __post_init__(self) -> None:
        if self.left_s is not None:
            self._floor_s = self.left_s / max(self.phases, 1) / 2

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
            yield began + max(self.left_s / max(self.phases, 1), self._floor_s)
        finally:
            self.left_s = max(0.0, self.left_s - (self.clock() - began))
            self.phases = max(self.phases - 1, 0)
