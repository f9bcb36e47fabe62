"""The `Connector` protocol and the typed values that cross it.

Results are plain dataclasses rather than driver cursors so that callers never
depend on psycopg or duckdb types, and so results from the two engines can be
compared directly in tests.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import pandas as pd

Dialect = Literal["postgres", "duckdb"]
Params = Sequence[Any] | None


class ConnectorError(Exception):
    """Base class for every error a connector raises on purpose."""


class ConfigError(ConnectorError):
    """The connector could not be built from its settings (bad DSN, unreachable server, bad path)."""


class UnknownTableError(ConnectorError):
    """A table named by the caller does not exist in the catalog."""

    def __init__(self, table: str) -> None:
        super().__init__(f"unknown table: {table!r}")
        self.table = table


class QueryError(ConnectorError):
    """The engine rejected a statement; `message` is the engine's own text."""

    def __init__(self, message: str, sql: str) -> None:
        super().__init__(message)
        self.sql = sql


class QueryTimeout(ConnectorError):
    """A statement ran past its time limit and was cancelled; the connection is still usable."""

    def __init__(self, timeout_s: float, sql: str) -> None:
        super().__init__(f"statement cancelled after {timeout_s:g}s")
        self.timeout_s = timeout_s
        self.sql = sql


@dataclass(frozen=True)
class QueryResult:
    columns: list[str]
    rows: list[tuple[Any, ...]]


@dataclass(frozen=True)
class ExplainResult:
    """The engine's estimate for a statement.

    `join_tree` is the shape of the joins as the engine will run them: a table
    name for a scan, or a 2-tuple for a join, so tests can check a forced order.
    DuckDB has no cost model of its own; its `cost` is the sum of the
    estimated cardinalities of all operators (a C_out-like figure).
    """

    rows: float
    cost: float
    join_tree: Any
    raw: Any = field(repr=False, compare=False)


@dataclass(frozen=True)
class TimedRun:
    seconds: float
    rows: int


@dataclass(frozen=True)
class ColumnStats:
    name: str
    ndv: int
    null_frac: float


TableVersion = tuple[Any, ...]
"""A cheap fingerprint of a table's state (sizes, analyse times): it differs once the table's statistics would."""


@dataclass(frozen=True)
class TableSample:
    """A bounded sample of a table, kept by the engine under `relation` (an unqualified name) for estimators."""

    relation: str
    rows: int


@dataclass(frozen=True)
class TableStats:
    """A table's row count, per-column NDV and null fraction (keyed by stored column name), and indexed columns.

    `columns` may lack a column the engine keeps no statistics for. `version` is the table's
    `Connector.table_version` when these were read; `sample` is set where the engine keeps one (DuckDB).
    """

    table: str
    rows: int
    columns: dict[str, ColumnStats]
    indexed_columns: frozenset[str]
    version: TableVersion = ()
    sample: TableSample | None = None


@runtime_checkable
class Connector(Protocol):
    """What rlqopt needs from a SQL engine.

    Methods take SQL text plus positional `params` (``%s`` placeholders on both
    engines) so user values never get spliced into SQL. Every call runs under a
    statement timeout (the connector's `statement_timeout_s`, from
    `Settings.statement_timeout_s`, or the `timeout_s` a method takes) and raises
    `QueryTimeout` past it, with the statement cancelled and the connection usable.
    """

    dialect: Dialect

    def execute(self, sql: str, params: Params = None) -> None: ...

    def execute_atomic(self, statements: Sequence[str]) -> None:
        """Run `statements` in one transaction: all of them take effect, or none does."""
        ...

    def fetch(self, sql: str, params: Params = None) -> QueryResult: ...

    def fetch_df(self, sql: str, params: Params = None) -> pd.DataFrame: ...

    def copy_in(self, table: str, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> int: ...

    def load_csv(self, table: str, path: Path, *, header: bool = True, delimiter: str = ",") -> int: ...

    def load_parquet(self, table: str, path: Path) -> int: ...

    def load_df(self, table: str, df: pd.DataFrame) -> int: ...

    def explain(self, sql: str) -> ExplainResult: ...

    def explain_with_join_order(self, sql: str) -> ExplainResult: ...

    def explain_analyze(self, sql: str, timeout_s: float | None = None, *, forced: bool = False) -> Any:
        """Run `sql` (in its written join order when `forced`) and return the engine's plan with actual row counts,
        as the engine's own JSON (PostgreSQL: the "Plan" object; DuckDB: the profile)."""
        ...

    def run_timed(self, sql: str, timeout_s: float) -> TimedRun: ...

    def run_with_join_order(self, sql: str, timeout_s: float | None = None) -> QueryResult: ...

    def stats(self, table: str) -> TableStats:
        """From the engine's own statistics and bounded samples: never a scan of the whole table."""
        ...

    def exact_stats(self, table: str) -> TableStats:
        """Counted over every row (a full scan): for harnesses that need exact numbers, never for serving."""
        ...

    def table_version(self, table: str) -> TableVersion:
        """One catalog query, no scan; compare two to learn whether `stats` would change."""
        ...

    def tables(self) -> list[str]: ...

    def table_name(self, name: str) -> str | None:
        """The stored name of the table or view that `name` binds to as a quoted identifier, else None.

        `name` may be schema-qualified (``schema.table``); see `connectors.identifiers` for the rules.
        """
        ...

    def columns(self, table: str) -> list[tuple[str, str]]:
        """(stored name, type) of each column of the table `table` binds to as a quoted identifier."""
        ...

    def close(self) -> None: ...
