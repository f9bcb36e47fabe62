"""Transformations: concrete, deterministic edits that a program is made of.

Row-local edits are stated once as an `UpdateRule` (``target := value WHERE
cond``) or a delete condition in the shared expression language, so the pandas
executor and the SQL compiler read the same definition. The two edits whose
effect depends on the whole table (`Default`'s statistic, `MergeDuplicates`)
also know how to `inline` themselves into literal row-local edits for a given
table state; that is the optimiser's job.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import pandas as pd

from rlqopt.cleaning.errors import CompileError, SpecError
from rlqopt.cleaning.expr import (
    And,
    AsciiCase,
    Clock24,
    Cmp,
    Cond,
    Eq,
    FullMatch,
    In,
    Lit,
    Present,
    Reformable,
    RegexRewrite,
    Rewrite,
    Stat,
    Value,
    ZeroPad,
    conjunction,
    plain,
)
from rlqopt.cleaning.textdist import similarity

Pairs = tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class UpdateRule:
    target: str
    cond: Cond
    value: Value

    def reads(self) -> frozenset[str]:
        return self.cond.columns() | self.value.columns()


def _fmt(value: Any) -> str:
    return "NULL" if value is None else repr(value)


def _where(pairs: Pairs) -> str:
    return " AND ".join(f"{a} = {_fmt(v)}" for a, v in pairs)


class Transformation:
    """One step of a program. Subclasses are frozen dataclasses registered by `op`."""

    op: ClassVar[str]
    registry: ClassVar[dict[str, type[Transformation]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        Transformation.registry[cls.op] = cls

    # Row-local edits override exactly one of these two.
    def rule(self) -> UpdateRule | None:
        return None

    def delete_cond(self) -> Cond | None:
        return None

    def describe(self) -> str:
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        data = {k: _jsonable(v) for k, v in asdict(self).items()}  # type: ignore[call-overload]
        return {"op": self.op, **data}

    @staticmethod
    def from_dict(data: dict[str, Any]) -> Transformation:
        op = data.get("op")
        cls = Transformation.registry.get(str(op))
        if cls is None:
            known = ", ".join(sorted(Transformation.registry))
            raise SpecError("op", f"unknown transformation {op!r} (known: {known})")
        fields = {k: _from_jsonable(v) for k, v in data.items() if k != "op"}
        return cls(**fields)

    # -- semantics ---------------------------------------------------------

    def inline(self, df: pd.DataFrame) -> Transformation:
        """The literal, row-local equivalent of this step on `df` (itself when already row-local)."""
        return self

    def writes(self) -> frozenset[str]:
        rule = self.rule()
        return frozenset({rule.target}) if rule else frozenset()

    def reads(self) -> frozenset[str]:
        rule = self.rule()
        if rule:
            return rule.reads()
        cond = self.delete_cond()
        if cond is not None:
            return cond.columns()
        raise CompileError(f"{self.describe()}: depends on the whole table; inline it with optimise(program, df)")

    def touched_rows(self, df: pd.DataFrame) -> np.ndarray:
        """Rows whose cells this step may change or delete (a bool mask)."""
        rule = self.rule()
        if rule is not None:
            return rule.cond.evaluate(df)
        cond = self.delete_cond()
        if cond is not None:
            return cond.evaluate(df)
        return self.inline(df).touched_rows(df)

    def apply(self, df: pd.DataFrame) -> pd.DataFrame:
        return self.applied(df)[0]

    def applied(self, df: pd.DataFrame) -> tuple[pd.DataFrame, np.ndarray | None]:
        """The frame after this step, and the mask of the rows it may have changed (None: it deleted rows)."""
        rule = self.rule()
        if rule is not None:
            mask = rule.cond.evaluate(df)
            if not mask.any():
                return df, mask
            # A shallow copy: under pandas' copy-on-write only the replaced column is new, where a deep copy
            # (and its block consolidation) of every column was most of a large table's search time.
            out = df.copy(deep=False)
            if isinstance(rule.value, Rewrite):
                # A value read from the cell itself is computed on the rows it is written to (by position: labels
                # may repeat outside the search): a format change rewrites a few cells of a whole table, and a
                # regex over every row was most of its time.
                column = df[rule.target].copy()
                column[mask] = rule.value.evaluate(df[mask]).to_numpy()
                out[rule.target] = column
            else:
                out[rule.target] = df[rule.target].where(~mask, rule.value.evaluate(df))
            return out, mask
        cond = self.delete_cond()
        if cond is not None:
            mask = cond.evaluate(df)
            return (df[~mask], None) if mask.any() else (df, np.zeros(len(df), dtype=bool))
        return self.inline(df).applied(df)


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    return plain(value)


def _from_jsonable(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_from_jsonable(v) for v in value)
    return value


@dataclass(frozen=True)
class FindReplace(Transformation):
    op: ClassVar[str] = "find_replace"
    attr: str
    old: Any
    new: Any

    def rule(self) -> UpdateRule:
        return UpdateRule(self.attr, Eq(self.attr, self.old), Lit(self.new))

    def describe(self) -> str:
        return f"find_replace({self.attr}: {_fmt(self.old)} -> {_fmt(self.new)})"


@dataclass(frozen=True)
class ConditionalAssign(Transformation):
    """``if when: target := value`` on the rows whose `target` holds a value.

    A missing target is left missing: nothing says the value is required, and
    the group's value is a guess for it, not a repair.
    """

    op: ClassVar[str] = "conditional_assign"
    when: Pairs
    target: str
    value: Any

    def rule(self) -> UpdateRule:
        cond = conjunction(self.when)
        parts = cond.parts if isinstance(cond, And) else (cond,)
        return UpdateRule(self.target, And((*parts, Present(self.target))), Lit(self.value))

    def describe(self) -> str:
        return f"if {_where(self.when)}: {self.target} := {_fmt(self.value)} (where present)"


@dataclass(frozen=True)
class Clip(Transformation):
    op: ClassVar[str] = "clip"
    attr: str
    side: Literal["gt", "lt"]
    bound: Any

    def rule(self) -> UpdateRule:
        return UpdateRule(self.attr, Cmp(self.attr, ">" if self.side == "gt" else "<", self.bound), Lit(self.bound))

    def describe(self) -> str:
        return f"clip_{self.side}({self.attr}, {_fmt(self.bound)})"


@dataclass(frozen=True)
class Default(Transformation):
    """Replace `badval` by the column's mean or mode over the other rows."""

    op: ClassVar[str] = "default"
    attr: str
    badval: Any
    stat: Literal["mean", "mode"]

    def rule(self) -> UpdateRule:
        return UpdateRule(self.attr, Eq(self.attr, self.badval), Stat(self.attr, self.stat, self.badval))

    def inline(self, df: pd.DataFrame) -> Transformation:
        return FindReplace(self.attr, self.badval, Stat(self.attr, self.stat, self.badval).evaluate(df))

    def describe(self) -> str:
        return f"default({self.attr}, {_fmt(self.badval)}) := {self.stat}"


