"""The shared DuckDB database: opened sealed, one lock, and statements run on a worker thread.

Apart from the session because this is the one part every session shares: the lock that lets
statements run side by side and a forced join order (a global setting) run alone, and the
translation retry on DuckDB's refusal. The sessions only hand it plans.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

import duckdb

from rlqopt.connectors.duckdb import sealed_config
from rlqopt.optimizer.arms.hints import DUCKDB_FORCED_OPTIMIZERS
from rlqopt.server.proxy.duckdb import catalog as duck_catalog
from rlqopt.server.proxy.duckdb import copy_format
from rlqopt.server.proxy.duckdb import params as duck_params
from rlqopt.server.proxy.duckdb import results as duck_results
from rlqopt.server.proxy.duckdb import values as duck_values
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from rlqopt.server.proxy.duckdb.copy_command import CopyCommand
from rlqopt.server.proxy.duckdb.dialect import to_duckdb_one
from rlqopt.server.proxy.duckdb.errors import SQLFailure, pg_error
from rlqopt.server.proxy.duckdb.interrupt import Statement
from rlqopt.server.proxy.duckdb.plan import ROWS, Plan, Result
from rlqopt.server.proxy.duckdb.results import ResultEncoder
from rlqopt.server.proxy.duckdb.shared_lock import SharedLock
from rlqopt.server.proxy.metrics import ProxyMetrics
from rlqopt.server.proxy.planning.interceptor import Interceptor
from rlqopt.server.proxy.wire import Column

_FORCED_OPTIMIZERS = ",".join(DUCKDB_FORCED_OPTIMIZERS)
_COUNTED = {"INSERT": "INSERT 0 {}", "UPDATE": "UPDATE {}", "DELETE": "DELETE {}"}
# Errors a translation to DuckDB's dialect may cure (dialect.py): nothing has run when they are raised.
_TRANSLATABLE = (duckdb.ParserException, duckdb.BinderException, duckdb.CatalogException)
_COPY_ROWS = "__rlqopt_copy_rows"  # the view a COPY FROM batch is inserted from, on the session's own cursor


def _tag(kind: str, sql: str, rows: int) -> str:
    if kind in _COUNTED:
        return _COUNTED[kind].format(rows)
    if kind in ROWS:
        return f"SELECT {rows}"
    words = sql.split()[:2]
    if words and words[0].upper() in ("CREATE", "DROP", "ALTER") and len(words) == 2:
        return f"{words[0]} {words[1]}".upper()
    return words[0].upper().rstrip(";") if words else kind


def failure(exc: duckdb.Error) -> SQLFailure:
    error = pg_error(exc)
    return SQLFailure(error.message, error.code)


class DuckEngine:
    def __init__(
        self,
        path: Path,
        *,
        interceptor: Interceptor | None,
        metrics: ProxyMetrics,
        auth: DuckAuth,
        external_access: bool = False,
        max_message_bytes: int = 64 * 1024 * 1024,
        message_timeout_s: float = 30.0,
    ) -> None:
        """Open the file sealed (no file system, no extensions) unless `external_access`, with PostgreSQL's arithmetic.

        DuckDB's own `lock_configuration` is not used: it would refuse the proxy's own
        `SET disabled_optimizers` (a forced join order) as well, since it spares only
        `schema` and `search_path`. The proxy refuses clients' global settings instead
        (`plan.configuration_refused`), and `enable_external_access` cannot be turned back on.
        """
        if not Path(path).exists():
            raise FileNotFoundError(
                f"DuckDB database {path} does not exist (build it with `rlqopt workload tpch-data`)"
            )
        self.path = Path(path)
        self._conn = duckdb.connect(str(path), config=sealed_config(external_access))
        # Division by zero (integer or float) is an error, as in PostgreSQL, not Infinity; so is sqrt(-1).
        # GLOBAL: a plain SET would hold for this connection only, not the sessions' cursors.
        self._conn.execute("SET GLOBAL ieee_floating_point_ops = false")
        duck_catalog.install(self._conn)  # PostgreSQL's catalog, for psql's \d, pgjdbc, SQLAlchemy (duck_catalog.py)
        self._settings = frozenset(
            str(r[0]).lower() for r in self._conn.execute("SELECT name FROM duckdb_settings()").fetchall()
        )
        self._auth = auth
        self._lock = SharedLock()
        self._external = external_access
        self._interceptor = interceptor
        self._metrics = metrics
        self._max = max_message_bytes
        self._timeout = message_timeout_s

    def close(self) -> None:
        self._conn.close()

    # -- statement execution (worker thread) --------------------------------------

    def run(
        self,
        statement: Statement,
        sql: str,
        kind: str,
        params: list[Any],
        forced: bool,
        translate: bool = False,
        encode: ResultEncoder = duck_results.TEXT,
    ) -> Result:
        """Run one statement, its columns and rows made by `encode` (DataRows in the Bind's formats, CopyData ...).

        `translate`: on an error a translation may cure, run its DuckDB translation instead.
        """
        cursor = statement.cursor
        with self._lock.exclusive() if forced else self._lock.shared():
            previous = None
            try:
                if forced:
                    row = cursor.execute("SELECT current_setting('disabled_optimizers')").fetchone()
                    previous = str(row[0]) if row and row[0] else ""
                    cursor.execute(f"SET disabled_optimizers = '{_FORCED_OPTIMIZERS}'")
                with statement.running():
                    start = time.perf_counter()
                    try:
                        cur = cursor.execute(sql, params or None)
                    except _TRANSLATABLE as exc:
                        translated = to_duckdb_one(sql) if translate else None
                        if translated is None:
                            raise
                        try:
                            cur = cursor.execute(translated, params or None)
                        except _TRANSLATABLE:
                            raise exc from None  # the client's own text and DuckDB's reason for refusing it
                    description = cur.description
                    fetched = cur.fetchall() if description is not None else []
                    seconds = time.perf_counter() - start
                if description is None or kind not in ROWS:
                    count = int(fetched[0][0]) if kind in _COUNTED and fetched else 0
                    return Result(None, [], _tag(kind, sql, count), seconds)
                columns, rows = encode(description, fetched)
                return Result(columns, rows, _tag(kind, sql, len(fetched)), seconds)
            except duckdb.Error as exc:
                raise failure(exc) from None
            finally:
                if previous is not None:
                    with contextlib.suppress(duckdb.Error):
                        cursor.execute("SET disabled_optimizers = " + "'" + previous.replace("'", "''") + "'")

    def describe(self, cursor: duckdb.DuckDBPyConnection, plan: Plan) -> list[Column] | None:
        if plan.local is not None:
            return plan.local.columns
        if plan.kind not in ROWS:
            return None
        if plan.kind == "EXPLAIN":  # DuckDB cannot DESCRIBE an EXPLAIN; its columns are always these two
            return [Column("explain_key", duck_values.TEXT), Column("explain_value", duck_values.TEXT)]
        count = duck_params.count(plan.sql)
        with self._lock.shared():
            try:
                rows = cursor.execute("DESCRIBE " + plan.sql, [None] * count or None).fetchall()
            except duckdb.Error as exc:
                raise failure(exc) from None
        return duck_results.columns(rows)

    def parameter_types(self, statement: Statement, sql: str) -> tuple[int, ...]:
        """Each of `sql`'s parameters' OIDs, as DuckDB's binder types them (duck_params.infer); plans, runs nothing."""
        cursor = statement.cursor

        def serialize(text: str) -> str:
            with contextlib.suppress(duckdb.Error):  # DuckDB reports a statement it cannot plan in the JSON
                row = cursor.execute("SELECT json_serialize_plan(?)", [text])
                return str(row.fetchone()[0])  # type: ignore[index]
            return "{}"

        with self._lock.shared():
            return duck_params.infer(sql, duck_params.count(sql), serialize)

    def copy_columns(self, statement: Statement, command: CopyCommand) -> int:
        """How many columns a COPY FROM fills; a missing table or column fails here, before CopyInResponse."""
        return len(self.run(statement, command.rows_sql + " LIMIT 0", "SELECT", [], forced=False).columns or [])

    def copy_batch(
        self, statement: Statement, command: CopyCommand, columns: int, data: bytes, first: bool
    ) -> tuple[int, bool]:
        """Parse one batch of COPY FROM rows and insert it; (rows inserted, end-of-data marker seen)."""
        cursor = statement.cursor
        batch, ended = copy_format.parse_batch(command.format, data, columns, first=first)
        if batch.num_rows == 0:
            return 0, ended
        target = f"{command.table} ({', '.join(command.columns)})" if command.columns else str(command.table)
        with self._lock.shared():
            try:
                with statement.running():
                    cursor.register(_COPY_ROWS, batch)
                    try:
                        cursor.execute(f"INSERT INTO {target} SELECT * FROM {_COPY_ROWS}")
                    finally:  # in a transaction the failure aborted, this fails too; the rollback drops the view
                        with contextlib.suppress(duckdb.Error):
                            cursor.unregister(_COPY_ROWS)
            except duckdb.Error as exc:
                raise failure(exc) from None
        return batch.num_rows, ended
