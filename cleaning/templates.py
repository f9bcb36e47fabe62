"""Transformation templates: parameterised families of transformations.

A template's parameters are attributes (fixed by the spec) and values drawn
from the active domain of the rows being searched. `candidates` only proposes
transformations that touch a cell in `focus`: with dynamic pruning, focus is
the set of currently violating cells; without it, every cell.

No template proposes to fill a missing cell (NULL or empty) or to write one:
a missing value is never a repair, and nothing in a spec yet says that a
value is required. The one exception is a `default` template whose spec
names ``badval: null``, which asks for exactly that.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pandas as pd

from cleaning.expr import Cond, FullMatch, missing, plain
from cleaning.quality.base import CellMask
from cleaning.transformations import (
    Clip,
    ConditionalAssign,
    Default,
    DeleteRows,
    FindReplace,
    MergeDuplicates,
    Reformat,
    RegexNormalise,
    Transformation,
)

ActiveDomain = Mapping[str, Sequence[Any]]
"""Each column's distinct values in the whole table, most frequent first: parameters a block alone lacks."""


def active_domain(df: pd.DataFrame, columns: Sequence[str], limit: int = 64) -> dict[str, list[Any]]:
    return {c: _distinct(df[c])[:limit] for c in columns}


def _focus_rows(df: pd.DataFrame, focus: CellMask, columns: Sequence[str]) -> np.ndarray:
    rows = np.zeros(len(df), dtype=bool)
    for col in columns:
        if col in focus:
            rows |= focus[col]
    return rows


def _distinct(values: pd.Series) -> list[Any]:
    """Distinct present values, most frequent first, ties in first-seen order (deterministic)."""
    counts = values[~missing(values)].value_counts(sort=False)
    order = np.argsort(-counts.to_numpy(), kind="stable")
    return [plain(v) for v in counts.index[order]]


class Template(ABC):
    name: str

    @abstractmethod
    def attributes(self) -> tuple[str, ...]:
        """Every column the template names (validated against the table)."""

    @abstractmethod
    def candidates(
        self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None
    ) -> list[Transformation]: ...


@dataclass(frozen=True)
class FindReplaceTemplate(Template):
    """Replace a focus value of `attr` everywhere by another value of `attr`: the block's own values, then the
    table's most frequent ones (given the active domain), up to `max_values` in all."""

    attr: str
    max_values: int = 8
    name: str = "find_replace"

    def attributes(self) -> tuple[str, ...]:
        return (self.attr,)

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        rows = _focus_rows(df, focus, (self.attr,))
        if not rows.any():
            return []
        olds = _distinct(df[self.attr][rows])
        table_values = domain.get(self.attr, ()) if domain else ()
        news = list(dict.fromkeys([*_distinct(df[self.attr]), *table_values]))[: self.max_values]
        return [FindReplace(self.attr, a, b) for a in olds for b in news if a != b]


@dataclass(frozen=True)
class ConditionalAssignTemplate(Template):
    """``if when_1 = v_1 and ... : target := value`` with the predicate values taken from a focus row and
    the value from the target's values among the rows the predicate selects.

    A row matching one of `protect` keeps its target: those are rows whose left-hand side is wrong
    (`cleaning.determinants`), and writing their group's value would spread the key's error to a correct
    cell. A value that would change such a row is not proposed."""

    target: str
    when: tuple[str, ...]
    protect: tuple[Cond, ...] = ()
    name: str = "conditional_assign"

    def attributes(self) -> tuple[str, ...]:
        return (*self.when, self.target)

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        rows = _focus_rows(df, focus, (self.target,))
        if not rows.any():
            return []
        out: list[Transformation] = []
        cols = [*self.when, self.target]
        known = np.ones(len(df), dtype=bool)
        for col in self.when:
            known &= ~missing(df[col])
        guarded = np.zeros(len(df), dtype=bool)
        for cond in self.protect:
            guarded |= cond.evaluate(df)
        for key, group in df.loc[known, cols].groupby(list(self.when), sort=False):
            at = df.index.get_indexer(group.index)
            if not rows[at].any():
                continue
            kept = {plain(v) for v in group[self.target][guarded[at]]}
            values = _distinct(group[self.target])
            if len(values) < 2:
                continue
            values = [v for v in values if kept <= {v}]
            key_values = key if isinstance(key, tuple) else (key,)
            pairs = tuple((a, plain(v)) for a, v in zip(self.when, key_values, strict=True))
            out.extend(ConditionalAssign(pairs, self.target, v) for v in values)
        return out


_UPPER_Q = (0.5, 0.75, 0.9, 0.95, 0.99)


