"""The shared base of every quality function: the interface search, blocks and pruning see.

Search needs more than a score: it needs the cells that currently violate a
function (dynamic pruning and block-wise search start from them) and how the
function decomposes (`Separability`). Counting functions score ``1 - count /
rows`` and can count in one SQL aggregate, so a table's quality can be
measured inside the engine without pulling it out.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
import pandas as pd

from rlqopt.connectors import quote_qualified
from rlqopt.connectors.base import Connector, Dialect

Separability = Literal["cell", "row", "pair", "table"]
"""How a function decomposes: per cell, per row, per pair of rows (FDs, DCs: what block-wise search uses),
or only over the whole table (correlation, model accuracy)."""
CellMask = dict[str, np.ndarray]


@dataclass(frozen=True)
class Scored:
    """A score with the scores it was made of, so that a table changed in a few columns is re-scored only in
    the terms that read them (`QualityFunction.rescore`). Search scores every candidate this way: a step
    writes one column, and most terms (a learned format per column, say) read another."""

    value: float
    parts: tuple[Scored, ...] = ()
    memo: Any = field(default=None, compare=False)  # what a term keeps to re-score itself (a per-row mask, say)


@dataclass(frozen=True)
class Change:
    """How a table differs from the one a `Scored` was made on: the same rows, changed in `columns` only, and,
    where known, only in the rows of the mask `rows`. A step rewrites one column of a few rows, so a term that
    judges each row alone re-judges those rows, and a term that reads other columns keeps its score."""

    columns: frozenset[str]
    rows: np.ndarray | None = None


def union(masks: Sequence[CellMask]) -> CellMask:
    out: CellMask = {}
    for mask in masks:
        for col, rows in mask.items():
            out[col] = out[col] | rows if col in out else rows.copy()
    return out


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

    def rescore(self, df: pd.DataFrame, before: Scored | None = None, change: Change | None = None) -> Scored:
        """`df`'s score, equal to `score(df)`. `before` is the score of the table that `df` is with `change`
        undone: a function that reads none of the changed columns keeps it. Without both, `df` is scored
        afresh."""
        if before is not None and change is not None and change.columns.isdisjoint(self.attributes()):
            return before
        return Scored(self.score(df))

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

    def rows(self, df: pd.DataFrame) -> int:
        """What the count is a share of: every row, unless a function counts over fewer."""
        return len(df)

    def rows_sql(self, table: str, dialect: Dialect) -> str:
        return f"SELECT count(*) FROM {quote_qualified(table)}"

    def score(self, df: pd.DataFrame) -> float:
        return 1.0 - min(1.0, self.count(df) / max(self.rows(df), 1))

    def score_sql(self, table: str, dialect: Dialect) -> str | None:
        inner = self.count_sql(table, dialect)
        if inner is None:
            return None
        return f"SELECT 1.0 - LEAST(1.0, ({inner}) * 1.0 / GREATEST(({self.rows_sql(table, dialect)}), 1))"

    def count_in(self, conn: Connector, table: str) -> float | None:
        query = self.count_sql(table, conn.dialect)
        return None if query is None else float(conn.fetch(query).rows[0][0])


@dataclass(frozen=True, eq=False)
class CellPredicate(CountingQuality):
    """Base for per-cell checks: one attribute, a vectorised `bad` mask, a matching SQL WHERE."""

    attr: str
    row_local: ClassVar[bool] = True  # a cell's verdict reads its own row alone

    def attributes(self) -> tuple[str, ...]:
        return (self.attr,)

    @abstractmethod
    def bad(self, df: pd.DataFrame) -> np.ndarray: ...

    @abstractmethod
    def bad_sql(self, table: str, dialect: Dialect) -> str: ...

    def count(self, df: pd.DataFrame) -> float:
        return float(self.bad(df).sum())

    def score(self, df: pd.DataFrame) -> float:
        return self.rescore(df).value

    def rescore(self, df: pd.DataFrame, before: Scored | None = None, change: Change | None = None) -> Scored:
        """The score, keeping the mask of bad cells: where a change names its rows, only those are judged
        again (a check whose verdict on a cell reads the whole column, like an outlier test, judges all)."""
        return counted(self, df, self.bad, before, change, row_local=self.row_local)

    def violations(self, df: pd.DataFrame) -> CellMask:
        return {self.attr: self.bad(df)}

    def count_sql(self, table: str, dialect: Dialect) -> str:
        return f"SELECT count(*) FROM {quote_qualified(table)} WHERE {self.bad_sql(table, dialect)}"


def counted(
    term: CountingQuality,
    df: pd.DataFrame,
    judge: Callable[[pd.DataFrame], np.ndarray],
    before: Scored | None,
    change: Change | None,
    *,
    row_local: bool = True,
) -> Scored:
    """The score of a term that counts the rows `judge` marks, keeping the mask: where `change` names its rows
    (and a row's verdict reads that row alone), only those rows are judged again."""
    if before is not None and change is not None:
        if change.columns.isdisjoint(term.attributes()):
            return before
        if row_local and change.rows is not None and before.memo is not None:
            mask = before.memo.copy()
            rows = np.flatnonzero(change.rows)
            mask[rows] = judge(df.iloc[rows])
            return Scored(1.0 - min(1.0, float(mask.sum()) / max(term.rows(df), 1)), memo=mask)
    mask = judge(df)
    return Scored(1.0 - min(1.0, float(mask.sum()) / max(term.rows(df), 1)), memo=mask)
