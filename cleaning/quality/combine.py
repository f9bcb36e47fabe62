"""Composing quality functions: a weighted sum (the default) or a product."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from rlqopt.cleaning.quality.base import CellMask, Change, QualityFunction, Scored, union
from rlqopt.connectors.base import Dialect


def _rescored(
    parts: Sequence[QualityFunction], df: pd.DataFrame, before: Scored | None, change: Change | None
) -> tuple[Scored, ...]:
    if before is None or change is None:
        return tuple(q.rescore(df) for q in parts)
    return tuple(q.rescore(df, b, change) for q, b in zip(parts, before.parts, strict=True))


@dataclass(frozen=True, eq=False)
class WeightedSum(QualityFunction):
    """``sum(w_i * Q_i) / sum(w_i)``: stays in [0, 1]."""

    parts: tuple[tuple[float, QualityFunction], ...]
    name: str = "weighted_sum"

    def attributes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(a for _, q in self.parts for a in q.attributes()))

    def score(self, df: pd.DataFrame) -> float:
        return self.rescore(df).value

    def rescore(self, df: pd.DataFrame, before: Scored | None = None, change: Change | None = None) -> Scored:
        parts = _rescored([q for _, q in self.parts], df, before, change)
        total = sum(w for w, _ in self.parts)
        value = sum(w * p.value for (w, _), p in zip(self.parts, parts, strict=True)) / total if total else 1.0
        return Scored(value, parts)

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
        return self.rescore(df).value

    def rescore(self, df: pd.DataFrame, before: Scored | None = None, change: Change | None = None) -> Scored:
        parts = _rescored(self.parts, df, before, change)
        return Scored(float(np.prod([p.value for p in parts])), parts)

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