@dataclass(frozen=True)
class RegexNormalise(Transformation):
    op: ClassVar[str] = "regex_normalise"
    attr: str
    pattern: str
    replacement: str

    def rule(self) -> UpdateRule:
        rewrite = RegexRewrite(self.attr, self.pattern, self.replacement)
        return UpdateRule(self.attr, FullMatch(self.attr, self.pattern), rewrite)

    def describe(self) -> str:
        return f"regex_normalise({self.attr}: /{self.pattern}/ -> {self.replacement!r})"


FormatChange = Literal["unit", "number", "date", "trim", "case", "pad", "lower", "upper", "clock"]


@dataclass(frozen=True)
class Reformat(Transformation):
    """A learned format change (`cleaning.formats`): rewrite the cells of `attr` outside its format `conform`
    that the rewrite brings inside it, and no other cell (see `Reformable`).

    `change` says which rewrite: unit, number, date, trim and case rewrite `pattern` into `replacement` (``\\1``
    groups); pad puts zeros in front up to `width`; lower and upper set the ASCII case; clock turns a
    12-hour time into a 24-hour one with a `width`-digit hour. Cells fully matching `keep` are left alone.
    """

    op: ClassVar[str] = "reformat"
    attr: str
    change: FormatChange
    conform: str
    pattern: str = ""
    replacement: str = ""
    width: int = 0
    keep: str = ""

    def rewrite(self) -> Rewrite:
        if self.change in ("lower", "upper"):
            return AsciiCase(self.attr, self.change == "upper")
        if self.change == "pad":
            return ZeroPad(self.attr, self.width)
        if self.change == "clock":
            return Clock24(self.attr, self.width)
        return RegexRewrite(self.attr, self.pattern, self.replacement)

    def rule(self) -> UpdateRule:
        rewrite = self.rewrite()
        return UpdateRule(self.attr, Reformable(self.attr, self.conform, rewrite, self.keep), rewrite)

    def describe(self) -> str:
        how = {
            "pad": f"pad to {self.width} digits",
            "lower": "lower case",
            "upper": "upper case",
            "clock": "12-hour to 24-hour time",
        }.get(self.change, f"/{self.pattern}/ -> {self.replacement!r}")
        return f"reformat({self.attr}, {self.change}: {how}, where not /{self.conform}/)"


