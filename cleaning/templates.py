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
from functools import cached_property
from typing import Any, Literal

import numpy as np
import pandas as pd

from rlqopt.cleaning.confidence import undecided
from rlqopt.cleaning.expr import Cond, FullMatch, Screen, missing, plain
from rlqopt.cleaning.quality.base import CellMask
from rlqopt.cleaning.transformations import (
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


@dataclass(frozen=True, eq=False)
class RowWeights:
    """A weight per row of the table, by its index label (rows keep their labels through search)."""

    weights: pd.Series

    def votes(self, values: pd.Series) -> dict[Any, float]:
        """Each present value's total weight among the rows of `values`."""
        known = ~missing(values)
        w = self.weights.reindex(values.index[known]).fillna(0.0).to_numpy()
        out: dict[Any, float] = {}
        for v, x in zip(values[known], w, strict=True):
            out[plain(v)] = out.get(plain(v), 0.0) + float(x)
        return out


@dataclass(frozen=True, eq=False)
class GroupTruth:
    """Per left-hand-side key (a tuple of plain values), the right-hand values with the most weight, and the
    keys whose groups do not say which value is true (`cleaning.confidence.undecided`): no value is
    proposed for those."""

    best: dict[tuple[Any, ...], frozenset[Any]]
    undecided: frozenset[tuple[Any, ...]] = frozenset()
    ambiguous: frozenset[tuple[tuple[Any, ...], Any]] = frozenset()  # (key, value) pairs: see `ambiguous_pairs`


def ambiguous_pairs(
    df: pd.DataFrame, a: str, b: str, forward: GroupTruth, reverse: GroupTruth
) -> frozenset[tuple[tuple[Any, ...], Any]]:
    """For an FD ``a ⇒ b`` whose converse ``b ⇒ a`` is also a rule: the (a, b) pairs of `df` where a's group
    decides on another b and b's group decides on another a. Such a row is two other groups' values with one
    of its cells wrong, and which one nothing in the two rules says: the one is as minimal a repair as the
    other, so neither rule repairs it (abstaining, rather than a coin toss at half precision) unless the rest
    of the row says which (`_RowEvidence`): then the rule that repairs the wrong cell may."""
    pairs = df.loc[~missing(df[a]) & ~missing(df[b]), [a, b]].drop_duplicates()
    out = set()
    rest: _RowEvidence | None = None
    for x, y in ((plain(x), plain(y)) for x, y in pairs.itertuples(index=False, name=None)):
        if (x,) in forward.undecided or (y,) in reverse.undecided:
            continue
        if y not in forward.best.get((x,), {y}) and x not in reverse.best.get((y,), {x}):
            rest = rest or _RowEvidence(df, a, b)
            if not rest.fits_a_better(x, y):
                out.add(((x,), y))
    return frozenset(out)


# a value's first run (`profile.tokens`), where more runs follow it
_LEAD = r"^([0-9]+(?=[^0-9])|[A-Za-z]+(?=[^A-Za-z])| +(?=[^ ])|[^0-9A-Za-z ](?=[\s\S]))"


class _RowEvidence:
    """What the rest of the row says about a pair (x, y) under ``a ⇔ b``, indexed once per rule pair (each
    group's row positions), so asking it per ambiguous pair reads only those groups' rows."""

    def __init__(self, df: pd.DataFrame, a: str, b: str) -> None:
        positions = pd.Series(np.arange(len(df)))
        self._in_a = positions.groupby(df[a].map(plain).to_numpy(), sort=False).indices
        self._in_b = positions.groupby(df[b].map(plain).to_numpy(), sort=False).indices
        others = [c for c in df.columns if c not in (a, b)]
        self._values = [df[c].to_numpy(dtype=object) for c in others]
        self._missing = [missing(df[c]) for c in others]
        self._leads: list[np.ndarray | None] = [None] * len(others)

    def fits_a_better(self, x: Any, y: Any) -> bool:
        """Whether the rows holding (x, y) agree with x's group (a = x, other b) on more of the other columns
        than with y's group (b = y, other a): then b is the wrong cell (a ⇒ b may repair it) and the converse
        rule must not change a. A column is a vote where the rows agree on its value and it is the majority
        of one group's present cells but not the other's: a column the groups hold no majority on (free text,
        a value per row, a column spread over values) says nothing, nor does one the rows disagree on (rows
        of one pair wrong in different cells), so such rows stay ambiguous.

        A column whose values vote nothing (a value per row: a phone number, a code) may still vote by its
        values' leading runs (`_lead`): identifiers often begin with the part that names their group (a
        country's dialling code, a region's postcode prefix, a year)."""
        in_a, in_b = self._in_a.get(x), self._in_b.get(y)
        if in_a is None or in_b is None:
            return False
        suspect = np.intersect1d(in_a, in_b)
        own_a, own_b = np.setdiff1d(in_a, suspect), np.setdiff1d(in_b, suspect)
        if not len(suspect) or not len(own_a) or not len(own_b):
            return False
        votes = 0
        for i, (values, absent) in enumerate(zip(self._values, self._missing, strict=True)):
            if absent[suspect].any():
                continue
            vote = _vote(values, absent, suspect, own_a, own_b)
            if vote is None:
                vote = _vote(self._lead(i), absent, suspect, own_a, own_b)
            votes += vote or 0
        return votes >= 1

    def _lead(self, i: int) -> np.ndarray:
        """Column i's values by their first run (`_LEAD`) where more runs follow it."""
        lead = self._leads[i]
        if lead is None:
            values, absent = self._values[i], self._missing[i]
            first = pd.Series(values[~absent]).astype(str).str.extract(_LEAD, expand=False)
            lead = values.copy()
            lead[~absent] = first.where(first.notna(), pd.Series(values[~absent])).to_numpy(dtype=object)
            self._leads[i] = lead
        return lead


def _vote(
    values: np.ndarray, absent: np.ndarray, suspect: np.ndarray, own_a: np.ndarray, own_b: np.ndarray
) -> int | None:
    """+1 where the suspect rows' common value is the majority of a's group only, -1 of b's only, 0 where
    of both or neither but some group holds a majority; None where the suspect rows disagree or neither
    group holds a majority (no evidence)."""
    held = values[suspect]
    value = held[0]
    if not (held == value).all():
        return None
    if not (_has_majority(values[own_a], absent[own_a]) or _has_majority(values[own_b], absent[own_b])):
        return None
    return _majority(values[own_a], absent[own_a], value) - _majority(values[own_b], absent[own_b], value)


def _has_majority(values: np.ndarray, absent: np.ndarray) -> bool:
    present = values[~absent]
    return len(present) > 0 and int(pd.Series(present, dtype=object).value_counts().iloc[0]) * 2 > len(present)


def _majority(values: np.ndarray, absent: np.ndarray, value: Any) -> int:
    """1 if `value` holds more than half of the present `values`, else 0."""
    present = values[~absent]
    return int(len(present) > 0 and float((present == value).mean()) > 0.5)


def group_truth(df: pd.DataFrame, lhs: Sequence[str], rhs: str, weights: RowWeights) -> GroupTruth:
    """Each group's reliability-weighted majority (all the values tied for it) over `df`."""
    known = ~missing(df[rhs])
    for col in lhs:
        known &= ~missing(df[col])
    frame = df.loc[known, [*lhs, rhs]].copy()
    frame["__w"] = weights.weights.reindex(frame.index).fillna(0.0).to_numpy()
    votes = frame.groupby([*lhs, rhs], sort=False)["__w"].sum().reset_index()
    top = votes.groupby(list(lhs), sort=False)["__w"].transform("max")
    winners = votes[votes["__w"] >= top - 1e-12]
    best: dict[tuple[Any, ...], set[Any]] = {}
    for row in winners.itertuples(index=False, name=None):
        best.setdefault(tuple(plain(v) for v in row[: len(lhs)]), set()).add(plain(row[len(lhs)]))
    return GroupTruth({k: frozenset(v) for k, v in best.items()}, _undecided(frame, list(lhs), rhs))


def _undecided(frame: pd.DataFrame, lhs: list[str], rhs: str) -> frozenset[tuple[Any, ...]]:
    """The keys of the groups whose runner-up value is too common for scattered errors (row counts, not
    weights: the test is binomial)."""
    counts = frame.groupby([*lhs, rhs], sort=False).size().rename("n").reset_index()
    counts = counts.sort_values("n", ascending=False, kind="stable")
    rank = counts.groupby(lhs, sort=False).cumcount()
    per = counts.groupby(lhs, sort=False)["n"].agg(["sum", "max"])
    runner = counts[rank == 1].set_index(lhs)["n"].reindex(per.index).fillna(0)
    flagged = undecided(per["sum"].to_numpy(), per["max"].to_numpy(), runner.to_numpy())
    return frozenset(tuple(plain(v) for v in (k if isinstance(k, tuple) else (k,))) for k in per.index[flagged])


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
    cell. A value that would change such a row is not proposed.

    Given row `reliability` (truth discovery), a group's values are proposed in the order of their
    reliability-weighted votes: the search keeps the first of equally good programs, so where the count
    leaves the group's truth open (a tie) the value held by the more reliable rows wins. Given the groups'
    `truth` (their weighted majorities over the whole table as given), a group whose truth is among its
    values in the block proposes only that: a block holds a fragment of a group (the rows another rule
    linked), whose own majority may be a typo that the assignment would write over the whole group."""

    target: str
    when: tuple[str, ...]
    protect: tuple[Cond, ...] = ()
    reliability: RowWeights | None = None
    truth: GroupTruth | None = None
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
            if self.reliability is not None:
                votes = self.reliability.votes(group[self.target])
                values.sort(key=lambda v: -votes.get(v, 0.0))  # stable: ties keep the frequency order
            key_values = tuple(plain(v) for v in (key if isinstance(key, tuple) else (key,)))
            if self.truth is not None and key_values in self.truth.undecided:
                continue  # the group does not say which value is true: abstain
            best = self.truth.best.get(key_values, ()) if self.truth else ()
            if any(v in best for v in values):
                values = [v for v in values if v in best]
            pairs = tuple(zip(self.when, key_values, strict=True))
            held = _distinct(group[self.target])
            if self.truth is not None and any((key_values, v) in self.truth.ambiguous for v in held):
                # leave the ambiguous rows alone: assign value by value to the group's other rows
                olds = [w for w in held if (key_values, w) not in self.truth.ambiguous]
                out.extend(
                    ConditionalAssign((*pairs, (self.target, w)), self.target, v)
                    for v in values
                    for w in olds
                    if w != v
                )
            else:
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
class FoundRepairTemplate(Template):
    """Repairs found once on the table as given, each proposed where it touches a focus cell of its
    column: the left-hand-side repairs (`cleaning.determinants`) and the value model's (`cleaning.valuemodel`)."""

    keys: tuple[str, ...]
    repairs: tuple[ConditionalAssign, ...]
    name: str = "lhs_repair"

    def attributes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(a for r in self.repairs for a, _ in r.when))

    @cached_property
    def _screen(self) -> Screen:
        return Screen(tuple(r.rule().cond for r in self.repairs))

    def candidates(self, df: pd.DataFrame, focus: CellMask, domain: ActiveDomain | None = None) -> list[Transformation]:
        if not _focus_rows(df, focus, self.keys).any():
            return []
        out: list[Transformation] = []
        for i, touched in sorted(self._screen.each(df).items()):
            cells = focus.get(self.repairs[i].target)
            if cells is not None and (touched & cells).any():
                out.append(self.repairs[i])
        return out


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
