"""The edit penalty: a regulariser against the original table, so that search prefers the smaller repair."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import plain
from rlqopt.cleaning.quality.base import CellMask, QualityFunction, Separability
from rlqopt.cleaning.textdist import edit_cost


@dataclass(frozen=True, eq=False)
class EditPenalty(QualityFunction):
    """Regulariser: 1 minus the mean normalised edit cost of the changes made to `reference`.

    A deleted row costs 1, like one fully rewritten cell. Cells are compared as
    one object array (no per-row Python), and Levenshtein runs only on the
    cells that changed.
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
        if df.index.equals(self.reference.index):
            ref, deleted = self._values, 0
        else:
            kept = self.reference.index.get_indexer(df.index)
            if (kept < 0).any():
                raise ValueError("edit penalty: the frame holds rows that are not in its reference")
            ref, deleted = self._values[kept], len(self.reference) - len(kept)
        now = df[self.reference.columns].to_numpy(dtype=object)
        changed = ref != now
        if changed.any():
            changed &= ~(pd.isna(ref) & pd.isna(now))
        total = float(deleted)
        if changed.any():
            total += sum(edit_cost(plain(a), plain(b)) for a, b in zip(ref[changed], now[changed], strict=True))
        return total

    def score(self, df: pd.DataFrame) -> float:
        return 1.0 - min(1.0, self.cost(df) / max(len(self.reference), 1))

    def violations(self, df: pd.DataFrame) -> CellMask:
        return {}
