"""A tiny expression language shared by the pandas executor and the SQL compiler.

Every row-local transformation is stated once as `target := value WHERE cond`
in these nodes; `evaluate` gives the vectorised pandas meaning and `to_sql` the
SQL meaning. Keeping one definition is what lets the equivalence tests compare
the two executors rather than two hand-written copies of each rule.

NULL semantics follow SQL: a comparison with NULL is not true, so a NULL cell
never satisfies a condition unless the condition asks for NULL (``Eq(c, None)``).

A cell is *missing* when it is NULL or the empty string: a CSV cannot tell the
two apart, and a table loaded from one may hold either. `missing` and
`present_sql` are the one definition of that, for pandas and for SQL, so the
quality functions, templates and statistics all skip the same cells.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pandas as pd

from rlqopt.connectors import quote_ident, quote_literal
from rlqopt.connectors.base import Dialect


def plain(value: Any) -> Any:
    """Turn numpy/pandas scalars into Python ones so they quote, hash and serialise predictably."""
    if value is None or value is pd.NA:
        return None
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and np.isnan(value):
        return None
    return value


def missing(series: pd.Series) -> np.ndarray:
    """Cells with no value: NULL, or the empty string in a column that is not numeric."""
    if series.dtype.kind in "biufcmM":
        return np.asarray(series.isna(), dtype=bool)
    values = series.to_numpy(dtype=object)
    out = np.asarray(pd.isna(values), dtype=bool)
    if out.any():
        values = values.copy()  # `to_numpy` may share the column's memory
        values[out] = None  # pd.NA compares to nothing, not to False
    return out | np.asarray(values == "", dtype=bool)


def present_sql(column_sql: str) -> str:
    """The SQL twin of ``~missing``; the cast lets one spelling serve text and non-text columns."""
    return f"{column_sql} IS NOT NULL AND CAST({column_sql} AS TEXT) <> ''"


def _bool(series: pd.Series) -> np.ndarray:
    """A plain bool array, with NULL (NaN/NA) comparisons counted as not true."""
    if series.dtype == bool:
        return series.to_numpy()
    return np.asarray(series.astype(object).fillna(False), dtype=bool)


@dataclass(frozen=True)
class Col:
    name: str

    def columns(self) -> frozenset[str]:
        return frozenset({self.name})

    def evaluate(self, df: pd.DataFrame) -> pd.Series:
        return df[self.name]

    def to_sql(self, dialect: Dialect) -> str:
        return quote_ident(self.name)


@dataclass(frozen=True)
class Lit:
    value: Any

    def columns(self) -> frozenset[str]:
        return frozenset()

    def evaluate(self, df: pd.DataFrame) -> Any:
        return self.value

    def to_sql(self, dialect: Dialect) -> str:
        return quote_literal(self.value)


@dataclass(frozen=True)
class RegexRewrite:
    """Rewrite a value that fully matches `pattern` by `replacement` (``\\1`` group references).

    Anchoring to the whole value makes Python's `re.sub`, PostgreSQL's and
    DuckDB's `regexp_replace` agree: there is at most one match to replace.
    """

    column: str
    pattern: str
    replacement: str

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> pd.Series:
        return df[self.column].str.replace(f"^(?:{self.pattern})$", self.replacement, regex=True)

    def to_sql(self, dialect: Dialect) -> str:
        return (
            f"regexp_replace({quote_ident(self.column)}, {quote_literal(f'^(?:{self.pattern})$')}, "
            f"{quote_literal(self.replacement)})"
        )


_UPPER, _LOWER = "ABCDEFGHIJKLMNOPQRSTUVWXYZ", "abcdefghijklmnopqrstuvwxyz"


@dataclass(frozen=True)
class AsciiCase:
    """The value with its ASCII letters in one case and every other character as it is.

    `translate` rather than lower/upper: those follow each engine's locale (and
    Python's Unicode rules) for other letters, so the executors could differ.
    """

    column: str
    upper: bool

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> pd.Series:
        table = str.maketrans(_LOWER, _UPPER) if self.upper else str.maketrans(_UPPER, _LOWER)
        return df[self.column].str.translate(table)

    def to_sql(self, dialect: Dialect) -> str:
        src, dst = (_LOWER, _UPPER) if self.upper else (_UPPER, _LOWER)
        return f"translate({quote_ident(self.column)}, {quote_literal(src)}, {quote_literal(dst)})"


@dataclass(frozen=True)
class ZeroPad:
    """The value with '0's in front up to `width` characters; a longer value is left whole (SQL's bare
    lpad would cut it)."""

    column: str
    width: int

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> pd.Series:
        return df[self.column].str.pad(self.width, side="left", fillchar="0")

    def to_sql(self, dialect: Dialect) -> str:
        col = quote_ident(self.column)
        return f"lpad({col}, CAST(GREATEST(length({col}), {int(self.width)}) AS INTEGER), '0')"


CLOCK12 = r"(0?[1-9]|1[0-2]):([0-5][0-9]) ?([AaPp][Mm])"
"""A 12-hour time: hour, minutes, AM/PM (groups 1-3)."""


@dataclass(frozen=True)
class Clock24:
    """A 12-hour time (`CLOCK12`) as a 24-hour ``H:MM``, the hour padded to `width` digits; any other value
    as it is. The arithmetic sits under a CASE so that no engine casts a value that is not a time."""

    column: str
    width: int

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> pd.Series:
        s = df[self.column]
        parts = s.astype(object).where(s.notna(), "").str.extract(f"^(?:{CLOCK12})$")
        ok = parts[0].notna().to_numpy()
        if not ok.any():
            return s
        hour = parts.loc[ok, 0].astype(int) % 12 + np.where(parts.loc[ok, 2].str.upper() == "PM", 12, 0)
        out = s.astype(object).copy()
        out[ok] = hour.astype(str).str.pad(self.width, side="left", fillchar="0") + ":" + parts.loc[ok, 1]
        return out

    def to_sql(self, dialect: Dialect) -> str:
        col = quote_ident(self.column)
        anchored = quote_literal(f"^(?:{CLOCK12})$")

        def group(i: int) -> str:
            return f"regexp_replace({col}, {anchored}, {quote_literal(chr(92) + str(i))})"

        hour = f"CAST({group(1)} AS INTEGER) % 12 + CASE WHEN upper({group(3)}) = 'PM' THEN 12 ELSE 0 END"
        text = f"CAST({hour} AS TEXT)"
        if self.width > 1:
            text = f"lpad({text}, {int(self.width)}, '0')"
        return f"CASE WHEN {_full_match_sql(col, CLOCK12, dialect)} THEN {text} || ':' || {group(2)} ELSE {col} END"


Rewrite = RegexRewrite | AsciiCase | ZeroPad | Clock24
"""A value computed from the cell itself: what a learned format change writes."""


@dataclass(frozen=True)
class Stat:
    """A whole-column statistic (mean or mode) over the rows whose value is present and not `exclude`.

    In SQL it is a scalar subquery, so it reads the table as the statement
    started; the compiler schedules it accordingly. Mode ties break to the
    smallest value in binary (C) order on every engine.
    """

    column: str
    stat: Literal["mean", "mode"]
    exclude: Any
    table: str = ""

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> Any:
        s = df[self.column]
        keep = ~missing(s)
        if self.exclude is not None:
            keep &= _bool(s != self.exclude)
        s = s[keep]
        if s.empty:
            return None
        if self.stat == "mean":
            return float(s.astype(float).mean())
        counts = s.value_counts()
        top = counts[counts == counts.max()].index
        return plain(min(top))

    def with_table(self, table: str) -> Stat:
        return Stat(self.column, self.stat, self.exclude, table)

    def to_sql(self, dialect: Dialect) -> str:
        from rlqopt.connectors import quote_qualified

        col = quote_ident(self.column)
        where = present_sql(col) + ("" if self.exclude is None else f" AND {col} <> {quote_literal(self.exclude)}")
        src = quote_qualified(self.table)
        if self.stat == "mean":
            return f"(SELECT avg({col}) FROM {src} WHERE {where})"
        order = f'{col} COLLATE "C"' if dialect == "postgres" else col
        return f"(SELECT {col} FROM {src} WHERE {where} GROUP BY {col} ORDER BY count(*) DESC, {order} LIMIT 1)"


Value = Col | Lit | Rewrite | Stat


@dataclass(frozen=True)
class Eq:
    column: str
    value: Any

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> np.ndarray:
        if self.value is None:
            return np.asarray(df[self.column].isna(), dtype=bool)
        return _bool(df[self.column] == self.value)

    def to_sql(self, dialect: Dialect) -> str:
        if self.value is None:
            return f"{quote_ident(self.column)} IS NULL"
        return f"{quote_ident(self.column)} = {quote_literal(self.value)}"


@dataclass(frozen=True)
class In:
    column: str
    values: tuple[Any, ...]

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> np.ndarray:
        return np.asarray(df[self.column].isin(list(self.values)), dtype=bool)

    def to_sql(self, dialect: Dialect) -> str:
        if not self.values:
            return "FALSE"
        return f"{quote_ident(self.column)} IN ({', '.join(quote_literal(v) for v in self.values)})"


@dataclass(frozen=True)
class Cmp:
    """``column > bound`` or ``column < bound``."""

    column: str
    op: Literal[">", "<"]
    bound: Any

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> np.ndarray:
        s = df[self.column]
        return _bool(s > self.bound if self.op == ">" else s < self.bound)

    def to_sql(self, dialect: Dialect) -> str:
        return f"{quote_ident(self.column)} {self.op} {quote_literal(self.bound)}"


@dataclass(frozen=True)
class FullMatch:
    column: str
    pattern: str

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> np.ndarray:
        return _full_match(df[self.column], self.pattern)

    def to_sql(self, dialect: Dialect) -> str:
        return _full_match_sql(quote_ident(self.column), self.pattern, dialect)


def _full_match(s: pd.Series, pattern: str) -> np.ndarray:
    """Matched once per distinct value: the search scores a block's columns at every step, and most columns
    repeat their values."""
    codes, uniques = pd.factorize(s)
    if not len(uniques):
        return np.zeros(len(s), dtype=bool)
    matched = _bool(pd.Series(uniques, dtype=object).str.fullmatch(pattern))
    return np.where(codes >= 0, matched[np.maximum(codes, 0)], False)


def _full_match_sql(expr_sql: str, pattern: str, dialect: Dialect) -> str:
    if dialect == "duckdb":
        return f"regexp_full_match({expr_sql}, {quote_literal(pattern)})"
    return f"{expr_sql} ~ {quote_literal(f'^(?:{pattern})$')}"


@dataclass(frozen=True)
class Present:
    """The cell holds a value (it is not `missing`)."""

    column: str

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> np.ndarray:
        return ~missing(df[self.column])

    def to_sql(self, dialect: Dialect) -> str:
        return present_sql(quote_ident(self.column))


@dataclass(frozen=True)
class Reformable:
    """The cell is present, outside the column's learned format `conform`, not fully matching `keep` (when
    given), and inside the format once `rewrite` is applied: the only cells a format change may touch."""

    column: str
    conform: str
    rewrite: Rewrite
    keep: str = ""

    def columns(self) -> frozenset[str]:
        return frozenset({self.column})

    def evaluate(self, df: pd.DataFrame) -> np.ndarray:
        """Judged once per distinct value of a text column for the life of the condition: the verdict reads the
        cell alone, and the search asks it of the same values on block after block."""
        s = df[self.column]
        if s.dtype != object:
            return self._judged(df)
        values = s.to_numpy()
        seen = _verdicts(self)
        try:
            new = [v for v in dict.fromkeys(values) if v not in seen]
        except TypeError:  # a value that does not hash
            return self._judged(df)
        if new:
            judged = self._judged(pd.DataFrame({self.column: pd.Series(new, dtype=object)}))
            seen.update(zip(new, judged.tolist(), strict=True))
        return np.fromiter((seen[v] for v in values), bool, len(values))

    def _judged(self, df: pd.DataFrame) -> np.ndarray:
        s = df[self.column]
        out = ~missing(s) & ~_full_match(s, self.conform)
        if self.keep:
            out &= ~_full_match(s, self.keep)
        if not out.any():
            return out
        rows = np.flatnonzero(out)  # rewritten only where it could matter: a column's few cells outside its format
        text = np.array([isinstance(v, str) for v in s.to_numpy(dtype=object)[rows]], dtype=bool)
        out[rows[~text]] = False  # a value that is not text has no rewrite (as pandas' `.str` reads it)
        if text.any():
            out[rows[text]] = _full_match(self.rewrite.evaluate(df.iloc[rows[text]]), self.conform)
        return out

    def to_sql(self, dialect: Dialect) -> str:
        col = quote_ident(self.column)
        parts = [present_sql(col), f"NOT ({_full_match_sql(col, self.conform, dialect)})"]
        if self.keep:
            parts.append(f"NOT ({_full_match_sql(col, self.keep, dialect)})")
        parts.append(_full_match_sql(f"({self.rewrite.to_sql(dialect)})", self.conform, dialect))
        return " AND ".join(f"({p})" for p in parts)


@functools.lru_cache(maxsize=256)
def _verdicts(cond: Reformable) -> dict[Any, bool]:
    """A format change's verdicts so far, per value (its steps are made afresh from the change each time)."""
    return {}


