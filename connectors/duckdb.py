"""Embedded DuckDB, from a database file or ``:memory:``.

A DuckDB connection is not safe to use from several threads at once, so every
call holds one lock; `interrupt()` is the exception DuckDB makes for
cancelling from another thread, which is how timeouts work here.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import duckdb
import pandas as pd

from connectors.base import (
    ColumnStats,
    ConfigError,
    Dialect,
    ExplainResult,
    Params,
    QueryError,
    QueryResult,
    QueryTimeout,
    TableStats,
    TimedRun,
    UnknownTableError,
)
from connectors.plan_tree import duckdb_estimates, duckdb_join_tree
from connectors.quoting import quote_ident, quote_literal, quote_qualified

_FORCED_OPTIMIZERS = ("join_order", "build_side_probe_side")


def _placeholders(sql_text: str, params: Params) -> str:
    """Accept the same ``%s`` placeholders as the Postgres connector."""
    return sql_text.replace("%s", "?") if params else sql_text


class DuckDBConnector:
    dialect: Dialect = "duckdb"

    def __init__(self, path: str | Path = ":memory:", *, read_only: bool = False) -> None:
        target = str(path)
        if target != ":memory:":
            parent = Path(target).parent
            if not parent.is_dir():
                raise ConfigError(f"DuckDB directory does not exist: {parent}")
            if read_only and not Path(target).exists():
                raise ConfigError(f"DuckDB file does not exist: {target}")
        try:
            self._conn = duckdb.connect(target, read_only=read_only)
        except duckdb.Error as exc:
            raise ConfigError(f"cannot open DuckDB database {target!r}: {exc}") from None
        self.path = target
        self._lock = threading.RLock()

    # -- plumbing ---------------------------------------------------------

    def _run(self, sql_text: str, params: Params = None) -> duckdb.DuckDBPyConnection:
        try:
            return self._conn.execute(_placeholders(sql_text, params), list(params) if params else None)
        except duckdb.Error as exc:
            raise QueryError(str(exc).strip(), sql_text) from exc

    @staticmethod
    def _result(cur: duckdb.DuckDBPyConnection) -> QueryResult:
        if cur.description is None:
            return QueryResult([], [])
        return QueryResult([d[0] for d in cur.description], [tuple(r) for r in cur.fetchall()])

    @contextmanager
    def _deadline(self, sql_text: str, timeout_s: float | None) -> Iterator[None]:
        """Interrupt the running statement after `timeout_s` and raise `QueryTimeout`."""
        if timeout_s is None:
            yield
            return
        fired = threading.Event()

        def fire() -> None:
            fired.set()
            self._conn.interrupt()

        timer = threading.Timer(timeout_s, fire)
        timer.start()
        try:
            yield
        except QueryError as exc:
            if fired.is_set():
                raise QueryTimeout(timeout_s, sql_text) from exc
            raise
        finally:
            timer.cancel()

    @contextmanager
    def _forced_join_order(self) -> Iterator[None]:
        """Disable DuckDB's join reordering for the block, then restore the previous setting."""
        previous = self._conn.execute("SELECT current_setting('disabled_optimizers')").fetchone()
        before = str(previous[0]) if previous and previous[0] else ""
        wanted = sorted({*filter(None, before.split(",")), *_FORCED_OPTIMIZERS})
        self._conn.execute(f"SET disabled_optimizers = {quote_literal(','.join(wanted))}")
        try:
            yield
        finally:
            self._conn.execute(f"SET disabled_optimizers = {quote_literal(before)}")

    # -- statements -------------------------------------------------------

    def execute(self, sql_text: str, params: Params = None) -> None:
        with self._lock:
            self._run(sql_text, params)

    def execute_atomic(self, statements: Sequence[str]) -> None:
        with self._lock:
            self._conn.execute("BEGIN TRANSACTION")
            try:
                for statement in statements:
                    self._run(statement)
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    def fetch(self, sql_text: str, params: Params = None) -> QueryResult:
        with self._lock:
            return self._result(self._run(sql_text, params))

    def fetch_df(self, sql_text: str, params: Params = None) -> pd.DataFrame:
        with self._lock:
            return self._run(sql_text, params).df()

    def run_timed(self, sql_text: str, timeout_s: float) -> TimedRun:
        """Wall time of running `sql_text` and fetching every row."""
        with self._lock, self._deadline(sql_text, timeout_s):
            start = time.perf_counter()
            cur = self._run(sql_text)
            rows = len(cur.fetchall()) if cur.description is not None else 0
            return TimedRun(time.perf_counter() - start, rows)

    def run_with_join_order(self, sql_text: str, timeout_s: float | None = None) -> QueryResult:
        with self._lock, self._forced_join_order(), self._deadline(sql_text, timeout_s):
            return self._result(self._run(sql_text))

    def _explain(self, sql_text: str) -> ExplainResult:
        row = self._run("EXPLAIN (FORMAT JSON) " + sql_text).fetchone()
        assert row is not None
        raw = json.loads(row[1])
        root = raw[0]
        rows, cost = duckdb_estimates(root)
        return ExplainResult(rows, cost, duckdb_join_tree(root), raw)

    def explain(self, sql_text: str) -> ExplainResult:
        with self._lock:
            return self._explain(sql_text)

    def explain_with_join_order(self, sql_text: str) -> ExplainResult:
        with self._lock, self._forced_join_order():
            return self._explain(sql_text)

    # -- loading ----------------------------------------------------------

    def _require_table(self, table: str) -> None:
        if table.split(".")[-1] not in self.tables():
            raise UnknownTableError(table)

    def _count(self, table: str) -> int:
        row = self._run(f"SELECT count(*) FROM {quote_qualified(table)}").fetchone()
        return int(row[0]) if row else 0

    def _insert_frame(self, table: str, df: pd.DataFrame, *, create: bool = False) -> int:
        with self._lock:
            self._conn.register("__rlqopt_frame", df)
            try:
                if create:
                    self._run(f"CREATE TABLE {quote_qualified(table)} AS SELECT * FROM __rlqopt_frame")
                else:
                    self._run(f"INSERT INTO {quote_qualified(table)} BY NAME SELECT * FROM __rlqopt_frame")
            finally:
                self._conn.unregister("__rlqopt_frame")
        return len(df)

    def copy_in(self, table: str, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> int:
        self._require_table(table)
        return self._insert_frame(table, pd.DataFrame(list(rows), columns=list(columns)))

    def load_df(self, table: str, df: pd.DataFrame) -> int:
        """Load a DataFrame, creating the table from its dtypes if it does not exist."""
        return self._insert_frame(table, df, create=table.split(".")[-1] not in self.tables())

    def load_csv(self, table: str, path: Path, *, header: bool = True, delimiter: str = ",") -> int:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"CSV file not found: {path}")
        self._require_table(table)
        with self._lock:
            before = self._count(table)
            self._run(
                f"COPY {quote_qualified(table)} FROM {quote_literal(str(path))} "
                f"(FORMAT csv, HEADER {'true' if header else 'false'}, DELIMITER {quote_literal(delimiter)})"
            )
            return self._count(table) - before

    def load_parquet(self, table: str, path: Path) -> int:
        path = Path(path)
        if not path.exists():
            raise ConfigError(f"Parquet file not found: {path}")
        self._require_table(table)
        with self._lock:
            before = self._count(table)
            self._run(
                f"INSERT INTO {quote_qualified(table)} BY NAME SELECT * FROM read_parquet({quote_literal(str(path))})"
            )
            return self._count(table) - before

    # -- catalog ----------------------------------------------------------

    def tables(self) -> list[str]:
        rows = self.fetch(
            "SELECT table_name FROM duckdb_tables() WHERE schema_name = current_schema() "
            "UNION SELECT view_name FROM duckdb_views() WHERE schema_name = current_schema() AND NOT internal "
            "ORDER BY 1"
        ).rows
        return [r[0] for r in rows]

    def columns(self, table: str) -> list[tuple[str, str]]:
        self._require_table(table)
        rows = self.fetch(
            "SELECT column_name, data_type FROM duckdb_columns() "
            "WHERE schema_name = current_schema() AND table_name = %s ORDER BY column_index",
            [table.split(".")[-1]],
        ).rows
        return [(r[0], r[1]) for r in rows]

    def _indexed_columns(self, table: str) -> frozenset[str]:
        name = table.split(".")[-1]
        keyed = self.fetch(
            "SELECT constraint_column_names FROM duckdb_constraints() "
            "WHERE table_name = %s AND constraint_type IN ('PRIMARY KEY', 'UNIQUE')",
            [name],
        ).rows
        indexed = {cols[0] for (cols,) in keyed if cols}
        for (expressions,) in self.fetch("SELECT expressions FROM duckdb_indexes() WHERE table_name = %s", [name]).rows:
            first = re.findall(r"[A-Za-z_][A-Za-z0-9_]*", str(expressions))
            if first:
                indexed.add(first[0])
        return frozenset(indexed)

    def stats(self, table: str) -> TableStats:
        cols = self.columns(table)
        parts = ["count(*)"] + [f"count(DISTINCT {quote_ident(c)}), count({quote_ident(c)})" for c, _ in cols]
        with self._lock:
            counts = self._run(f"SELECT {', '.join(parts)} FROM {quote_qualified(table)}").fetchone()
        assert counts is not None
        n = int(counts[0])
        columns = {
            name: ColumnStats(name, int(counts[1 + 2 * i]), (n - int(counts[2 + 2 * i])) / n if n else 0.0)
            for i, (name, _) in enumerate(cols)
        }
        return TableStats(table, n, columns, self._indexed_columns(table))

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    def __enter__(self) -> DuckDBConnector:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
