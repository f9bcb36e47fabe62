"""The edit penalty: a regulariser against the original table, so that search prefers the smaller repair."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import plain
from rlqopt.cleaning.quality.base import CellMask, Change, QualityFunction, Scored, Separability
from rlqopt.cleaning.textdist import edit_cost


@dataclass(frozen=True, eq=False)
class EditPenalty(QualityFunction):
    """Regulariser: 1 minus the mean normalised edit cost of the changes made to `reference`.

    A deleted row costs 1, like one fully rewritten cell. Cells are compared a
    column at a time as object arrays (no per-row Python), and Levenshtein runs
    only on the cells that changed.
    """

    reference: pd.DataFrame = field(repr=False)
    name: str = "edit_penalty"
    separability: Separability = "cell"
    _values: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_values", self.reference.to_numpy(dtype=object))

    def attributes(self) -> tuple[str, ...]:
        return tuple(self.reference.columns)

    def restrict(self, index: pd.Index) -> EditPenalty:
        return EditPenalty(self.reference.loc[index], self.name)

    def cost(self, df: pd.DataFrame) -> float:
        return self._costs(df, None, None)[0]

    def score(self, df: pd.DataFrame) -> float:
        return self.rescore(df).value

    def rescore(self, df: pd.DataFrame, before: Scored | None = None, change: Change | None = None) -> Scored:
        """The score, keeping each column's per-cell costs: a step rewrites one column of a few rows, and only
        those cells are costed again (where rows were deleted, every cell is)."""
        cost, costs = self._costs(df, before, change)
        return Scored(1.0 - min(1.0, cost / max(len(self.reference), 1)), memo=costs)

    def _costs(
        self, df: pd.DataFrame, before: Scored | None, change: Change | None
    ) -> tuple[float, tuple[np.ndarray, ...]]:
        if df.index.equals(self.reference.index):
            ref, deleted = self._values, 0
        else:
            kept = self.reference.index.get_indexer(df.index)
            if (kept < 0).any():
                raise ValueError("edit penalty: the frame holds rows that are not in its reference")
            ref, deleted = self._values[kept], len(self.reference) - len(kept)
        costs = []
        for j, col in enumerate(self.reference.columns):
            if before is None or change is None or before.memo is None:
                costs.append(_cell_costs(ref[:, j], df[col]))
            elif col not in change.columns:
                costs.append(before.memo[j])
            elif change.rows is None:
                costs.append(_cell_costs(ref[:, j], df[col]))
            else:
                rows = np.flatnonzero(change.rows)
                column = before.memo[j].copy()
                column[rows] = _cell_costs(ref[rows, j], df[col].iloc[rows])
                costs.append(column)
        return float(deleted) + sum(float(c.sum()) for c in costs), tuple(costs)

    def violations(self, df: pd.DataFrame) -> CellMask:
        return {}


def _cell_costs(ref: np.ndarray, column: pd.Series) -> np.ndarray:
    """Each cell's edit cost against the reference's; Levenshtein only where they differ."""
    now = column.to_numpy(dtype=object)
    out = np.zeros(len(now))
    changed = ref != now
    if changed.any():
        changed &= ~(pd.isna(ref) & pd.isna(now))
    if changed.any():
        out[changed] = [edit_cost(plain(a), plain(b)) for a, b in zip(ref[changed], now[changed], strict=True)]
    return out