@dataclass(frozen=True)
class And:
    parts: tuple[Cond, ...]

    def columns(self) -> frozenset[str]:
        return frozenset().union(*(p.columns() for p in self.parts))

    def evaluate(self, df: pd.DataFrame) -> np.ndarray:
        out = np.ones(len(df), dtype=bool)
        for part in self.parts:
            out &= part.evaluate(df)
        return out

    def to_sql(self, dialect: Dialect) -> str:
        return " AND ".join(f"({p.to_sql(dialect)})" for p in self.parts) if self.parts else "TRUE"


Cond = Eq | In | Cmp | FullMatch | Present | Reformable | And


def conjunction(pairs: tuple[tuple[str, Any], ...]) -> Cond:
    """The condition ``a1 = v1 AND a2 = v2 ...`` used by conditional assignment and deletion."""
    parts = tuple(Eq(a, v) for a, v in pairs)
    return parts[0] if len(parts) == 1 else And(parts)


_Second = dict[str | None, dict[Any, list[int]]]  # a second equality's column (None: none) -> its value -> conditions


@dataclass(frozen=True, eq=False)
class Screen:
    """Many conditions evaluated together, fast: each is screened by its first equality (one `isin` per
    column for all of them), and only those whose screen some row passes are evaluated, on those rows.
    Repairs found on the table (one condition per misfit row) number in the hundreds, and the search
    evaluates them at every step. Many share their first value (a typo repeated in 50 rows, each keyed by
    its own row's other values), so a row that passes is matched on the second equality by lookup too,
    rather than tried against each of them."""

    conds: tuple[Cond, ...]

    def __post_init__(self) -> None:
        by_column: dict[str, dict[Any, _Second]] = {}
        rest: list[int] = []
        for i, cond in enumerate(self.conds):
            parts = cond.parts if isinstance(cond, And) else (cond,)
            eqs = [p for p in parts[:2] if isinstance(p, Eq) and p.value is not None]
            if not eqs or eqs[0] is not parts[0]:
                rest.append(i)
                continue
            second = eqs[1] if len(eqs) > 1 else None
            by_value = by_column.setdefault(eqs[0].column, {}).setdefault(eqs[0].value, {})
            by_second = by_value.setdefault(second.column if second else None, {})
            by_second.setdefault(second.value if second else None, []).append(i)
        object.__setattr__(self, "_by_column", by_column)
        object.__setattr__(self, "_rest", rest)

    def hits(self, df: pd.DataFrame) -> dict[int, np.ndarray]:
        """Per condition that some row of `df` meets, the positions of those rows (ascending)."""
        out: dict[int, list[int]] = {}
        by_column: dict[str, dict[Any, _Second]] = self._by_column  # type: ignore[attr-defined]
        cells = _Cells(df)
        for column, by_value in by_column.items():
            values = cells(column)
            if len(df) > _SMALL:
                passing = [int(r) for r in np.flatnonzero(_bool(df[column].isin(list(by_value))))]
            else:
                passing = [r for r, v in enumerate(values) if plain(v) in by_value]
            for row in passing:
                for second, by_second in by_value.get(plain(values[row]), {}).items():
                    key = None if second is None else plain(cells(second)[row])
                    for i in by_second.get(key, ()):
                        if _holds(self.conds[i], cells, row):
                            out.setdefault(i, []).append(row)
        found = {i: np.asarray(rows, dtype=np.intp) for i, rows in out.items()}
        for i in self._rest:  # type: ignore[attr-defined]
            rows = np.flatnonzero(self.conds[i].evaluate(df))
            if len(rows):
                found[i] = rows
        return found

    def each(self, df: pd.DataFrame) -> dict[int, np.ndarray]:
        """Per condition that some row of `df` meets, its row mask."""
        out = {}
        for i, rows in self.hits(df).items():
            mask = np.zeros(len(df), dtype=bool)
            mask[rows] = True
            out[i] = mask
        return out

    def any(self, df: pd.DataFrame) -> np.ndarray:
        out = np.zeros(len(df), dtype=bool)
        for rows in self.hits(df).values():
            out[rows] = True
        return out