@dataclass(frozen=True)
class DeleteRows(Transformation):
    op: ClassVar[str] = "delete_rows"
    when: Pairs

    def delete_cond(self) -> Cond:
        return conjunction(self.when)

    def describe(self) -> str:
        return f"delete where {_where(self.when)}"


@dataclass(frozen=True)
class DeleteKeys(Transformation):
    """Delete the rows with these key values: what a merge inlines to."""

    op: ClassVar[str] = "delete_keys"
    key: str
    values: tuple[Any, ...]

    def delete_cond(self) -> Cond:
        return In(self.key, self.values)

    def describe(self) -> str:
        shown = ", ".join(_fmt(v) for v in self.values[:8]) + (", ..." if len(self.values) > 8 else "")
        return f"delete where {self.key} in ({shown})"


@dataclass(frozen=True)
class MergeDuplicates(Transformation):
    """Blocked entity resolution: within each `block_on` group, drop rows similar to an earlier one.

    "Earlier" is by `key`, so the survivor is deterministic on every engine.
    Similarity is the mean of 1 - normalised Levenshtein over `compare`.
    """

    op: ClassVar[str] = "merge_duplicates"
    key: str
    block_on: str
    compare: tuple[str, ...]
    threshold: float

    def duplicate_keys(self, df: pd.DataFrame) -> tuple[Any, ...]:
        doomed: list[Any] = []
        ordered = df.sort_values(self.key, kind="stable")
        for _, group in ordered.groupby(self.block_on, sort=False, dropna=True):
            if len(group) < 2:
                continue
            rows = group[[self.key, *self.compare]].itertuples(index=False, name=None)
            survivors: list[tuple[Any, ...]] = []
            for row in rows:
                values = [plain(v) for v in row[1:]]
                if any(
                    float(np.mean([similarity(a, b) for a, b in zip(values, kept, strict=True)])) >= self.threshold
                    for kept in survivors
                ):
                    doomed.append(plain(row[0]))
                else:
                    survivors.append(tuple(values))
        return tuple(sorted(doomed))

    def inline(self, df: pd.DataFrame) -> Transformation:
        return DeleteKeys(self.key, self.duplicate_keys(df))

    def describe(self) -> str:
        return f"merge_duplicates(block on {self.block_on}, compare {', '.join(self.compare)}, >= {self.threshold:g})"


def stat_reads(t: Transformation) -> frozenset[str]:
    """Columns a step reads as whole-column statistics (these pin it to the table state at a statement start)."""
    rule = t.rule()
    if rule is not None and isinstance(rule.value, Stat):
        return frozenset({rule.value.column})
    return frozenset()


__all__ = [
    "Clip",
    "ConditionalAssign",
    "Default",
    "DeleteKeys",
    "DeleteRows",
    "FindReplace",
    "MergeDuplicates",
    "Reformat",
    "RegexNormalise",
    "Transformation",
    "UpdateRule",
    "stat_reads",
]
