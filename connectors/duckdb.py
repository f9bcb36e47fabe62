"""Embedded DuckDB, from a database file or ``:memory:``.

A DuckDB connection is not safe to use from several threads at once, so every
call holds one lock; `interrupt()` is the exception DuckDB makes for
cancelling from another thread, which is how every call's timeout works here.

Statistics without a scan: `duckdb_tables().estimated_size` for rows (storage
metadata; it still counts deleted rows until DuckDB compacts them), and a sample
of `SAMPLE_ROWS` rows, kept as a temporary table for estimators, for null
fractions and NDVs. System sampling reads only the vectors it picks; reservoir
(``n ROWS``) and Bernoulli sampling read every row they are given, and so does
``count(DISTINCT ...)``. Measured on a 5,000,000-row table with EXPLAIN ANALYZE:
a 1% system sample scans 59,392 rows, ``stats(col) ... LIMIT 1`` 2,048, a
10,000-row reservoir sample and ``count(DISTINCT k)`` 5,000,000 each. So a
sample is drawn from `SAMPLE_VECTORS` vectors chosen by system sampling, thinned
by Bernoulli sampling to `SAMPLE_ROWS`: a bounded read whatever the table's size.
Whole vectors are what system sampling takes, and a column whose values come in
runs varies from vector to vector; on 2,000,000 rows, a ``LIKE 'v1%'`` whose
matches come in runs of 1,000 was estimated at 0.56-1.14 of the truth (8 seeds)
from 10 vectors, 0.77-1.26 from 64.

NDVs: the sample's Haas-Stokes estimate (`sample_ndv`, what PostgreSQL's ANALYZE
uses), unless the ``stats()`` scalar's ``approx_unique`` (a HyperLogLog DuckDB
keeps per column as rows are written) finds more than twice as many. System
sampling takes whole 2,048-row vectors, so a column whose values come in runs
(``i // 100``) shows the sample a few values many times, and only the HLL sees
the rest; elsewhere the HLL is the coarser of the two (measured on 2,000,000
rows: 1,249 for 1,000 values, 346,146 for 199,987, where the sample gave 1,000
and 189,333).
"""

from __future__ import annotations

import contextlib
import hashlib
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

from rlqopt.connectors.base import (
    ColumnStats,
    ConfigError,
    Dialect,
    ExplainResult,
    Params,
    QueryError,
    QueryResult,
    QueryTimeout,
    TableSample,
    TableStats,
    TableVersion,
    TimedRun,
    UnknownTableError,
)
from rlqopt.connectors.identifiers import Names
from rlqopt.connectors.plan_tree import duckdb_estimates, duckdb_join_tree
from rlqopt.connectors.quoting import quote_ident, quote_literal, quote_qualified
from rlqopt.connectors.settings import get_settings

_FORCED_OPTIMIZERS = ("join_order", "build_side_probe_side")
# Rows a statistics sample keeps (enough to count a selectivity down to about 1e-4), and the
# vectors of 2,048 rows it keeps them from: at most SAMPLE_VECTORS * 2,048 rows are read.
SAMPLE_ROWS = 32_768
SAMPLE_VECTORS = 64
_VECTOR_ROWS = 2048
_SAMPLE_SEED = 7
# The first column an index expression names, quoted ("...", quotes doubled) or not.
_FIRST_NAME = re.compile(r'"((?:[^"]|"")+)"|([A-Za-z_][A-Za-z0-9_$]*)')


def _placeholders(sql_text: str, params: Params) -> str:
    """Accept the same ``%s`` placeholders as the Postgres connector."""
    return sql_text.replace("%s", "?") if params else sql_text


def sample_ndv(nonnull: int, distinct: int, once: int, total: float) -> int:
    """Haas and Stokes' Duj1: NDV of `total` non-NULL values from a sample of `nonnull`, in which `distinct`
    values occur and `once` of them exactly once. A sample of every value gives `distinct` itself."""
    if nonnull == 0 or total <= nonnull:
        return distinct
    estimate = nonnull * distinct / (nonnull - once + once * nonnull / total)
    return round(min(total, max(distinct, estimate)))


