"""Composable quality functions: what "clean" means, scored in [0, 1] (1 = clean).

Each function is vectorised over a DataFrame and reports the cells that
currently violate it, which is what dynamic pruning and block-wise search
need. Counting functions score ``1 - violations / rows`` and can also count
their violations as one SQL aggregate on a connector (`count_sql`), so a
table's quality can be measured inside the engine without pulling it out.

Functional dependencies count, per left-hand-side group, the rows outside the
group's most common right-hand value: the fewest cells that must change for
the FD to hold. This count falls by one for every minority cell repaired,
which gives greedy search a smooth signal.

A missing cell (NULL or empty, `cleaning.expr.missing`) is no evidence: a row
with a missing cell in an FD's or denial constraint's attributes forms no
group and takes part in no violation, and the per-cell checks exempt it.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pandas as pd

from cleaning.expr import FullMatch, missing, plain, present_sql
from cleaning.textdist import edit_cost
from connectors import quote_ident, quote_literal, quote_qualified
from connectors.base import Connector, Dialect

Separability = Literal["cell", "row", "pair", "table"]
"""How a function decomposes: per cell, per row, per pair of rows (FDs, DCs: what block-wise search uses),
or only over the whole table (correlation, model accuracy)."""
CellMask = dict[str, np.ndarray]


def union(masks: Sequence[CellMask]) -> CellMask:
    out: CellMask = {}
    for mask in masks:
        for col, rows in mask.items():
            out[col] = out[col] | rows if col in out else rows.copy()
    return out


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


class QualityFunction(ABC):
    """A quality function Q(R) in [0, 1]."""

    name: str = ""
    separability: Separability = "cell"

    @abstractmethod
    def attributes(self) -> tuple[str, ...]: ...

    @abstractmethod
    def score(self, df: pd.DataFrame) -> float: ...

    @abstractmethod
    def violations(self, df: pd.DataFrame) -> CellMask:
        """The cells currently violating this function (absent columns: none)."""

    def score_sql(self, table: str, dialect: Dialect) -> str | None:
        """A SELECT giving this function's score in the engine, or None when it cannot be expressed in SQL."""
        return None

    def restrict(self, index: pd.Index) -> QualityFunction:
        """This function as seen by a block of rows; only reference-bound functions need to change."""
        return self

    def terms(self) -> list[QualityFunction]:
        return [self]

    def measure(self, conn: Connector, table: str) -> float | None:
        """The score computed inside the engine (None where SQL cannot express it)."""
        query = self.score_sql(table, conn.dialect)
        if query is None:
            return None
        value = conn.fetch(query).rows[0][0]
        return float(value)


