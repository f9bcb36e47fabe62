"""Statistical checks over a numeric column: outliers by z-score or MAD, and the correlation of two columns.

Their thresholds are relative to the column's own spread, computed on the
table as it stands (the same aggregates in SQL), so they need no fixed bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pandas as pd

from rlqopt.cleaning.quality.base import CellMask, CellPredicate, QualityFunction, Separability
from rlqopt.connectors import quote_ident, quote_qualified
from rlqopt.connectors.base import Dialect


@dataclass(frozen=True, eq=False)
class ZScoreOutlier(CellPredicate):
    """Parametric outliers: ``|x - mean| > threshold * std`` (sample std, as SQL's stddev_samp)."""

    threshold: float = 3.0
    name: str = "zscore"
    row_local: ClassVar[bool] = False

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
    row_local: ClassVar[bool] = False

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
