"""The program optimiser: inline data-dependent literals and drop steps that cannot change anything.

Fusion itself happens in `cleaning.compile`, which needs only the program; this
pass needs the table state each step will see, so it replays the program on a
DataFrame. The result is what the SQL should run: every step row-local, with
its literals fixed.
"""

from __future__ import annotations

import pandas as pd

from rlqopt.cleaning.program import Program
from rlqopt.cleaning.transformations import FindReplace, Transformation


def _is_noop(step: Transformation) -> bool:
    return isinstance(step, FindReplace) and step.old == step.new


def optimise(program: Program, df: pd.DataFrame | None = None) -> Program:
    """Inline `Default` statistics and `MergeDuplicates` decisions against `df`, and drop no-op steps.

    Without `df` only the data-independent rewrites apply (`Default` then
    compiles to a scalar subquery; a merge cannot compile).
    """
    steps: list[Transformation] = []
    state = df
    for step in program:
        if _is_noop(step):
            continue
        if state is None:
            steps.append(step)
            continue
        literal = step.inline(state)
        if _is_noop(literal):
            continue
        after, touched = literal.applied(state)
        if touched is not None and not touched.any():
            continue
        steps.append(literal)
        state = after
    return Program(tuple(steps))