class CountingQuality(QualityFunction):
    """A function that counts violating rows or cells; scores ``1 - count / rows``."""

    @abstractmethod
    def count(self, df: pd.DataFrame) -> float: ...

    def count_sql(self, table: str, dialect: Dialect) -> str | None:
        return None

    def score(self, df: pd.DataFrame) -> float:
        return 1.0 - min(1.0, self.count(df) / max(len(df), 1))

    def score_sql(self, table: str, dialect: Dialect) -> str | None:
        inner = self.count_sql(table, dialect)
        if inner is None:
            return None
        rows = f"(SELECT count(*) FROM {quote_qualified(table)})"
        return f"SELECT 1.0 - LEAST(1.0, ({inner}) * 1.0 / GREATEST({rows}, 1))"

    def count_in(self, conn: Connector, table: str) -> float | None:
        query = self.count_sql(table, conn.dialect)
        return None if query is None else float(conn.fetch(query).rows[0][0])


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

    def _groups(self, df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Over the rows with every attribute present: their positions, group keys, each (key, value)'s
        key and count, and each key's number of distinct right-hand values."""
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
        return rows, keys, key_of, counts, np.bincount(key_of, minlength=n_keys)

    def count(self, df: pd.DataFrame) -> float:
        rows, keys, key_of, counts, _ = self._groups(df)
        if len(rows) == 0:
            return 0.0
        top = np.zeros(int(keys.max()) + 1, dtype=np.int64)
        np.maximum.at(top, key_of, counts)
        return float(len(rows) - top.sum())

    def violations(self, df: pd.DataFrame) -> CellMask:
        rows, keys, _, _, distinct = self._groups(df)
        if len(rows) == 0:
            return {}
        bad = np.zeros(len(df), dtype=bool)
        bad[rows] = distinct[keys] > 1
        return {col: bad for col in self.attributes()}

    def violating_groups(self, df: pd.DataFrame) -> list[np.ndarray]:
        """Row positions of each left-hand-side group that holds more than one right-hand value."""
        rows, keys, _, _, distinct = self._groups(df)
        if len(rows) == 0:
            return []
        bad = np.flatnonzero(distinct > 1)
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
        return [
            rows[order[np.searchsorted(sorted_keys, k) : np.searchsorted(sorted_keys, k, side="right")]] for k in bad
        ]

    def count_sql(self, table: str, dialect: Dialect) -> str:
        lhs = ", ".join(quote_ident(c) for c in self.lhs)
        rhs = quote_ident(self.rhs)
        known = " AND ".join(present_sql(quote_ident(c)) for c in self.attributes())
        return (
            f"SELECT coalesce(sum(n - m), 0) FROM (SELECT sum(c) AS n, max(c) AS m FROM "
            f"(SELECT {lhs}, {rhs}, count(*) AS c FROM {quote_qualified(table)} WHERE {known} "
            f"GROUP BY {lhs}, {rhs}) g GROUP BY {lhs}) h"
        )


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


@dataclass(frozen=True, eq=False)
class CellPredicate(CountingQuality):
    """Base for per-cell checks: one attribute, a vectorised `bad` mask, a matching SQL WHERE."""

    attr: str

    def attributes(self) -> tuple[str, ...]:
        return (self.attr,)

    @abstractmethod
    def bad(self, df: pd.DataFrame) -> np.ndarray: ...

    @abstractmethod
    def bad_sql(self, table: str, dialect: Dialect) -> str: ...

    def count(self, df: pd.DataFrame) -> float:
        return float(self.bad(df).sum())

    def violations(self, df: pd.DataFrame) -> CellMask:
        return {self.attr: self.bad(df)}

    def count_sql(self, table: str, dialect: Dialect) -> str:
        return f"SELECT count(*) FROM {quote_qualified(table)} WHERE {self.bad_sql(table, dialect)}"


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
        ok = FullMatch(self.attr, self.regex).evaluate(df) | np.asarray(s.isin(list(self.ignore)), dtype=bool)
        return _present(df, self.attr) & ~ok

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


@dataclass(frozen=True, eq=False)
class ZScoreOutlier(CellPredicate):
    """Parametric outliers: ``|x - mean| > threshold * std`` (sample std, as SQL's stddev_samp)."""

    threshold: float = 3.0
    name: str = "zscore"

    def bad(self, df: pd.DataFrame) -> np.ndarray:
        s = df[self.attr].astype(float)
        std = s.std()
        if not np.isfinite(std) or std == 0:
            return np.zeros(len(df), dtype=bool)
        return np.asarray(((s - s.mean()).abs() > self.threshold * std).fillna(False), dtype=bool)

    def bad_sql(self, table: str, dialect: Dialect) -> str:
        col = quote_ident(self.attr)
        src = quote_qualified(table)
        stats = f"(SELECT avg({col}) AS m, stddev_samp({col}) AS s FROM {src})"
        return f"abs({col} - (SELECT m FROM {stats} st)) > {float(self.threshold)!r} * (SELECT s FROM {stats} st)"


def _median_sql(expr: str, dialect: Dialect) -> str:
    return f"median({expr})" if dialect == "duckdb" else f"percentile_cont(0.5) WITHIN GROUP (ORDER BY {expr})"


@dataclass(frozen=True, eq=False)
class MADOutlier(CellPredicate):
    """Robust outliers: ``|x - median| > threshold * 1.4826 * MAD``."""

    threshold: float = 3.0
    name: str = "mad"

    def bad(self, df: pd.DataFrame) -> np.ndarray:
        s = df[self.attr].astype(float)
        med = s.median()
        mad = (s - med).abs().median()
        if not np.isfinite(mad) or mad == 0:
            return np.zeros(len(df), dtype=bool)
        return np.asarray(((s - med).abs() > self.threshold * 1.4826 * mad).fillna(False), dtype=bool)

    def bad_sql(self, table: str, dialect: Dialect) -> str:
        col = quote_ident(self.attr)
        src = quote_qualified(table)
        med = f"(SELECT {_median_sql(col, dialect)} FROM {src})"
        mad = f"(SELECT {_median_sql(f'abs({col} - {med})', dialect)} FROM {src})"
        return f"abs({col} - {med}) > {float(self.threshold) * 1.4826!r} * {mad} AND {mad} > 0"


@dataclass(frozen=True, eq=False)
class Correlation(QualityFunction):
    """Two numeric attributes should correlate at least `min_abs` (Pearson); scores ``min(1, |r| / min_abs)``.

    The cells it blames are those with a standardised residual above 2 from
    the least-squares line: the points pulling the correlation down most.
    """

    x: str
    y: str
    min_abs: float = 0.8
    name: str = "correlation"
    separability: Separability = "table"

    def attributes(self) -> tuple[str, ...]:
        return (self.x, self.y)

    def _r(self, df: pd.DataFrame) -> float:
        r = df[self.x].astype(float).corr(df[self.y].astype(float))
        return 0.0 if not np.isfinite(r) else float(r)

    def score(self, df: pd.DataFrame) -> float:
        return min(1.0, abs(self._r(df)) / self.min_abs)

    def violations(self, df: pd.DataFrame) -> CellMask:
        x, y = df[self.x].astype(float), df[self.y].astype(float)
        ok = np.asarray(x.notna() & y.notna(), dtype=bool)
        rows = np.zeros(len(df), dtype=bool)
        if ok.sum() < 3 or x[ok].std() == 0:
            return {}
        slope, intercept = np.polyfit(x[ok], y[ok], 1)
        resid = (y - (slope * x + intercept)).to_numpy()
        spread = np.nanstd(resid[ok])
        if spread > 0:
            rows[ok] = np.abs(resid[ok]) > 2 * spread
        return {self.x: rows, self.y: rows}

    def score_sql(self, table: str, dialect: Dialect) -> str:
        r = f"abs(coalesce(corr({quote_ident(self.x)}, {quote_ident(self.y)}), 0))"
        return f"SELECT LEAST(1.0, {r} / {float(self.min_abs)!r}) FROM {quote_qualified(table)}"


@dataclass(frozen=True, eq=False)
class ModelAccuracy(QualityFunction):
    """ML-oriented quality: the cross-validated accuracy of a classifier predicting `label` from `features`.

    Cross-validated predictions give every row a held-out prediction, so the
    violating cells are the labels the model gets wrong.
    """

    label: str
    features: tuple[str, ...]
    model: Literal["tree", "logistic"] = "tree"
    folds: int = 3
    seed: int = 0
    name: str = "model_accuracy"
    separability: Separability = "table"

    def attributes(self) -> tuple[str, ...]:
        return (*self.features, self.label)

    def _predictions(self, df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray] | None:
        from sklearn.linear_model import LogisticRegression
        from sklearn.model_selection import KFold, cross_val_predict
        from sklearn.tree import DecisionTreeClassifier

        known = _present(df, self.label)
        data = df[known]
        if len(data) < 2 * self.folds or data[self.label].nunique() < 2:
            return None
        x = np.column_stack(
            [
                data[f].astype(float).fillna(0).to_numpy()
                if pd.api.types.is_numeric_dtype(data[f])
                else pd.factorize(data[f])[0]
                for f in self.features
            ]
        )
        y = pd.factorize(data[self.label])[0]
        clf = (
            DecisionTreeClassifier(max_depth=6, random_state=self.seed)
            if self.model == "tree"
            else LogisticRegression(max_iter=500)
        )
        pred = cross_val_predict(clf, x, y, cv=KFold(self.folds, shuffle=True, random_state=self.seed))
        return np.asarray(known, dtype=bool), pred != y

    def score(self, df: pd.DataFrame) -> float:
        out = self._predictions(df)
        return 1.0 if out is None else float(1.0 - out[1].mean())

    def violations(self, df: pd.DataFrame) -> CellMask:
        out = self._predictions(df)
        if out is None:
            return {}
        known, wrong = out
        rows = np.zeros(len(df), dtype=bool)
        rows[np.flatnonzero(known)[wrong]] = True
        return {self.label: rows}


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


@dataclass(frozen=True, eq=False)
class WeightedSum(QualityFunction):
    """``sum(w_i * Q_i) / sum(w_i)``: stays in [0, 1]."""

    parts: tuple[tuple[float, QualityFunction], ...]
    name: str = "weighted_sum"

    def attributes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(a for _, q in self.parts for a in q.attributes()))

    def score(self, df: pd.DataFrame) -> float:
        total = sum(w for w, _ in self.parts)
        return sum(w * q.score(df) for w, q in self.parts) / total if total else 1.0

    def violations(self, df: pd.DataFrame) -> CellMask:
        return union([q.violations(df) for _, q in self.parts])

    def restrict(self, index: pd.Index) -> WeightedSum:
        return WeightedSum(tuple((w, q.restrict(index)) for w, q in self.parts), self.name)

    def terms(self) -> list[QualityFunction]:
        return [t for _, q in self.parts for t in q.terms()]

    def score_sql(self, table: str, dialect: Dialect) -> str | None:
        subs = [q.score_sql(table, dialect) for _, q in self.parts]
        if any(s is None for s in subs):
            return None
        total = sum(w for w, _ in self.parts)
        body = " + ".join(f"{float(w)!r} * ({s})" for (w, _), s in zip(self.parts, subs, strict=True))
        return f"SELECT ({body}) / {float(total)!r}"


@dataclass(frozen=True, eq=False)
class Product(QualityFunction):
    """``prod(Q_i)``: any one function at 0 makes the whole table unacceptable."""

    parts: tuple[QualityFunction, ...]
    name: str = "product"

    def attributes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(a for q in self.parts for a in q.attributes()))

    def score(self, df: pd.DataFrame) -> float:
        return float(np.prod([q.score(df) for q in self.parts]))

    def violations(self, df: pd.DataFrame) -> CellMask:
        return union([q.violations(df) for q in self.parts])

    def restrict(self, index: pd.Index) -> Product:
        return Product(tuple(q.restrict(index) for q in self.parts), self.name)

    def terms(self) -> list[QualityFunction]:
        return [t for q in self.parts for t in q.terms()]

    def score_sql(self, table: str, dialect: Dialect) -> str | None:
        subs = [q.score_sql(table, dialect) for q in self.parts]
        if any(s is None for s in subs):
            return None
        return "SELECT " + " * ".join(f"({s})" for s in subs)
