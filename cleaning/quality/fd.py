"""Functional dependencies: per left-hand-side group, the rows outside the group's most common right-hand value.

That count is the fewest cells that must change for the FD to hold, and it
falls by one for every minority cell repaired, which gives greedy search a
smooth signal. A row with a missing cell (NULL or empty,
`cleaning.expr.missing`) in the FD's attributes forms no group: a missing
value is no evidence for or against the rule.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import missing, present_sql
from rlqopt.cleaning.quality.base import CellMask, CountingQuality, Separability
from rlqopt.connectors import quote_ident, quote_qualified
from rlqopt.connectors.base import Dialect


def _codes(columns: Sequence[np.ndarray]) -> tuple[np.ndarray, int]:
    """One integer per row identifying its combination of values in `columns` (equal-length arrays)."""
    codes = np.zeros(len(columns[0]), dtype=np.int64)
    size = 1
    for values in columns:
        c, uniques = pd.factorize(values, use_na_sentinel=False)
        codes = codes * (len(uniques) + 1) + c
        size *= len(uniques) + 1
        if size > 2**40:
            codes, u = pd.factorize(codes)
            size = len(u)
    if len(columns) > 1:
        codes, u = pd.factorize(codes)
        size = len(u)
    return codes, size


@dataclass(frozen=True)
class Groups:
    """An FD's left-hand-side groups, as integer codes: what its count, its violations and the estimate of
    how far the data supports it (`cleaning.confidence`) are all read from."""

    rows: np.ndarray  # positions in the frame of the rows with every attribute present
    keys: np.ndarray  # each such row's group
    pair_key: np.ndarray  # one entry per distinct (group, right-hand value): the group
    pair_value: np.ndarray  # ... the right-hand value's code
    pair_count: np.ndarray  # ... how many rows hold it
    distinct: np.ndarray  # per group: its number of distinct right-hand values


@dataclass(frozen=True, eq=False)
class FunctionalDependency(CountingQuality):
    lhs: tuple[str, ...]
    rhs: str
    name: str = ""
    separability: Separability = "pair"

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", f"{','.join(self.lhs)} ⇒ {self.rhs}")

    def attributes(self) -> tuple[str, ...]:
        return (*self.lhs, self.rhs)

    def groups(self, df: pd.DataFrame) -> Groups:
        """The FD's left-hand-side groups over the rows with every attribute present."""
        series = {col: df[col] for col in self.attributes()}
        known = np.ones(len(df), dtype=bool)
        for s in series.values():
            known &= ~missing(s)
        rows = np.flatnonzero(known)
        every = len(rows) == len(df)
        values = {col: s.to_numpy() if every else s.to_numpy()[rows] for col, s in series.items()}
        keys, n_keys = _codes([values[col] for col in self.lhs])
        y, ys = pd.factorize(values[self.rhs], use_na_sentinel=False)
        pair = keys * (len(ys) + 1) + y
        uniq, counts = np.unique(pair, return_counts=True)
        key_of = uniq // (len(ys) + 1)
        return Groups(rows, keys, key_of, uniq % (len(ys) + 1), counts, np.bincount(key_of, minlength=n_keys))

    def count(self, df: pd.DataFrame) -> float:
        g = self.groups(df)
        if len(g.rows) == 0:
            return 0.0
        top = np.zeros(int(g.keys.max()) + 1, dtype=np.int64)
        np.maximum.at(top, g.pair_key, g.pair_count)
        return float(len(g.rows) - top.sum())

    def violations(self, df: pd.DataFrame) -> CellMask:
        g = self.groups(df)
        if len(g.rows) == 0:
            return {}
        bad = np.zeros(len(df), dtype=bool)
        bad[g.rows] = g.distinct[g.keys] > 1
        return {col: bad for col in self.attributes()}

    def violating_groups(self, df: pd.DataFrame) -> list[np.ndarray]:
        """Row positions of each left-hand-side group that holds more than one right-hand value."""
        g = self.groups(df)
        if len(g.rows) == 0:
            return []
        bad = np.flatnonzero(g.distinct > 1)
        order = np.argsort(g.keys, kind="stable")
        sorted_keys = g.keys[order]
        return [
            g.rows[order[np.searchsorted(sorted_keys, k) : np.searchsorted(sorted_keys, k, side="right")]] for k in bad
        ]

    def count_sql(self, table: str, dialect: Dialect) -> str:
        lhs = ", ".join(quote_ident(c) for c in self.lhs)
        rhs = quote_ident(self.rhs)
        known = " AND ".join(present_sql(quote_ident(c)) for c in self.attributes())
        # the count's alias must not be an attribute's name: DuckDB compares names ignoring case
        taken = {a.lower() for a in self.attributes()}
        c = next(f"c{'_' * i}" for i in range(len(taken) + 1) if f"c{'_' * i}" not in taken)
        return (
            f"SELECT coalesce(sum(n - m), 0) FROM (SELECT sum({c}) AS n, max({c}) AS m FROM "
            f"(SELECT {lhs}, {rhs}, count(*) AS {c} FROM {quote_qualified(table)} WHERE {known} "
            f"GROUP BY {lhs}, {rhs}) g GROUP BY {lhs}) h"
        )


def parse_fd(text: str) -> FunctionalDependency:
    """Parse ``A ⇒ B`` or ``A,B => C``; ValueError names the bad part."""
    for arrow in ("⇒", "=>", "->"):
        if arrow in text:
            left, _, right = text.partition(arrow)
            break
    else:
        raise ValueError(f"malformed FD {text!r}: expected 'A[,B...] ⇒ C'")
    lhs = tuple(a.strip() for a in left.split(","))
    rhs = right.strip()
    if not rhs or "," in rhs or not all(lhs) or any(arrow in rhs for arrow in ("⇒", "=>", "->")):
        raise ValueError(f"malformed FD {text!r}: expected 'A[,B...] ⇒ C' with one attribute on the right")
    if rhs in lhs:
        raise ValueError(f"trivial FD {text!r}: {rhs!r} is on both sides")
    return FunctionalDependency(lhs, rhs)
