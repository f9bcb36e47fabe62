"""Rows whose left-hand side names another group than the one their values fit (`cleaning.determinants`).

The rows are found once, on the table as given, and each is stated as a
condition on its own values; a row stops counting once its key is repaired
(or anything else in the condition changes). The blame is on the key column
alone, so only the key's repair is proposed for it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import Cond, Screen
from rlqopt.cleaning.quality.base import CellMask, Change, CountingQuality, Scored, counted
from rlqopt.connectors import quote_qualified
from rlqopt.connectors.base import Dialect


@dataclass(frozen=True, eq=False)
class Misplaced(CountingQuality):
    """The rows matching one of `conds` (conditions on the key and right-hand values), blamed on `keys`."""

    keys: tuple[str, ...]
    conds: tuple[Cond, ...]
    groups: tuple[tuple[Cond, ...], ...] = ()  # per condition: the groups its rows are in and would join
    name: str = ""
    blame: tuple[str, ...] = ()  # per condition, the one column it blames (default: every key)

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", f"misplaced({','.join(self.keys)})")

    def attributes(self) -> tuple[str, ...]:
        return self._attributes

    @cached_property
    def _attributes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(c for cond in self.conds for c in sorted(cond.columns())))

    @cached_property
    def _screen(self) -> Screen:
        return Screen(self.conds)

    def matching(self, df: pd.DataFrame) -> np.ndarray:
        return self._screen.any(df)

    def count(self, df: pd.DataFrame) -> float:
        return float(self.matching(df).sum())

    def score(self, df: pd.DataFrame) -> float:
        return self.rescore(df).value

    def rescore(self, df: pd.DataFrame, before: Scored | None = None, change: Change | None = None) -> Scored:
        """The score, keeping the mask of matching rows: where a change names its rows, only those are screened
        again. The conditions number in the hundreds (one per rare value), each reading a few columns, so
        together they read every column, and the search re-scores this term after every step."""
        return counted(self, df, self._screen.any, before, change)

    def violations(self, df: pd.DataFrame) -> CellMask:
        if not self.blame:
            bad = self.matching(df)
            return {k: bad for k in self.keys}
        out = {k: np.zeros(len(df), dtype=bool) for k in self.keys}
        for i, rows in self._screen.each(df).items():
            out[self.blame[i]] |= rows
        return out

    def blocks(self, df: pd.DataFrame) -> list[np.ndarray]:
        """Per misplaced row still matching, its rows with the whole of both groups: searched alone, the rows
        would be scattered members of other FDs' groups, whose repairs would read a few rows as a group."""
        out = []
        for i, rows in sorted(self._screen.each(df).items()):
            for group in self.groups[i] if self.groups else ():
                rows = rows | group.evaluate(df)
            out.append(np.flatnonzero(rows))
        return out

    def count_sql(self, table: str, dialect: Dialect) -> str:
        where = " OR ".join(f"({cond.to_sql(dialect)})" for cond in self.conds) or "FALSE"
        return f"SELECT count(*) FROM {quote_qualified(table)} WHERE {where}"
