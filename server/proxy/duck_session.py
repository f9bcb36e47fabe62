"""The embedded backend: an in-process DuckDB database served over the PostgreSQL v3 frontend.

Each client session gets its own DuckDB cursor on one shared database. Statements run
one at a time across sessions, because DuckDB's ``disabled_optimizers`` (how a forced
join order is expressed) is a global setting: serialising is what keeps one session's
forced order out of another session's query. DuckDB parallelises each statement itself,
so the cost of serialising is small for the analytic queries this backend is for.

Results are text format only; catalog queries get the small shims psql needs to
connect and list tables (``\\dt``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import duckdb

from server.proxy import duck_values, wire
from server.proxy.cancel import CancelRegistry
from server.proxy.conn import Conn
from server.proxy.metrics import ProxyMetrics
from server.proxy.rewriter import Interceptor, session_switch
from server.proxy.wire import Column, Frame, FrameBuffer, ProtocolViolation

log = logging.getLogger("rlqopt.proxy")

_FORCED_OPTIMIZERS = "join_order,build_side_probe_side"
_USERBYID = re.compile(r"\bpg_catalog\.pg_get_userbyid\s*\(", re.I)
_PARAM = re.compile(r"\$(\d+)")
_DEALLOCATE = re.compile(r"^\s*DEALLOCATE\s+(?:PREPARE\s+)?(\w+)\s*;?\s*$", re.I)
_ROWS = frozenset({"SELECT", "EXPLAIN", "PRAGMA", "CALL", "RELATION", "LOGICAL_PLAN"})
_COUNTED = {"INSERT": "INSERT 0 {}", "UPDATE": "UPDATE {}", "DELETE": "DELETE {}"}
_SESSION_PARAMS = {
    "server_version": "15.0 (rlqopt embedded DuckDB)",
    "server_encoding": "UTF8",
    "client_encoding": "UTF8",
    "DateStyle": "ISO, MDY",
    "IntervalStyle": "postgres",
    "integer_datetimes": "on",
    "standard_conforming_strings": "on",
    "TimeZone": "UTC",
    "is_superuser": "on",
}
# DuckDB's exception classes, mapped to the SQLSTATE a PostgreSQL client would see for the same mistake.
_SQLSTATE = {
    "ParserException": "42601",
    "CatalogException": "42P01",
    "BinderException": "42703",
    "ConstraintException": "23505",
    "ConversionException": "22P02",
    "InvalidInputException": "22023",
    "InterruptException": "57014",
    "TransactionException": "25P02",
    "OutOfRangeException": "22003",
}


class SQLFailure(Exception):
    def __init__(self, message: str, code: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass
class _Result:
    columns: list[Column] | None  # None: the statement returns no rows (NoData)
    rows: list[bytes]  # encoded DataRow messages
    tag: str


@dataclass(frozen=True)
class _Plan:
    """How to run one statement: `local_tag` marks session commands the proxy answers itself."""

    sql: str
    kind: str
    forced: bool = False
    local_tag: str | None = None


@dataclass
class _Portal:
    plan: _Plan
    params: list[Any]
    result: _Result | None = None


@dataclass
class _Prepared:
    plan: _Plan
    param_oids: tuple[int, ...]


@dataclass
class _SessionState:
    statements: dict[str, _Prepared] = field(default_factory=dict)
    portals: dict[str, _Portal] = field(default_factory=dict)
    status: str = "I"
    skipping: bool = False  # after an error in the extended protocol, until Sync
    enabled: bool = True


def _tag(kind: str, sql: str, rows: int) -> str:
    if kind in _COUNTED:
        return _COUNTED[kind].format(rows)
    if kind in _ROWS:
        return f"SELECT {rows}"
    words = sql.split()[:2]
    if words and words[0].upper() in ("CREATE", "DROP", "ALTER") and len(words) == 2:
        return f"{words[0]} {words[1]}".upper()
    return words[0].upper().rstrip(";") if words else kind


def _failure(exc: duckdb.Error) -> SQLFailure:
    name = type(exc).__name__
    return SQLFailure(str(exc).strip(), _SQLSTATE.get(name, "XX000"))


class DuckBackend:
    def __init__(
        self,
        path: Path,
        *,
        interceptor: Interceptor | None,
        metrics: ProxyMetrics,
        max_message_bytes: int = 64 * 1024 * 1024,
        message_timeout_s: float = 30.0,
    ) -> None:
        if not Path(path).exists():
            raise FileNotFoundError(
                f"DuckDB database {path} does not exist (build it with `rlqopt workload tpch-data`)"
            )
        self.path = Path(path)
        self._conn = duckdb.connect(str(path))
        self._lock = threading.Lock()
        self._interceptor = interceptor
        self._metrics = metrics
        self._max = max_message_bytes
        self._timeout = message_timeout_s

    def close(self) -> None:
        self._conn.close()

    async def serve(self, client: Conn, params: dict[str, str], registry: CancelRegistry) -> None:
        cursor = self._conn.cursor()
        with contextlib.suppress(duckdb.Error):
            cursor.execute("CREATE TEMP MACRO pg_get_userbyid(role_oid) AS 'duckdb'")

        async def cancel() -> None:
            cursor.interrupt()

        key = registry.register(cancel)
        try:
            user = params.get("user", "duckdb")
            out = [wire.authentication_ok()]
            out += [wire.parameter_status(k, v) for k, v in _SESSION_PARAMS.items()]
            out += [wire.parameter_status("session_authorization", user), wire.backend_key_data(*key)]
            out.append(wire.ready_for_query("I"))
            client.write(b"".join(out))
            await _DuckSession(self, cursor, client).run()
        finally:
            registry.drop(key)
            cursor.close()

    # -- statement execution (worker thread) --------------------------------------

    def run(self, cursor: duckdb.DuckDBPyConnection, sql: str, kind: str, params: list[Any], forced: bool) -> _Result:
        sql = _USERBYID.sub("pg_get_userbyid(", sql)
        with self._lock:
            previous = None
            try:
                if forced:
                    row = cursor.execute("SELECT current_setting('disabled_optimizers')").fetchone()
                    previous = str(row[0]) if row and row[0] else ""
                    cursor.execute(f"SET disabled_optimizers = '{_FORCED_OPTIMIZERS}'")
                cur = cursor.execute(sql, params or None)
                if cur.description is None or kind not in _ROWS:
                    counted = cur.fetchall() if cur.description is not None else []
                    count = int(counted[0][0]) if kind in _COUNTED and counted else 0
                    return _Result(None, [], _tag(kind, sql, count))
                columns = [
                    Column(d[0], oid := duck_values.type_oid(d[1]), duck_values.type_size(oid)) for d in cur.description
                ]
                rows = [wire.data_row(duck_values.to_text(v) for v in r) for r in cur.fetchall()]
                return _Result(columns, rows, _tag(kind, sql, len(rows)))
            except duckdb.Error as exc:
                raise _failure(exc) from None
            finally:
                if previous is not None:
                    with contextlib.suppress(duckdb.Error):
                        cursor.execute("SET disabled_optimizers = " + "'" + previous.replace("'", "''") + "'")

    def describe(self, cursor: duckdb.DuckDBPyConnection, plan: _Plan) -> list[Column] | None:
        if plan.kind not in _ROWS or plan.local_tag is not None:
            return None
        count = max((int(n) for n in _PARAM.findall(plan.sql)), default=0)
        with self._lock:
            try:
                rows = cursor.execute("DESCRIBE " + plan.sql, [None] * count or None).fetchall()
            except duckdb.Error as exc:
                raise _failure(exc) from None
        return [Column(r[0], oid := duck_values.type_oid(r[1]), duck_values.type_size(oid)) for r in rows]


class _DuckSession:
    def __init__(self, backend: DuckBackend, cursor: duckdb.DuckDBPyConnection, client: Conn) -> None:
        self._b = backend
        self._cursor = cursor
        self._client = client
        self._s = _SessionState()

    async def run(self) -> None:
        buf = FrameBuffer(max_length=self._b._max, allowed=wire.FRONTEND_TYPES)
        while True:
            try:
                data = await self._client.read_some(self._b._timeout if buf.partial else None)
            except TimeoutError:
                raise ProtocolViolation(f"incomplete message: nothing more arrived in {self._b._timeout:g}s") from None
            if not data:
                return
            buf.feed(data)
            for frame in buf.frames():
                if frame.type == b"X":
                    return
                out = await self._on_frame(frame)
                if out:
                    self._client.write(b"".join(out))
            await self._client.drain()

    async def _execute(self, plan: _Plan, params: list[Any]) -> _Result:
        self._b._metrics.add(queries=1)
        if plan.local_tag is not None:
            return _Result(None, [], plan.local_tag)
        return await asyncio.get_running_loop().run_in_executor(
            None, self._b.run, self._cursor, plan.sql, plan.kind, params, plan.forced
        )

    async def _plan(self, sql: str, *, allow_params: bool) -> _Plan:
        """How to run one statement's text: as is, rewritten with a forced join order, or answered here."""
        local = self._local_plan(sql)
        if local is not None:
            return local
        try:
            statements = self._cursor.extract_statements(sql)
        except duckdb.Error as exc:
            raise _failure(exc) from None
        if len(statements) != 1:
            raise SQLFailure("cannot insert multiple commands into a prepared statement", "42601")
        kind = statements[0].type.name
        interceptor = self._b._interceptor
        if kind == "SELECT" and interceptor is not None and self._s.enabled:
            new_sql = await interceptor.rewrite(sql, database=str(self._b.path), allow_params=allow_params)
            if new_sql is not None:
                return _Plan(new_sql, kind, forced=True)
        return _Plan(sql, kind)

    def _local_plan(self, sql: str) -> _Plan | None:
        """Session commands answered by the proxy itself (DuckDB would reject them)."""
        switch = session_switch(sql)
        if switch is not None:  # the switch is the proxy's own; DuckDB has no such setting
            self._s.enabled = switch
            return _Plan(sql, "SET", local_tag="SET")
        deallocate = _DEALLOCATE.match(sql)
        if deallocate is not None:  # drivers (psycopg on rollback) send this; prepared statements live here
            name = deallocate.group(1)
            if name.upper() == "ALL":
                self._s.statements.clear()
            else:
                self._s.statements.pop(name, None)
            return _Plan(sql, "DEALLOCATE", local_tag="DEALLOCATE ALL" if name.upper() == "ALL" else "DEALLOCATE")
        return None

    def _track_transaction(self, sql: str, kind: str, failed: bool) -> None:
        """ReadyForQuery status as PostgreSQL would report it: an error inside a transaction leaves it failed."""
        if failed:
            self._s.status = "E" if self._s.status != "I" else "I"
        elif kind == "TRANSACTION":
            first = sql.lstrip().split(None, 1)[0].upper().rstrip(";") if sql.strip() else ""
            self._s.status = "T" if first in ("BEGIN", "START") else "I"

    @staticmethod
    def _error(exc: SQLFailure | ValueError | ProtocolViolation) -> bytes:
        code = exc.code if isinstance(exc, SQLFailure) else "22P02" if isinstance(exc, ValueError) else "08P01"
        return wire.error_response(str(exc), code=code)

    async def _on_frame(self, frame: Frame) -> list[bytes]:
        kind = frame.type
        if kind == b"Q":
            return await self._simple(wire.query_text(frame.body))
        if kind == b"S":
            self._s.skipping = False
            return [wire.ready_for_query(self._s.status)]
        if self._s.skipping or kind in b"Hdcfp":
            return []  # Flush needs nothing (answers are written at once); no COPY or password exchange here
        try:
            return await self._extended(frame)
        except (SQLFailure, ValueError, ProtocolViolation) as exc:
            self._s.skipping = True
            self._track_transaction("", "", failed=True)
            self._b._metrics.add(server_errors=1)
            return [self._error(exc)]

    async def _simple(self, text: str) -> list[bytes]:
        out: list[bytes] = []
        texts: list[str] = []
        if self._local_plan(text) is not None:
            texts = [text]
        else:
            try:
                texts = [statement.query for statement in self._cursor.extract_statements(text)]
            except duckdb.Error as exc:
                out.append(self._error(_failure(exc)))
        if not texts and not out:
            out.append(wire.EMPTY_QUERY)
        for sql in texts:
            if self._s.status == "E" and not sql.lstrip().upper().startswith(("ROLLBACK", "ABORT", "COMMIT", "END")):
                out.append(wire.error_response("current transaction is aborted, commands ignored", code="25P02"))
                break
            try:
                plan = await self._plan(sql, allow_params=False)
                result = await self._execute(plan, [])
            except SQLFailure as exc:
                self._b._metrics.add(server_errors=1)
                self._track_transaction(sql, "", failed=True)
                out.append(self._error(exc))
                break
            self._track_transaction(sql, plan.kind, failed=False)
            if result.columns is not None:
                out.append(wire.row_description(result.columns))
            out.extend(result.rows)
            out.append(wire.command_complete(result.tag))
        out.append(wire.ready_for_query(self._s.status))
        return out

    async def _extended(self, frame: Frame) -> list[bytes]:
        kind, s = frame.type, self._s
        if kind == b"P":
            msg = wire.parse_parse(frame.body)
            s.statements[msg.name] = _Prepared(await self._plan(msg.sql, allow_params=True), msg.param_oids)
            return [wire.PARSE_COMPLETE]
        if kind == b"B":
            bind = wire.parse_bind(frame.body)
            prepared = s.statements.get(bind.statement)
            if prepared is None:
                raise SQLFailure(f'prepared statement "{bind.statement}" does not exist', "26000")
            if any(f != 0 for f in bind.result_formats):
                raise SQLFailure("the embedded DuckDB backend returns text-format results only", "0A000")
            formats = bind.param_formats or (0,)
            values = []
            for i, raw in enumerate(bind.params):
                oid = prepared.param_oids[i] if i < len(prepared.param_oids) else 0
                binary = (formats[i] if len(formats) > 1 else formats[0]) == 1
                values.append(duck_values.from_param(raw, oid, binary))
            s.portals[bind.portal] = _Portal(prepared.plan, values)
            return [wire.BIND_COMPLETE]
        if kind == b"D":
            target, name = wire.parse_target(frame.body)
            if target == "S":
                prepared = s.statements.get(name)
                if prepared is None:
                    raise SQLFailure(f'prepared statement "{name}" does not exist', "26000")
                count = max((int(n) for n in _PARAM.findall(prepared.plan.sql)), default=0)
                oids = [prepared.param_oids[i] if i < len(prepared.param_oids) else 25 for i in range(count)]
                columns = self._b.describe(self._cursor, prepared.plan)
                return [wire.parameter_description(oids), wire.row_description(columns) if columns else wire.NO_DATA]
            portal = await self._run_portal(name)
            assert portal.result is not None
            cols = portal.result.columns
            return [wire.row_description(cols) if cols is not None else wire.NO_DATA]
        if kind == b"E":
            name, _ = wire.parse_execute(frame.body)
            portal = await self._run_portal(name)
            assert portal.result is not None
            return [*portal.result.rows, wire.command_complete(portal.result.tag)]
        if kind == b"C":
            target, name = wire.parse_target(frame.body)
            if target == "S":
                s.statements.pop(name, None)
            else:
                s.portals.pop(name, None)
            return [wire.CLOSE_COMPLETE]
        raise ProtocolViolation(f"message type {kind!r} is not supported by the embedded DuckDB backend")

    async def _run_portal(self, name: str) -> _Portal:
        portal = self._s.portals.get(name)
        if portal is None:
            raise SQLFailure(f'portal "{name}" does not exist', "34000")
        if portal.result is None:
            if self._s.status == "E" and portal.plan.kind != "TRANSACTION":
                raise SQLFailure("current transaction is aborted, commands ignored", "25P02")
            portal.result = await self._execute(portal.plan, portal.params)
            self._track_transaction(portal.plan.sql, portal.plan.kind, failed=False)
        return portal