@dataclass(frozen=True)
class ClipTemplate(Template):
    """clip_gt / clip_lt: bound `attr` at one of its own quantiles (an actual value, so types match)."""

    attr: str
    side: Literal["gt", "lt"]
    name: str = "clip"

    def attributes(self) -> tuple[str, ...]:
        return (self.attr,)

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        rows = _focus_rows(df, focus, (self.attr,))
        values = df[self.attr].dropna()
        if not rows.any() or values.empty:
            return []
        qs = _UPPER_Q if self.side == "gt" else tuple(1 - q for q in _UPPER_Q)
        method: Literal["lower", "higher"] = "higher" if self.side == "gt" else "lower"
        bounds = dict.fromkeys(plain(values.quantile(q, interpolation=method)) for q in qs)
        focused = df[self.attr][rows]
        out: list[Transformation] = []
        for bound in bounds:
            beyond = focused > bound if self.side == "gt" else focused < bound
            if bool(beyond.fillna(False).any()):
                out.append(Clip(self.attr, self.side, bound))
        return out


@dataclass(frozen=True)
class DefaultTemplate(Template):
    """default(attr, badval): set `badval` (given, or each present focus value) to the column's mean or mode."""

    attr: str
    stat: Literal["mean", "mode"]
    badval: Any = None
    fixed_badval: bool = False
    name: str = "default"

    def attributes(self) -> tuple[str, ...]:
        return (self.attr,)

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        rows = _focus_rows(df, focus, (self.attr,))
        if not rows.any():
            return []
        bads = [self.badval] if self.fixed_badval else _distinct(df[self.attr][rows])
        focused = df[self.attr][rows]
        return [
            Default(self.attr, bad, self.stat)
            for bad in bads
            if bool((focused.isna() if bad is None else (focused == bad).fillna(False)).any())
        ]


@dataclass(frozen=True)
class RegexNormaliseTemplate(Template):
    """Rewrite values of `attr` that fully match `pattern` into `replacement` (``\\1`` groups)."""

    attr: str
    pattern: str
    replacement: str
    name: str = "regex_normalise"

    def attributes(self) -> tuple[str, ...]:
        return (self.attr,)

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        rows = _focus_rows(df, focus, (self.attr,))
        if not (rows & FullMatch(self.attr, self.pattern).evaluate(df)).any():
            return []
        return [RegexNormalise(self.attr, self.pattern, self.replacement)]


@dataclass(frozen=True)
class DeleteRowTemplate(Template):
    """Delete the rows equal to a focus row on `when`."""

    when: tuple[str, ...]
    name: str = "delete_row"

    def attributes(self) -> tuple[str, ...]:
        return self.when

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        rows = _focus_rows(df, focus, self.when)
        if not rows.any():
            return []
        keys = df.loc[rows, list(self.when)].drop_duplicates()
        return [
            DeleteRows(tuple((a, plain(v)) for a, v in zip(self.when, key, strict=True)))
            for key in keys.itertuples(index=False, name=None)
        ]


@dataclass(frozen=True)
class MergeTemplate(Template):
    """Merge near-duplicate records (blocked entity resolution) at one of `thresholds`."""

    key: str
    block_on: str
    compare: tuple[str, ...]
    thresholds: tuple[float, ...] = (0.9,)
    name: str = "merge_duplicates"

    def attributes(self) -> tuple[str, ...]:
        return (self.key, self.block_on, *self.compare)

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        if not _focus_rows(df, focus, (self.block_on, *self.compare)).any():
            return []
        return [MergeDuplicates(self.key, self.block_on, self.compare, t) for t in self.thresholds]


@dataclass(frozen=True)
class LhsRepairTemplate(Template):
    """The left-hand-side repairs found on the table (`cleaning.determinants`), each proposed where it
    touches a focus cell of its key column."""

    keys: tuple[str, ...]
    repairs: tuple[ConditionalAssign, ...]
    name: str = "lhs_repair"

    def attributes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(a for r in self.repairs for a, _ in r.when))

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        rows = _focus_rows(df, focus, self.keys)
        if not rows.any():
            return []
        return [r for r in self.repairs if (r.touched_rows(df) & rows).any()]


@dataclass(frozen=True)
class FormatTemplate(Template):
    """The format changes learned for `attr` from its profile (`cleaning.formats`), each proposed where it
    would bring a focus cell into the column's format."""

    attr: str
    changes: tuple[Reformat, ...]
    name: str = "format"

    def attributes(self) -> tuple[str, ...]:
        return (self.attr,)

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        rows = _focus_rows(df, focus, (self.attr,))
        if not rows.any():
            return []
        return [c for c in self.changes if (c.touched_rows(df) & rows).any()]