def _sample_name(table: str) -> str:
    """The temporary table holding `table`'s statistics sample (temporary tables are private to a connection)."""
    return "__rlqopt_sample_" + hashlib.sha1(table.encode()).hexdigest()[:12]


def sealed_config(external_access: bool) -> dict[str, str | bool | int | float | list[str]]:
    """DuckDB's start-up options for a database served to clients: no file system, no extensions.

    One definition, because DuckDB shares one database instance among the connections a
    process opens on a file and refuses a second connection whose options differ: the
    proxy's backend, its statistics connection and `rlqopt serve`'s API must all ask for
    the same. `enable_external_access` cannot be turned back on while the database runs.
    """
    if external_access:
        return {}
    return {"enable_external_access": False, "autoinstall_known_extensions": False, "autoload_known_extensions": False}


class DuckDBConnector:
    dialect: Dialect = "duckdb"

    def __init__(
        self,
        path: str | Path = ":memory:",
        *,
        read_only: bool = False,
        statement_timeout_s: float | None = None,
        external_access: bool = True,
    ) -> None:
        """`external_access=False` opens the file as a served database (`sealed_config`): loads need it on."""
        target = str(path)
        if target != ":memory:":
            parent = Path(target).parent
            if not parent.is_dir():
                raise ConfigError(f"DuckDB directory does not exist: {parent}")
            if read_only and not Path(target).exists():
                raise ConfigError(f"DuckDB file does not exist: {target}")
        try:
            self._conn = duckdb.connect(target, read_only=read_only, config=sealed_config(external_access))
        except duckdb.Error as exc:
            raise ConfigError(f"cannot open DuckDB database {target!r}: {exc}") from None
        self.path = target
        self.statement_timeout_s = (
            get_settings().statement_timeout_s if statement_timeout_s is None else statement_timeout_s
        )
        self._lock = threading.RLock()

    # -- plumbing ---------------------------------------------------------

    def _run(self, sql_text: str, params: Params = None) -> duckdb.DuckDBPyConnection:
        try:
            return self._conn.execute(_placeholders(sql_text, params), list(params) if params else None)
        except duckdb.Error as exc:
            raise QueryError(str(exc).strip(), sql_text) from exc

    def _query(self, sql_text: str, params: Params = None) -> QueryResult:
        cur = self._run(sql_text, params)
        if cur.description is None:
            return QueryResult([], [])
        try:  # an interrupt can arrive while rows are fetched, too
            rows = [tuple(r) for r in cur.fetchall()]
        except duckdb.Error as exc:
            raise QueryError(str(exc).strip(), sql_text) from exc
        return QueryResult([d[0] for d in cur.description], rows)

    def _one(self, sql_text: str, params: Params = None) -> tuple[Any, ...]:
        rows = self._query(sql_text, params).rows
        assert rows, sql_text
        return rows[0]

    @contextmanager
    def _call(self, sql_text: str, timeout_s: float | None = None) -> Iterator[None]:
        """Hold the connection for one call, interrupting it past `timeout_s` (default: the connector's)."""
        with self._lock, self._deadline(sql_text, self.statement_timeout_s if timeout_s is None else timeout_s):
            yield

    @contextmanager
    def _deadline(self, sql_text: str, timeout_s: float) -> Iterator[None]:
        """Interrupt the running statement after `timeout_s` and raise `QueryTimeout`."""
        fired = threading.Event()
        finished = threading.Event()
        guard = threading.Lock()  # a timer firing as the call ends must not interrupt the next call

        def fire() -> None:
            with guard:
                if not finished.is_set():
                    fired.set()
                    self._conn.interrupt()

        timer = threading.Timer(timeout_s, fire)
        timer.daemon = True
        timer.start()
        try:
            yield
        except QueryError as exc:
            if fired.is_set():
                raise QueryTimeout(timeout_s, sql_text) from exc
            raise
        finally:
            with guard:
                finished.set()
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
        with self._call(sql_text):
            self._run(sql_text, params)

    def execute_atomic(self, statements: Sequence[str]) -> None:
        with self._call("; ".join(statements)):
            self._conn.execute("BEGIN TRANSACTION")
            try:
                for statement in statements:
                    self._run(statement)
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    def fetch(self, sql_text: str, params: Params = None) -> QueryResult:
        with self._call(sql_text):
            return self._query(sql_text, params)

    def fetch_df(self, sql_text: str, params: Params = None) -> pd.DataFrame:
        with self._call(sql_text):
            cur = self._run(sql_text, params)
            try:
                return cur.df()
            except duckdb.Error as exc:
                raise QueryError(str(exc).strip(), sql_text) from exc

    def run_timed(self, sql_text: str, timeout_s: float) -> TimedRun:
        """Wall time of running `sql_text` and fetching every row."""
        with self._call(sql_text, timeout_s):
            start = time.perf_counter()
            rows = len(self._query(sql_text).rows)
            return TimedRun(time.perf_counter() - start, rows)

    def run_with_join_order(self, sql_text: str, timeout_s: float | None = None) -> QueryResult:
        with self._lock, self._forced_join_order(), self._call(sql_text, timeout_s):
            return self._query(sql_text)

    def _explain(self, sql_text: str) -> ExplainResult:
        row = self._run("EXPLAIN (FORMAT JSON) " + sql_text).fetchone()
        assert row is not None
        raw = json.loads(row[1])
        root = raw[0]
        rows, cost = duckdb_estimates(root)
        return ExplainResult(rows, cost, duckdb_join_tree(root), raw)

    def explain(self, sql_text: str) -> ExplainResult:
        with self._call(sql_text):
            return self._explain(sql_text)

    def explain_with_join_order(self, sql_text: str) -> ExplainResult:
        with self._lock, self._forced_join_order(), self._call(sql_text):
            return self._explain(sql_text)

    def explain_analyze(self, sql_text: str, timeout_s: float | None = None, *, forced: bool = False) -> Any:
        """The executed plan's profile with each operator's actual rows (``EXPLAIN (ANALYZE, FORMAT JSON)``)."""
        with (
            self._lock,
            self._forced_join_order() if forced else contextlib.nullcontext(),
            self._call(sql_text, timeout_s),
        ):
            row = self._run("EXPLAIN (ANALYZE, FORMAT JSON) " + sql_text).fetchone()
        assert row is not None
        return json.loads(row[1])

    # -- loading ----------------------------------------------------------

    def _require_table(self, table: str) -> str:
        stored = self._stored_name(table)
        if stored is None:
            raise UnknownTableError(table)
        return stored

    def _count(self, table: str) -> int:
        return int(self._one(f"SELECT count(*) FROM {quote_qualified(table)}")[0])

    def _insert_frame(self, table: str, df: pd.DataFrame, *, create: bool = False) -> int:
        with self._call(f"load {table}"):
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
        with self._lock:
            self._require_table(table)
        return self._insert_frame(table, pd.DataFrame(list(rows), columns=list(columns)))

    def load_df(self, table: str, df: pd.DataFrame) -> int:
        """Load a DataFrame, creating the table from its dtypes if it does not exist."""
        with self._lock:
            create = self._stored_name(table) is None
        return self._insert_frame(table, df, create=create)

    def load_csv(self, table: str, path: Path, *, header: bool = True, delimiter: str = ",") -> int:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"CSV file not found: {path}")
        statement = (
            f"COPY {quote_qualified(table)} FROM {quote_literal(str(path))} "
            f"(FORMAT csv, HEADER {'true' if header else 'false'}, DELIMITER {quote_literal(delimiter)})"
        )
        with self._call(statement):
            self._require_table(table)
            before = self._count(table)
            self._run(statement)
            return self._count(table) - before

    def load_parquet(self, table: str, path: Path) -> int:
        path = Path(path)
        if not path.exists():
            raise ConfigError(f"Parquet file not found: {path}")
        statement = (
            f"INSERT INTO {quote_qualified(table)} BY NAME SELECT * FROM read_parquet({quote_literal(str(path))})"
        )
        with self._call(statement):
            self._require_table(table)
            before = self._count(table)
            self._run(statement)
            return self._count(table) - before

    # -- catalog ----------------------------------------------------------

    def _tables(self) -> list[str]:
        rows = self._query(
            "SELECT table_name FROM duckdb_tables() "
            "WHERE database_name = current_database() AND schema_name = current_schema() "
            "UNION SELECT view_name FROM duckdb_views() "
            "WHERE database_name = current_database() AND schema_name = current_schema() AND NOT internal "
            "ORDER BY 1"
        ).rows
        return [r[0] for r in rows]

    def tables(self) -> list[str]:
        """The current schema's tables and views (not this connection's temporary sample tables)."""
        with self._call("tables()"):
            return self._tables()

    def _stored_name(self, name: str) -> str | None:
        """DuckDB ignores ASCII case, quoted or not; a schema prefix is dropped (the current schema is used)."""
        return Names("duckdb", self._tables()).find(name.split(".")[-1])

    def table_name(self, name: str) -> str | None:
        with self._call(f"table_name({name})"):
            return self._stored_name(name)

    def _columns(self, stored: str) -> list[tuple[str, str]]:
        rows = self._query(
            "SELECT column_name, data_type FROM duckdb_columns() "
            "WHERE database_name = current_database() AND schema_name = current_schema() AND table_name = %s "
            "ORDER BY column_index",
            [stored],
        ).rows
        return [(r[0], r[1]) for r in rows]

    def columns(self, table: str) -> list[tuple[str, str]]:
        with self._call(f"columns({table})"):
            return self._columns(self._require_table(table))

    def _indexed_columns(self, stored: str, columns: list[str]) -> frozenset[str]:
        """First columns of primary keys, unique constraints and indexes, as the table stores their names."""
        names = Names("duckdb", columns)
        written: list[tuple[str, bool]] = []
        keyed = self._query(
            "SELECT constraint_column_names FROM duckdb_constraints() "
            "WHERE database_name = current_database() AND table_name = %s "
            "AND constraint_type IN ('PRIMARY KEY', 'UNIQUE')",
            [stored],
        ).rows
        written += [(cols[0], True) for (cols,) in keyed if cols]
        indexes = self._query(
            "SELECT expressions FROM duckdb_indexes() WHERE database_name = current_database() AND table_name = %s",
            [stored],
        ).rows
        for (expressions,) in indexes:
            first = _FIRST_NAME.search(str(expressions))
            if first:
                quoted = first.group(1) is not None
                written.append((first.group(1).replace('""', '"') if quoted else first.group(2), quoted))
        return frozenset(hit for text, quoted in written if (hit := names.find(text, quoted=quoted)) is not None)

    def _version(self, stored: str) -> TableVersion | None:
        """(oid, estimated size, column and index counts) of a table; None for a view."""
        rows = self._query(
            "SELECT table_oid, estimated_size, column_count, index_count FROM duckdb_tables() "
            "WHERE database_name = current_database() AND schema_name = current_schema() AND table_name = %s",
            [stored],
        ).rows
        return tuple(rows[0]) if rows else None

    def _view_rows(self, stored: str) -> int:
        """DuckDB keeps no statistics for a view: its optimizer's estimate of the view's rows."""
        return round(self._explain(f"SELECT * FROM {quote_qualified(stored)}").rows)

    def table_version(self, table: str) -> TableVersion:
        """One catalog query for a table under its stored name (as the optimizer's catalog asks)."""
        with self._call(f"table_version({table})"):
            version = self._version(table)
            if version is not None:
                return version
            stored = self._require_table(table)
            version = self._version(stored)
            return ("view", self._view_rows(stored)) if version is None else version

    def stats(self, table: str) -> TableStats:
        with self._call(f"stats({table})"):
            stored = self._require_table(table)
            version = self._version(stored)
            if version is None:
                rows = self._view_rows(stored)
                return TableStats(stored, rows, {}, frozenset(), ("view", rows))
            names = [c for c, _ in self._columns(stored)]
            size = int(version[1])
            read = min(size, SAMPLE_VECTORS * _VECTOR_ROWS)
            source = quote_qualified(stored)
            if size > read:
                source = (
                    f"(SELECT * FROM {source} USING SAMPLE {100 * read / size:.6f} PERCENT (system, {_SAMPLE_SEED}))"
                )
            if read > SAMPLE_ROWS:
                source += f" USING SAMPLE {100 * SAMPLE_ROWS / read:.6f} PERCENT (bernoulli, {_SAMPLE_SEED})"
            sample = _sample_name(stored)
            self._run(f"CREATE OR REPLACE TEMP TABLE {quote_ident(sample)} AS SELECT * FROM {source}")
            n, frequencies = self._frequencies(sample, names)
            whole = size <= SAMPLE_ROWS  # the sample is the table: its counts are exact
            rows = n if whole else size
            approx = {} if whole else self._approx_unique(stored, names)
            columns = {}
            for name, (nonnull, distinct, once) in zip(names, frequencies, strict=True):
                ndv = sample_ndv(nonnull, distinct, once, rows * nonnull / n if n else 0.0)
                if approx.get(name, 0) > 2 * ndv:  # values in runs: whole vectors hid them from the sample
                    ndv = min(rows, approx[name])
                columns[name] = ColumnStats(name, ndv, (n - nonnull) / n if n else 0.0)
            indexed = self._indexed_columns(stored, names)
            return TableStats(stored, rows, columns, indexed, version, TableSample(sample, n))

    def _frequencies(self, sample: str, names: list[str]) -> tuple[int, list[tuple[int, int, int]]]:
        """The sample's rows, and per column (non-NULL values, distinct values, values occurring once): one query."""
        parts = [f"SELECT -1 AS i, count(*), 0, 0 FROM {quote_ident(sample)}"] + [
            f"SELECT {i}, coalesce(sum(k), 0), count(*), count(*) FILTER (WHERE k = 1) FROM "
            f"(SELECT count(*) AS k FROM {quote_ident(sample)} WHERE {quote_ident(c)} IS NOT NULL "
            f"GROUP BY {quote_ident(c)})"
            for i, c in enumerate(names)
        ]
        found = {int(r[0]): (int(r[1]), int(r[2]), int(r[3])) for r in self._query(" UNION ALL ".join(parts)).rows}
        return found[-1][0], [found[i] for i in range(len(names))]

    def _approx_unique(self, stored: str, names: list[str]) -> dict[str, int]:
        """DuckDB's per-column HyperLogLog estimate, read by the ``stats()`` scalar (it scans one vector)."""
        if not names:
            return {}
        found = self._query(
            f"SELECT {', '.join(f'stats({quote_ident(c)})' for c in names)} FROM {quote_qualified(stored)} LIMIT 1"
        ).rows
        out = {}
        for name, value in zip(names, found[0] if found else (), strict=False):
            unique = value.get("approx_unique") if isinstance(value, dict) else None
            if unique is not None:
                out[name] = int(unique)
        return out

    def exact_stats(self, table: str) -> TableStats:
        with self._call(f"exact_stats({table})"):
            stored = self._require_table(table)
            version = self._version(stored) or ("view",)
            cols = self._columns(stored)
            parts = ["count(*)"] + [f"count(DISTINCT {quote_ident(c)}), count({quote_ident(c)})" for c, _ in cols]
            counts = self._one(f"SELECT {', '.join(parts)} FROM {quote_qualified(stored)}")
            n = int(counts[0])
            columns = {
                name: ColumnStats(name, int(counts[1 + 2 * i]), (n - int(counts[2 + 2 * i])) / n if n else 0.0)
                for i, (name, _) in enumerate(cols)
            }
            return TableStats(stored, n, columns, self._indexed_columns(stored, [c for c, _ in cols]), version)

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    def __enter__(self) -> DuckDBConnector:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