_SMALL = 32  # rows up to which a screen looks values up one by one rather than with one `isin` per column


class _Cells:
    """A frame's columns as object arrays, each read once (a small frame's all at once: pandas' cost is per
    call, and the search screens one-row blocks thousands of times)."""

    def __init__(self, df: pd.DataFrame) -> None:
        self.df = df
        self.columns: dict[str, np.ndarray] = {}
        if len(df) <= _SMALL and df.columns.is_unique:
            values = df.to_numpy(dtype=object)
            self.columns = {c: values[:, j] for j, c in enumerate(df.columns)}

    def __call__(self, column: str) -> np.ndarray:
        if column not in self.columns:
            self.columns[column] = self.df[column].to_numpy(dtype=object)
        return self.columns[column]

    def numeric(self, column: str) -> bool:
        return self.df.dtypes[column].kind in "biufcmM"


def _holds(cond: Cond, cells: _Cells, row: int) -> bool:
    """`cond` on one row: equalities and presence read the cell, anything else evaluates on the row."""
    for part in cond.parts if isinstance(cond, And) else (cond,):
        if isinstance(part, Eq) and part.value is not None:
            if plain(cells(part.column)[row]) != part.value:
                return False
        elif isinstance(part, Present):
            value = plain(cells(part.column)[row])
            if value is None or (value == "" and not cells.numeric(part.column)):
                return False
        elif not part.evaluate(cells.df.iloc[row : row + 1])[0]:
            return False
    return True
