"""Per-cell checks of a value on its own: a codebook, a pattern or type, a numeric range.

A missing cell (NULL or empty) is exempt from the codebook and the pattern:
a value that is not there is not a wrong value.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import FullMatch, missing, plain, present_sql
from rlqopt.cleaning.quality.base import CellPredicate
from rlqopt.connectors import quote_ident, quote_literal
from rlqopt.connectors.base import Dialect

_MISSING, _OK, _BAD = 0, 1, 2


def _present(df: pd.DataFrame, attr: str) -> np.ndarray:
    return ~missing(df[attr])


@dataclass(frozen=True, eq=False)
class Domain(CellPredicate):
    """A codebook: present values must come from `values` (a missing one is not a wrong one)."""

    values: tuple[Any, ...] = ()
    name: str = "domain"

    def bad(self, df: pd.DataFrame) -> np.ndarray:
        return _present(df, self.attr) & ~np.asarray(df[self.attr].isin(list(self.values)), dtype=bool)

    def bad_sql(self, table: str, dialect: Dialect) -> str:
        col = quote_ident(self.attr)
        if not self.values:
            return present_sql(col)
        return f"{present_sql(col)} AND {col} NOT IN ({', '.join(quote_literal(plain(v)) for v in self.values)})"


_TYPE_PATTERNS = {
    "int": r"[+-]?\d+",
    "float": r"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?",
    "date": r"\d{4}-\d{2}-\d{2}",
}


@dataclass(frozen=True, eq=False)
class Pattern(CellPredicate):
    """Present text values must fully match `regex` (values in `ignore`, such as a missing-value marker, are
    exempt too)."""

    regex: str = ""
    ignore: tuple[str, ...] = ()
    name: str = "pattern"

    def bad(self, df: pd.DataFrame) -> np.ndarray:
        s = df[self.attr]
        codes = self.codes(s)
        if codes is not None:
            return codes == _BAD
        ok = FullMatch(self.attr, self.regex).evaluate(df) | np.asarray(s.isin(list(self.ignore)), dtype=bool)
        return _present(df, self.attr) & ~ok

    def codes(self, s: pd.Series) -> np.ndarray | None:
        """Per cell of a text column, whether it is missing, conforms, or is bad: judged once per distinct value
        for the life of the check, since the search judges the same values on block after block of a few rows
        (where pandas' cost per call was most of the time). None for a column not of object dtype (pandas'
        string dtype included), which `bad` judges with pandas."""
        if s.dtype != object:
            return None
        seen: dict[Any, int] = self._seen
        try:
            return np.fromiter((seen[v] if v in seen else self._judge(v) for v in s.to_numpy()), np.int8, len(s))
        except TypeError:  # a value that does not hash
            return None

    def _judge(self, value: Any) -> int:
        if pd.isna(value) or value == "":
            code = _MISSING
        elif (isinstance(value, str) and self._regex.fullmatch(value) is not None) or value in self.ignore:
            code = _OK
        else:
            code = _BAD
        self._seen[value] = code
        return code

    @cached_property
    def _seen(self) -> dict[Any, int]:
        return {}

    @cached_property
    def _regex(self) -> re.Pattern[str]:
        return re.compile(self.regex)

    def bad_sql(self, table: str, dialect: Dialect) -> str:
        col = quote_ident(self.attr)
        ok = FullMatch(self.attr, self.regex).to_sql(dialect)
        if self.ignore:
            ok = f"({ok}) OR {col} IN ({', '.join(quote_literal(v) for v in self.ignore)})"
        return f"{present_sql(col)} AND NOT ({ok})"


def type_check(attr: str, type_name: str, ignore: tuple[str, ...] = ()) -> Pattern:
    """Values of a text column must parse as `type_name` (int, float or date)."""
    if type_name not in _TYPE_PATTERNS:
        raise ValueError(f"unknown type {type_name!r} (known: {', '.join(_TYPE_PATTERNS)})")
    return Pattern(attr, _TYPE_PATTERNS[type_name], ignore, name=f"type:{type_name}")


@dataclass(frozen=True, eq=False)
class NumericRange(CellPredicate):
    low: float | None = None
    high: float | None = None
    name: str = "range"

    def bad(self, df: pd.DataFrame) -> np.ndarray:
        s = df[self.attr]
        out = np.zeros(len(df), dtype=bool)
        if self.low is not None:
            out |= np.asarray((s < self.low).fillna(False), dtype=bool)
        if self.high is not None:
            out |= np.asarray((s > self.high).fillna(False), dtype=bool)
        return out

    def bad_sql(self, table: str, dialect: Dialect) -> str:
        col = quote_ident(self.attr)
        parts = []
        if self.low is not None:
            parts.append(f"{col} < {quote_literal(float(self.low))}")
        if self.high is not None:
            parts.append(f"{col} > {quote_literal(float(self.high))}")
        return " OR ".join(parts) or "FALSE"
