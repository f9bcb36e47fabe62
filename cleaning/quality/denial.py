"""Denial constraints: ordered pairs of rows that must not satisfy a conjunction of predicates.

A constraint of only equalities plus one inequality on the same attribute
is an FD, and is scored by `FunctionalDependency` so that the two spellings
of one rule mean the same thing (and search can block it by groups rather
than by pairs).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import missing, present_sql
from rlqopt.cleaning.quality.base import CellMask, CountingQuality, QualityFunction, Separability
from rlqopt.cleaning.quality.fd import FunctionalDependency
from rlqopt.connectors import quote_ident, quote_qualified
from rlqopt.connectors.base import Dialect

_DC_OPS = {"EQ": "=", "IQ": "<>", "LT": "<", "GT": ">", "LTE": "<=", "GTE": ">="}
_STRICT = {"IQ", "LT", "GT"}


@dataclass(frozen=True)
class Predicate:
    op: str
    left: str
    right: str


@dataclass(frozen=True, eq=False)
class DenialConstraint(CountingQuality):
    """``not (t1 & t2 & P1 & ...)``: no ordered pair of distinct rows may satisfy all predicates.

    Counts violating ordered pairs (one row may not pair with itself: at least
    one predicate must be strict). A constraint of only equalities plus one
    inequality on the same attribute is an FD and is scored as one, so the two
    spellings of a rule mean the same thing.
    """

    predicates: tuple[Predicate, ...]
    name: str = ""
    separability: Separability = "pair"

    def __post_init__(self) -> None:
        if not self.name:
            text = "&".join(f"{p.op}(t1.{p.left},t2.{p.right})" for p in self.predicates)
            object.__setattr__(self, "name", f"t1&t2&{text}")

    def as_fd(self) -> FunctionalDependency | None:
        same = all(p.left == p.right for p in self.predicates)
        iq = [p for p in self.predicates if p.op == "IQ"]
        eq = [p for p in self.predicates if p.op == "EQ"]
        if same and len(iq) == 1 and len(eq) == len(self.predicates) - 1 and eq:
            return FunctionalDependency(tuple(p.left for p in eq), iq[0].left, name=self.name)
        return None

    def attributes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys([a for p in self.predicates for a in (p.left, p.right)]))

    def violating_pairs(self, df: pd.DataFrame) -> pd.DataFrame:
        """Violating (t1, t2) pairs; a row takes no part on a side where a predicate's attribute is missing."""
        eq = [p for p in self.predicates if p.op == "EQ"]
        rest = [p for p in self.predicates if p.op != "EQ"]
        left = df[list(self.attributes())].reset_index(drop=True).rename(columns=lambda c: f"l_{c}")
        right = df[list(self.attributes())].reset_index(drop=True).rename(columns=lambda c: f"r_{c}")
        left["l__pos"] = np.arange(len(df))
        right["r__pos"] = np.arange(len(df))
        left = left[self._present(df, {p.left for p in self.predicates})]
        right = right[self._present(df, {p.right for p in self.predicates})]
        if eq:
            pairs = left.merge(right, left_on=[f"l_{p.left}" for p in eq], right_on=[f"r_{p.right}" for p in eq])
        else:
            pairs = left.merge(right, how="cross")
        keep = np.ones(len(pairs), dtype=bool)
        for p in rest:
            a, b = pairs[f"l_{p.left}"], pairs[f"r_{p.right}"]
            known = np.asarray(a.notna() & b.notna(), dtype=bool)
            ops = {"IQ": a != b, "LT": a < b, "GT": a > b, "LTE": a <= b, "GTE": a >= b}
            keep &= known & np.asarray(ops[p.op].fillna(False), dtype=bool)
        return pairs[keep]

    @staticmethod
    def _present(df: pd.DataFrame, columns: set[str]) -> np.ndarray:
        keep = np.ones(len(df), dtype=bool)
        for col in columns:
            keep &= ~missing(df[col])
        return keep

    def count(self, df: pd.DataFrame) -> float:
        fd = self.as_fd()
        return fd.count(df) if fd else float(len(self.violating_pairs(df)))

    def violations(self, df: pd.DataFrame) -> CellMask:
        fd = self.as_fd()
        if fd:
            return fd.violations(df)
        pairs = self.violating_pairs(df)
        rows = np.zeros(len(df), dtype=bool)
        rows[pairs["l__pos"].to_numpy()] = True
        rows[pairs["r__pos"].to_numpy()] = True
        return {col: rows for col in self.attributes()}

    def count_sql(self, table: str, dialect: Dialect) -> str:
        fd = self.as_fd()
        if fd:
            return fd.count_sql(table, dialect)
        src = quote_qualified(table)
        conds = " AND ".join(
            f"t1.{quote_ident(p.left)} {_DC_OPS[p.op]} t2.{quote_ident(p.right)}" for p in self.predicates
        )
        known = " AND ".join(
            present_sql(f"{side}.{quote_ident(col)}")
            for side, cols in (("t1", {p.left for p in self.predicates}), ("t2", {p.right for p in self.predicates}))
            for col in sorted(cols)
        )
        return f"SELECT count(*) FROM {src} t1, {src} t2 WHERE {conds} AND {known}"


_DC_ATOM = re.compile(r"^(EQ|IQ|LT|GT|LTE|GTE)\(t1\.([^,()]+),t2\.([^,()]+)\)$")


def parse_dc(text: str) -> DenialConstraint:
    """Parse the HoloClean form ``t1&t2&EQ(t1.A,t2.A)&IQ(t1.B,t2.B)``; ValueError names the bad part."""
    parts = [p.strip() for p in text.strip().split("&")]
    if parts[:2] != ["t1", "t2"]:
        raise ValueError(f"malformed denial constraint {text!r}: must start with 't1&t2&'")
    predicates = []
    for atom in parts[2:]:
        m = _DC_ATOM.match(atom.replace(" ", ""))
        if m is None:
            expected = "expected OP(t1.A,t2.B) with OP in EQ/IQ/LT/GT/LTE/GTE"
            raise ValueError(f"malformed predicate {atom!r} in {text!r} ({expected})")
        predicates.append(Predicate(m.group(1), m.group(2), m.group(3)))
    if not predicates:
        raise ValueError(f"denial constraint {text!r} has no predicates")
    if not any(p.op in _STRICT for p in predicates):
        raise ValueError(f"denial constraint {text!r} needs at least one IQ, LT or GT predicate")
    return DenialConstraint(tuple(predicates))


def fd_of(quality: QualityFunction) -> FunctionalDependency | None:
    """The FD a constraint is, in either spelling (an FD, or a DC shaped like one), or None."""
    if isinstance(quality, DenialConstraint):
        return quality.as_fd()
    return quality if isinstance(quality, FunctionalDependency) else None
