"""The embedded backend: an in-process DuckDB database served over the PostgreSQL v3 frontend.

Each client session gets its own DuckDB cursor on one shared database, and sessions'
statements run side by side (DuckDB settles concurrent writers with its own conflict
rules). A statement with a forced join order runs alone, because DuckDB's
``disabled_optimizers`` (how a forced order is expressed) is a global setting: holding
the others off is what keeps one session's forced order out of another's query.

Results and parameters are in text or binary format, as each Bind asks (`duck_results`,
`duck_params`); DECLARE/FETCH/CLOSE cursors are kept here (`duck_cursors`); catalog
queries get the small shims psql needs to connect and list tables (``\\dt``).

Because statements queue behind each other, one that nobody waits for any more must
stop: a statement whose client went away is interrupted, and so is one running past the
session's ``statement_timeout`` (which DuckDB does not have, so the proxy keeps it) or
one whose client sent a CancelRequest (see `_Statement`).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import re
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import duckdb

from connectors.duckdb import sealed_config
from optimizer.arms.hints import DUCKDB_FORCED_OPTIMIZERS, Arm, Proposal
from server.proxy import (
    catalog_writes,
    copy_format,
    duck_catalog,
    duck_cursors,
    duck_params,
    duck_results,
    duck_settings,
    duck_typeinfo,
    duck_values,
    explain,
    wire,
)
from server.proxy.cancel import CancelRegistry
from server.proxy.conn import Conn
from server.proxy.copy_command import CopyCommand, is_copy, parse_copy
from server.proxy.duck_auth import DuckAuth, LoginRefused, authenticate
from server.proxy.duck_dialect import to_duckdb, to_duckdb_one
from server.proxy.duck_errors import SQLFailure, pg_error
from server.proxy.duck_results import ResultEncoder
from server.proxy.duck_types import TEXT
from server.proxy.interceptor import Decision, Interceptor
from server.proxy.metrics import ProxyMetrics
from server.proxy.shared_lock import SharedLock
from server.proxy.statement_text import session_switch
from server.proxy.wire import Column, Frame, FrameBuffer, ProtocolViolation

log = logging.getLogger("rlqopt.proxy")

_FORCED_OPTIMIZERS = ",".join(DUCKDB_FORCED_OPTIMIZERS)
_LAST_COUNT = re.compile(r"\d+$")  # the row count in a command tag (`SELECT 5`, `FETCH 5`)
_DEALLOCATE = re.compile(r"^\s*DEALLOCATE\s+(?:PREPARE\s+)?(\w+)\s*;?\s*$", re.I)
_ROWS = frozenset({"SELECT", "EXPLAIN", "PRAGMA", "CALL", "RELATION", "LOGICAL_PLAN"})
_COUNTED = {"INSERT": "INSERT 0 {}", "UPDATE": "UPDATE {}", "DELETE": "DELETE {}"}
# Errors a translation to DuckDB's dialect may cure (duck_dialect.py): nothing has run when they are raised.
_TRANSLATABLE = (duckdb.ParserException, duckdb.BinderException, duckdb.CatalogException)
# The configuration a client may change. Most of DuckDB's settings (threads, memory_limit, disabled_optimizers,
# ieee_floating_point_ops ...) hold for every session and for the proxy's own forced join orders, and some print
# on the proxy's own stdout (profiling), so a client's SET of a DuckDB setting other than these session ones is
# refused, as PostgreSQL refuses a superuser-only setting; a name DuckDB does not know goes on for DuckDB to
# refuse. Of the PRAGMAs (which set settings too) only the read-only ones run.
_SESSION_SETTINGS = frozenset({"search_path", "schema", "timezone"})
_SETTING = re.compile(
    r"^\s*(?:(?:SET|RESET)\s+(?:(?P<scope>SESSION|LOCAL|GLOBAL)\s+)?(?P<variable>VARIABLE\s+)?|PRAGMA\s+)"
    r'"?(?P<name>[A-Za-z_][A-Za-z0-9_]*)"?\s*(?:=|\bTO\b|\(|;|$)',
    re.I,
)
_READ_PRAGMAS = frozenset({
    "table_info", "show", "show_tables", "show_tables_expanded", "show_databases", "database_list",
    "database_size", "storage_info", "version", "platform", "functions", "collations", "metadata_info",
    "user_agent",
})  # fmt: skip


# PostgreSQL's `statement_timeout`, kept by the proxy: SET [SESSION] ... =/TO value|DEFAULT, RESET, SHOW.
_TIMEOUT_COMMAND = re.compile(
    r"^\s*(?:SET\s+(?:SESSION\s+)?statement_timeout\s*(?:=|\bTO\b)\s*(?P<value>'(?:[^']|'')*'|[^\s;']+)"
    r"|(?P<verb>RESET|SHOW)\s+statement_timeout)\s*;?\s*$",
    re.I,
)
_TIME_VALUE = re.compile(r"\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([a-zA-Z]*)\s*")
_MS_PER_UNIT = {"us": 0.001, "ms": 1, "s": 1000, "min": 60_000, "h": 3_600_000, "d": 86_400_000}
_TIMEOUT_MAX_MS = 2**31 - 1
_TIMEOUT_COLUMN = Column("statement_timeout", TEXT)
# Why a statement was interrupted, worded as PostgreSQL words it (the last one no client reads).
_STOPPED = {
    "timeout": "canceling statement due to statement timeout",
    "guard": "canceling a guarded try that ran out of time",  # never reaches a client: the native plan runs
    "cancel": "canceling statement due to user request",
    "closed": "canceling statement because its session ended",
}
_INTERRUPT_AGAIN_S = 0.1
_T = TypeVar("_T")
_COPY_OUT_ROWS = 4096  # CopyData messages sent between waits for the client to take them
_COPY_ROWS = "__rlqopt_copy_rows"  # the view a COPY FROM batch is inserted from, on the session's own cursor
# What PostgreSQL answers a role without pg_read/write_server_files or pg_execute_server_program.
_COPY_FILE_REFUSED = {  # by COPY's direction: into the table (FROM a file) or out of it
    True: "must be superuser or have privileges of the pg_read_server_files role to COPY from a file",
    False: "must be superuser or have privileges of the pg_write_server_files role to COPY to a file",
}


class _GuardTimeout(Exception):
    """A guarded try ran past the guard's limit and was interrupted: the native plan runs instead."""


def _timeout_ms(value: str) -> int:
    """A `statement_timeout` value as PostgreSQL reads it: milliseconds, or a number with a time unit, rounded."""
    found = _TIME_VALUE.fullmatch(value)
    if found is None or (found.group(2) and found.group(2) not in _MS_PER_UNIT):
        raise SQLFailure(f'invalid value for parameter "statement_timeout": "{value}"', "22023")
    exact = float(found.group(1)) * _MS_PER_UNIT[found.group(2) or "ms"]
    if abs(exact) > 2**31:  # not an integer any more, as PostgreSQL puts it
        raise SQLFailure(f'invalid value for parameter "statement_timeout": "{value}"', "22023")
    ms = round(exact)
    if not 0 <= ms <= _TIMEOUT_MAX_MS:
        raise SQLFailure(
            f'{ms} ms is outside the valid range for parameter "statement_timeout" (0 .. {_TIMEOUT_MAX_MS})', "22023"
        )
    return ms


def _show_ms(ms: int) -> str:
    """How PostgreSQL's SHOW prints a value in milliseconds: in the largest unit that divides it."""
    if ms == 0:
        return "0"
    for unit in ("d", "h", "min", "s"):
        if ms % _MS_PER_UNIT[unit] == 0:
            return f"{ms // int(_MS_PER_UNIT[unit])}{unit}"
    return f"{ms}ms"


class _Statement:
    """One session's statement in the worker thread, and the only way to interrupt it.

    DuckDB's `interrupt()` acts on whatever the cursor is doing when it arrives: one that
    lands before the query has started is forgotten (the flag is reset at each query's
    start), and one that lands between queries would hit the next one, such as the restore
    of a forced join order, whose failure would leave that global setting forced. So the
    reason is recorded first, the cursor is interrupted only while the client's own query
    runs (`running`), and the event loop repeats `stop` until the worker is done; a statement
    stopped before it got the backend's lock never starts.
    """

    def __init__(self, cursor: duckdb.DuckDBPyConnection) -> None:
        self.cursor = cursor
        self._guard = threading.Lock()
        self._running = False
        self.stopped: str | None = None  # a key of _STOPPED

    def stop(self, reason: str) -> None:
        with self._guard:
            if self.stopped is None:
                self.stopped = reason
            if self._running:
                self.cursor.interrupt()

    @contextlib.contextmanager
    def running(self) -> Iterator[None]:
        with self._guard:
            if self.stopped is not None:
                raise SQLFailure(_STOPPED[self.stopped], "57014")
            self._running = True
        try:
            yield
        except duckdb.InterruptException:
            raise SQLFailure(_STOPPED[self.stopped or "cancel"], "57014") from None
        finally:
            with self._guard:
                self._running = False


@dataclass
class _Result:
    columns: list[Column] | None  # None: the statement returns no rows (NoData)
    rows: list[bytes]  # encoded DataRow messages
    tag: str
    seconds: float = 0.0  # how long DuckDB ran it (the backend's lock held: no wait for other sessions)


@dataclass(frozen=True)
class _Local:
    """A session command the proxy answers itself (DuckDB would reject it), applied when it is executed."""

    run: Callable[[], _Result]
    columns: list[Column] | None = None  # what Describe reports before it runs


@dataclass(frozen=True)
class _Plan:
    """How to run one statement: in DuckDB, or answered by the proxy itself (`local`)."""

    sql: str
    kind: str
    forced: bool = False
    local: _Local | None = None
    decision: Decision | None = None  # the interceptor's: timed, reported, and re-run natively past its limit
    copy: CopyCommand | None = None  # COPY FROM STDIN / TO STDOUT, served by the session over the wire
    cursor: duck_cursors.Command | None = None  # DECLARE/FETCH/MOVE/CLOSE, served by the session
    param_oids: tuple[int, ...] = ()  # the parameters' types, where the proxy's own statement fixes them


@dataclass
class _Portal:
    plan: _Plan
    params: list[Any]
    encode: ResultEncoder
    result: _Result | None = None
    sent: int = 0  # rows sent so far, by Executes with a row limit


@dataclass
class _Prepared:
    plan: _Plan
    param_oids: tuple[int, ...]
    inferred: tuple[int, ...] | None = None  # every parameter's type, as DuckDB's plan gives it (duck_params)


@dataclass
class _SessionState:
    statements: dict[str, _Prepared] = field(default_factory=dict)
    portals: dict[str, _Portal] = field(default_factory=dict)
    status: str = "I"
    skipping: bool = False  # after an error in the extended protocol, until Sync
    enabled: bool = True
    statement_timeout_ms: int = 0  # per session and not transactional (DuckDB has no SET LOCAL)
    implicit: bool = False  # inside the transaction the proxy opened for one simple Query (status stays I)
    cursors: duck_cursors.Cursors = field(default_factory=duck_cursors.Cursors)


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
    error = pg_error(exc)
    return SQLFailure(error.message, error.code)


def _configuration_refused(sql: str, kind: str, duckdb_settings: frozenset[str]) -> SQLFailure | None:
    """Why a client's SET/RESET/PRAGMA may not run (see `_SETTING`); None when it only touches its own session.

    A statement whose setting the pattern cannot read is refused: what is not understood is not allowed.
    """
    if kind not in ("SET", "PRAGMA"):
        return None
    found = _SETTING.match(sql)
    name = found.group("name").lower() if found else "?"
    if found is None:
        allowed = False
    elif kind == "PRAGMA":
        allowed = name in _READ_PRAGMAS
    elif (found.group("scope") or "").upper() == "GLOBAL":
        allowed = False
    else:
        allowed = found.group("variable") is not None or name in _SESSION_SETTINGS or name not in duckdb_settings
    return None if allowed else SQLFailure(f'permission denied to set parameter "{name}"', "42501")


class DuckBackend:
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
        (`_configuration_refused`), and `enable_external_access` cannot be turned back on.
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

    async def serve(self, client: Conn, params: dict[str, str], registry: CancelRegistry) -> None:
        cursor = self._conn.cursor()
        user = params.get("user", "")
        duck_catalog.begin_session(
            cursor, database=params.get("database") or user, user=user, settings=duck_settings.initial(params)
        )
        session = _DuckSession(self, cursor, client)
        key = registry.register(session.cancel)
        try:
            try:
                await authenticate(client, user, self._auth, self._timeout)
            except LoginRefused as exc:
                log.info("login refused for user %r: %s", user, exc)
                client.write(wire.error_response(str(exc), code=exc.code, severity="FATAL"))
                return
            out = [wire.authentication_ok()]
            out += [wire.parameter_status(k, v) for k, v in duck_settings.reported(params)]
            out.append(wire.parameter_status("TimeZone", "UTC"))
            out += [wire.parameter_status("session_authorization", user), wire.backend_key_data(*key)]
            out.append(wire.ready_for_query("I"))
            client.write(b"".join(out))
            await session.run()
        finally:
            registry.drop(key)
            cursor.close()

    # -- statement execution (worker thread) --------------------------------------

    def run(
        self,
        statement: _Statement,
        sql: str,
        kind: str,
        params: list[Any],
        forced: bool,
        translate: bool = False,
        encode: ResultEncoder = duck_results.TEXT,
    ) -> _Result:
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
                if description is None or kind not in _ROWS:
                    count = int(fetched[0][0]) if kind in _COUNTED and fetched else 0
                    return _Result(None, [], _tag(kind, sql, count), seconds)
                columns, rows = encode(description, fetched)
                return _Result(columns, rows, _tag(kind, sql, len(fetched)), seconds)
            except duckdb.Error as exc:
                raise _failure(exc) from None
            finally:
                if previous is not None:
                    with contextlib.suppress(duckdb.Error):
                        cursor.execute("SET disabled_optimizers = " + "'" + previous.replace("'", "''") + "'")

    def describe(self, cursor: duckdb.DuckDBPyConnection, plan: _Plan) -> list[Column] | None:
        if plan.local is not None:
            return plan.local.columns
        if plan.kind not in _ROWS:
            return None
        if plan.kind == "EXPLAIN":  # DuckDB cannot DESCRIBE an EXPLAIN; its columns are always these two
            return [Column("explain_key", duck_values.TEXT), Column("explain_value", duck_values.TEXT)]
        count = duck_params.count(plan.sql)
        with self._lock.shared():
            try:
                rows = cursor.execute("DESCRIBE " + plan.sql, [None] * count or None).fetchall()
            except duckdb.Error as exc:
                raise _failure(exc) from None
        return duck_results.columns(rows)

    def parameter_types(self, statement: _Statement, sql: str) -> tuple[int, ...]:
        """Each of `sql`'s parameters' OIDs, as DuckDB's binder types them (duck_params.infer); plans, runs nothing."""
        cursor = statement.cursor

        def serialize(text: str) -> str:
            with contextlib.suppress(duckdb.Error):  # DuckDB reports a statement it cannot plan in the JSON
                row = cursor.execute("SELECT json_serialize_plan(?)", [text])
                return str(row.fetchone()[0])  # type: ignore[index]
            return "{}"

        with self._lock.shared():
            return duck_params.infer(sql, duck_params.count(sql), serialize)

    def copy_columns(self, statement: _Statement, command: CopyCommand) -> int:
        """How many columns a COPY FROM fills; a missing table or column fails here, before CopyInResponse."""
        return len(self.run(statement, command.rows_sql + " LIMIT 0", "SELECT", [], forced=False).columns or [])

    def copy_batch(
        self, statement: _Statement, command: CopyCommand, columns: int, data: bytes, first: bool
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
                raise _failure(exc) from None
        return batch.num_rows, ended


class _DuckSession:
    def __init__(self, backend: DuckBackend, cursor: duckdb.DuckDBPyConnection, client: Conn) -> None:
        self._b = backend
        self._cursor = cursor
        self._client = client
        self._s = _SessionState()
        self._cancel_requested: asyncio.Future[None] | None = None  # while a statement runs in DuckDB
        self._buf = FrameBuffer(max_length=backend._max, allowed=wire.FRONTEND_TYPES)
        self._frames: list[Frame] = []  # received and not yet handled

    async def run(self) -> None:
        while (frame := await self._next_frame()) is not None:
            out = await self._on_frame(frame)
            if out:
                self._client.write(b"".join(out))
            if not self._frames:
                await self._client.drain()

    async def _next_frame(self) -> Frame | None:
        """The client's next message; None once it has gone (EOF or Terminate). COPY FROM reads its data here too."""
        while not self._frames:
            try:
                data = await self._client.read_some(self._b._timeout if self._buf.partial else None)
            except TimeoutError:
                raise ProtocolViolation(f"incomplete message: nothing more arrived in {self._b._timeout:g}s") from None
            if not data:
                return None
            self._buf.feed(data)
            self._frames = self._buf.frames()
        frame = self._frames.pop(0)
        return None if frame.type == b"X" else frame

    async def _flush(self, out: list[bytes]) -> None:
        """Send what is ready now and wait for the client to take it (a COPY's rows, or before waiting on its data)."""
        self._client.write(b"".join(out))
        out.clear()
        await self._client.drain()

    @property
    def _in_block(self) -> bool:
        """Inside a transaction, the client's or the proxy's implicit one: a failed statement aborts it."""
        return self._s.status != "I" or self._s.implicit

    async def cancel(self) -> None:
        """The action for this session's cancel key: stop the statement running now, if any (PostgreSQL's rule)."""
        if self._cancel_requested is not None and not self._cancel_requested.done():
            self._cancel_requested.set_result(None)

    async def _execute(self, plan: _Plan, params: list[Any], encode: ResultEncoder | None = None) -> _Result:
        """Run a planned statement; `encode` is the Bind's result formats (None: a simple Query's)."""
        self._b._metrics.add(queries=1)
        if plan.local is not None:
            return plan.local.run()
        if plan.cursor is not None:
            return await self._cursor_command(plan.cursor, params, encode)
        encode = encode or duck_results.TEXT
        decision, interceptor = plan.decision, self._b._interceptor
        if decision is None or interceptor is None:
            return await self._run(plan, params, encode=encode)
        interceptor.started(decision)
        texts = [None if v is None else str(v) for v in params] if params else None  # for capture
        try:
            result = await self._run(plan, params, decision.timeout_s, encode)
        except _GuardTimeout:
            interceptor.finished(decision, None, params=texts)
            native = replace(decision, proposal=Proposal(Arm("native"), decision.original, ()))
            result = await self._run(_Plan(decision.original, plan.kind), params, encode=encode)
            interceptor.finished(native, result.seconds, rows=len(result.rows), params=texts)
            return result
        interceptor.finished(decision, result.seconds, rows=len(result.rows), params=texts)
        return result

    async def _cursor_command(
        self, command: duck_cursors.Command, params: list[Any], encode: ResultEncoder | None
    ) -> _Result:
        """DECLARE runs its query now and keeps the rows; FETCH and MOVE read them, CLOSE drops them."""
        cursors = self._s.cursors
        if isinstance(command, duck_cursors.Close):
            return _Result(None, [], cursors.close(command))
        if isinstance(command, duck_cursors.Declare):
            cursors.check(command, self._in_block)
            plan = await self._plan(command.query, allow_params=True)
            if plan.kind not in _ROWS or plan.local is not None or plan.copy is not None or plan.cursor is not None:
                raise SQLFailure("DECLARE CURSOR needs a query that returns rows", "42601")
            kept: list[tuple[duck_results.Description, list[tuple[Any, ...]]]] = []

            def keep(
                description: duck_results.Description, rows: list[tuple[Any, ...]]
            ) -> tuple[list[Column], list[bytes]]:
                kept.append((description, rows))
                return duck_results.columns(description), []

            await self._execute(plan, params, keep)
            cursors.declare(command, *kept[0], in_block=self._in_block)
            return _Result(None, [], "DECLARE CURSOR")
        cursor = cursors.get(command.name)
        rows = cursor.fetch(command)
        if command.move:
            return _Result(None, [], f"MOVE {len(rows)}")
        # A simple Query's FETCH from a BINARY cursor sends binary rows; a Bind's formats hold otherwise.
        encode = encode or (duck_results.Encoding((1,)) if cursor.declared.binary else duck_results.TEXT)
        columns, encoded = encode(cursor.description, rows)
        return _Result(columns, encoded, f"FETCH {len(rows)}")

    async def _run(
        self,
        plan: _Plan,
        params: list[Any],
        guard_limit_s: float | None = None,
        encode: ResultEncoder = duck_results.TEXT,
    ) -> _Result:
        """Run in DuckDB until done, cancelled, past the session's timeout, or past `guard_limit_s` (_GuardTimeout)."""
        # Outside a transaction block a refused statement has changed nothing, so its translation may run instead.
        translate = not self._in_block and plan.decision is None
        run = functools.partial(
            self._b.run,
            sql=plan.sql,
            kind=plan.kind,
            params=params,
            forced=plan.forced,
            translate=translate,
            encode=encode,
        )
        return await self._in_worker(run, guard_limit_s)

    async def _in_worker(self, job: Callable[[_Statement], _T], guard_limit_s: float | None = None) -> _T:
        """Run `job` on a worker thread, stopping it when the client cancels, goes, or a time limit passes."""
        loop = asyncio.get_running_loop()
        statement = _Statement(self._cursor)
        work = loop.run_in_executor(None, job, statement)
        requested = self._cancel_requested = loop.create_future()
        assert self._client.closed is not None
        timeout_ms = self._s.statement_timeout_ms
        limits = [t for t in (timeout_ms / 1000 if timeout_ms else None, guard_limit_s) if t is not None]
        reason = "closed"  # unless the wait below says otherwise: the session is being torn down
        try:
            await asyncio.wait(
                [work, requested, self._client.closed],
                timeout=min(limits) if limits else None,
                return_when=asyncio.FIRST_COMPLETED,
            )
            timed_out = "guard" if guard_limit_s is not None and min(limits) == guard_limit_s else "timeout"
            reason = "cancel" if requested.done() else "closed" if self._client.is_closed else timed_out
        finally:
            self._cancel_requested = None
            if not work.done():
                if reason == "closed":
                    self._b._metrics.add(disconnect_cancels=1)
                    log.info("a DuckDB session ended with a statement running: interrupting it")
                while not work.done():
                    statement.stop(reason)
                    await asyncio.wait([work], timeout=_INTERRUPT_AGAIN_S)
        if self._client.is_closed:  # nobody is left to answer: the session ends here, before any pipelined rest
            work.exception()  # retrieved, so asyncio does not report a failure no client will read
            raise ConnectionResetError("the client went away during a statement")
        if statement.stopped == "guard" and work.exception() is not None:
            raise _GuardTimeout
        return work.result()

    async def _plan(self, sql: str, *, allow_params: bool) -> _Plan:
        """How to run one statement's text: as is, rewritten with a forced join order, or answered here."""
        local = self._local_plan(sql)
        if local is not None:
            return local
        if duck_typeinfo.is_lookup(sql):  # asyncpg's type introspection, answered from duck_types
            return _Plan(duck_typeinfo.ANSWER, "SELECT", param_oids=(duck_typeinfo.OID_ARRAY,))
        statements, sql = self._statements(sql)
        if len(statements) != 1:
            raise SQLFailure("cannot insert multiple commands into a prepared statement", "42601")
        kind = statements[0].type.name
        refused = _configuration_refused(sql, kind, self._b._settings)
        if refused is not None:
            raise refused
        if kind == "COPY" and is_copy(sql):
            command = parse_copy(sql)
            if command.stdio:
                return _Plan(sql, kind, copy=command)
            if not self._b._external:  # DuckDB would refuse it too, in its own words
                raise SQLFailure(_COPY_FILE_REFUSED[command.into], "42501")
        interceptor = self._b._interceptor
        planned = kind in ("SELECT", "EXPLAIN")  # an EXPLAIN shows the plan of the arm it would run (explain.py)
        if planned and interceptor is not None and self._s.enabled and not duck_catalog.reads_catalog(sql):
            # An interrupted statement inside a transaction block would abort it: only outside one is a try re-run.
            decision = await interceptor.decide(
                sql, database=str(self._b.path), allow_params=allow_params, can_retry=not self._in_block
            )
            if decision is not None:
                text = sql if decision.untouched else decision.proposal.sql
                return _Plan(text, kind, forced=decision.forced, decision=decision)
        return _Plan(sql, kind)

    def _statements(self, sql: str) -> tuple[list[duckdb.Statement], str]:
        """DuckDB's parse of `sql` and the text it parsed: `sql`, or its translation when DuckDB's parser refuses it.

        A PostgreSQL setting or catalog query is first put in the terms DuckDB runs (duck_settings, duck_catalog).
        """
        sql = duck_settings.command(sql) or duck_catalog.rewrite(sql) or sql
        try:
            return self._cursor.extract_statements(sql), sql
        except duckdb.ParserException as exc:
            translated = to_duckdb(sql)
            if translated is not None:
                text = ";\n".join(translated)
                with contextlib.suppress(duckdb.Error):
                    return self._cursor.extract_statements(text), text
            raise _failure(exc) from None
        except duckdb.Error as exc:
            raise _failure(exc) from None

    def _local_plan(self, sql: str) -> _Plan | None:
        """Session commands answered by the proxy itself (DuckDB would reject them)."""
        cursor = duck_cursors.parse(sql)
        if cursor is not None:
            return _Plan(sql, cursor.kind, cursor=cursor)
        switch = session_switch(sql)
        if switch is not None:  # the switch is the proxy's own; DuckDB has no such setting
            return _Plan(sql, "SET", local=_Local(functools.partial(self._switch, switch)))
        deallocate = _DEALLOCATE.match(sql)
        if deallocate is not None:  # drivers (psycopg on rollback) send this; prepared statements live here
            return _Plan(sql, "DEALLOCATE", local=_Local(functools.partial(self._deallocate, deallocate.group(1))))
        timeout = _TIMEOUT_COMMAND.match(sql)
        if timeout is None:
            return None
        verb = (timeout.group("verb") or "SET").upper()
        if verb == "SHOW":
            return _Plan(sql, verb, local=_Local(self._show_timeout, [_TIMEOUT_COLUMN]))
        return _Plan(sql, verb, local=_Local(functools.partial(self._set_timeout, verb, timeout.group("value"))))

    def _switch(self, enabled: bool) -> _Result:
        self._s.enabled = enabled
        return _Result(None, [], "SET")

    def _deallocate(self, name: str) -> _Result:
        if name.upper() == "ALL":
            self._s.statements.clear()
            return _Result(None, [], "DEALLOCATE ALL")
        self._s.statements.pop(name, None)
        return _Result(None, [], "DEALLOCATE")

    def _set_timeout(self, tag: str, value: str | None) -> _Result:
        """SET (a number, a quoted string with a unit, or DEFAULT) or RESET (`value` None)."""
        if value is None or value.upper() == "DEFAULT":
            ms = 0
        else:
            ms = _timeout_ms(value[1:-1].replace("''", "'") if value.startswith("'") else value)
        self._s.statement_timeout_ms = ms
        return _Result(None, [], tag)

    def _show_timeout(self) -> _Result:
        return _Result([_TIMEOUT_COLUMN], [wire.data_row([_show_ms(self._s.statement_timeout_ms).encode()])], "SHOW")

    def _track_transaction(self, sql: str, kind: str, failed: bool) -> None:
        """ReadyForQuery status as PostgreSQL would report it: an error inside a transaction leaves it failed."""
        if failed:
            self._s.status = "E" if self._s.status != "I" else "I"
        elif kind == "TRANSACTION":
            first = sql.lstrip().split(None, 1)[0].upper().rstrip(";") if sql.strip() else ""
            before, self._s.status = self._s.status, "T" if first in ("BEGIN", "START") else "I"
            if self._s.status == "I" and not self._s.implicit:
                self._s.cursors.transaction_ended(committed=before == "T" and first in ("COMMIT", "END"))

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
            return []  # Flush needs nothing (answers are written at once); COPY data after a failed COPY is dropped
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
                catalog_writes.check(self._cursor, text)
                texts = [statement.query for statement in self._statements(text)[0]]
            except SQLFailure as exc:
                out.append(self._error(exc))
        if not texts and not out:
            out.append(wire.EMPTY_QUERY)
        failed = False
        for sql in texts:
            if self._s.status == "E" and not sql.lstrip().upper().startswith(("ROLLBACK", "ABORT", "COMMIT", "END")):
                out.append(wire.error_response("current transaction is aborted, commands ignored", code="25P02"))
                break
            opens = sql.lstrip()[:5].upper().startswith(("BEGIN", "START"))
            try:
                # Several statements run as one transaction, as in PostgreSQL; opened before planning, so the
                # guard and the translation know a failure would abort it. The client's own BEGIN takes it over.
                if len(texts) > 1 and not self._in_block and not opens:
                    await self._begin_implicit()
                plan = await self._plan(sql, allow_params=False)
                out += explain.notices(plan.decision)
                if opens and self._s.implicit and plan.kind == "TRANSACTION":
                    self._s.implicit = False
                    result = _Result(None, [], "BEGIN")
                elif plan.copy is not None:
                    result = await self._copy(plan.copy, out)
                else:
                    result = await self._execute(plan, [])
                if plan.kind == "TRANSACTION" and not opens:  # the client's COMMIT/ROLLBACK ended the implicit one
                    self._s.implicit = False
            except SQLFailure as exc:
                self._b._metrics.add(server_errors=1)
                self._track_transaction(sql, "", failed=True)
                out.append(self._error(exc))
                failed = True
                break
            self._track_transaction(sql, plan.kind, failed=False)
            if result.columns is not None:
                out.append(wire.row_description(result.columns))
            out.extend(result.rows)
            out.append(wire.command_complete(result.tag))
        if self._s.implicit:
            self._s.implicit = False
            try:
                await self._run(_Plan("ROLLBACK" if failed else "COMMIT", "TRANSACTION"), [])
            except SQLFailure as exc:  # a commit DuckDB refuses (a write conflict) rolls back: the client hears of it
                self._b._metrics.add(server_errors=1)
                out.append(self._error(exc))
                failed = True
            self._s.cursors.transaction_ended(committed=not failed)
        out.append(wire.ready_for_query(self._s.status))
        return out

    async def _begin_implicit(self) -> None:
        await self._run(_Plan("BEGIN", "TRANSACTION"), [])
        self._s.implicit = True

    async def _copy(self, command: CopyCommand, out: list[bytes]) -> _Result:
        """COPY FROM STDIN or TO STDOUT, over the wire; `out` (the Query's answers so far) is sent on the way."""
        self._b._metrics.add(queries=1)
        return await (self._copy_in(command, out) if command.into else self._copy_out(command, out))

    async def _copy_out(self, command: CopyCommand, out: list[bytes]) -> _Result:
        writer = copy_format.RowWriter(command.format)
        result = await self._run(_Plan(command.rows_sql, "SELECT"), [], encode=duck_results.Encoding(cells=writer.row))
        columns = result.columns or []
        out.append(copy_format.copy_out_response(len(columns)))
        if command.format.header:
            out.append(writer.header([c.name for c in columns]))
        for start in range(0, len(result.rows), _COPY_OUT_ROWS):
            out.extend(result.rows[start : start + _COPY_OUT_ROWS])
            await self._flush(out)
        out.append(copy_format.COPY_DONE)
        return _Result(None, [], f"COPY {len(result.rows)}")

    async def _copy_in(self, command: CopyCommand, out: list[bytes]) -> _Result:
        """Insert the client's rows batch by batch, in one transaction: a CopyFail or an error leaves none.

        No lock is held while the client's data is awaited, so a slow client holds up no other session.
        """
        columns = await self._in_worker(functools.partial(self._b.copy_columns, command=command))
        if not self._in_block:
            await self._begin_implicit()  # committed or rolled back with the rest of the Query
        out.append(copy_format.copy_in_response(columns))
        await self._flush(out)
        batcher = copy_format.Batcher(command.format)
        rows, first, ended = 0, True, False
        while True:
            frame = await self._next_frame()
            if frame is None:
                raise ConnectionResetError("the client went away during COPY FROM STDIN")
            if frame.type == b"f":
                raise SQLFailure(f"COPY from stdin failed: {wire.query_text(frame.body)}", "57014")
            if frame.type in b"HS":
                continue  # PostgreSQL ignores Flush and Sync during COPY
            if frame.type not in b"dc":
                raise SQLFailure(f"unexpected message type 0x{frame.type[0]:02X} during COPY from stdin", "08P01")
            batch = batcher.feed(frame.body) if frame.type == b"d" else batcher.finish()
            if batch and not ended:
                job = functools.partial(self._b.copy_batch, command=command, columns=columns, data=batch, first=first)
                inserted, ended = await self._in_worker(job)
                rows, first = rows + inserted, False
            if frame.type == b"c":
                return _Result(None, [], f"COPY {rows}")

    async def _extended(self, frame: Frame) -> list[bytes]:
        kind, s = frame.type, self._s
        if kind == b"P":
            msg = wire.parse_parse(frame.body)
            catalog_writes.check(self._cursor, msg.sql)
            plan = await self._plan(msg.sql, allow_params=True)
            if plan.copy is not None:
                raise SQLFailure("COPY FROM STDIN and TO STDOUT need the simple query protocol here", "0A000")
            s.statements[msg.name] = _Prepared(plan, msg.param_oids)
            return [*explain.notices(plan.decision), wire.PARSE_COMPLETE]
        if kind == b"B":
            bind = wire.parse_bind(frame.body)
            prepared = s.statements.get(bind.statement)
            if prepared is None:
                raise SQLFailure(f'prepared statement "{bind.statement}" does not exist', "26000")
            codes = duck_results.formats(bind.param_formats, len(bind.params), "parameter formats", "parameters")
            binary = [code == 1 for code in codes]
            declared = prepared.param_oids
            oids = list(declared)
            if duck_params.needs_types(declared, bind.params, binary):
                oids = await self._parameter_oids(prepared)
            oids += [0] * (len(bind.params) - len(oids))
            values = [
                duck_params.from_param(raw, oid, b) for raw, oid, b in zip(bind.params, oids, binary, strict=False)
            ]
            encode = duck_results.Encoding(bind.result_formats)
            s.portals[bind.portal] = _Portal(prepared.plan, values, encode)
            return [wire.BIND_COMPLETE]
        if kind == b"D":
            target, name = wire.parse_target(frame.body)
            if target == "S":
                prepared = s.statements.get(name)
                if prepared is None:
                    raise SQLFailure(f'prepared statement "{name}" does not exist', "26000")
                oids = await self._parameter_oids(prepared)
                plan = prepared.plan
                if isinstance(plan.cursor, duck_cursors.Fetch) and plan.cursor.name in s.cursors.open:
                    columns: list[Column] | None = duck_results.columns(s.cursors.open[plan.cursor.name].description)
                else:  # on a worker thread: the backend's lock may be held by another session's statement
                    loop = asyncio.get_running_loop()
                    columns = await loop.run_in_executor(None, self._b.describe, self._cursor, plan)
                return [wire.parameter_description(oids), wire.row_description(columns) if columns else wire.NO_DATA]
            if name not in s.portals and name in s.cursors.open:  # a declared cursor is a portal too (psycopg 3)
                return [wire.row_description(s.cursors.open[name].columns())]
            portal = await self._run_portal(name)
            assert portal.result is not None
            cols = portal.result.columns
            return [wire.row_description(cols) if cols is not None else wire.NO_DATA]
        if kind == b"E":
            name, limit = wire.parse_execute(frame.body)
            portal = await self._run_portal(name)
            result = portal.result
            assert result is not None
            if limit <= 0 or result.columns is None:
                start, portal.sent = portal.sent, len(result.rows)
            else:  # a row limit: as PostgreSQL, a full batch suspends the portal, the next Execute goes on from there
                start, portal.sent = portal.sent, min(portal.sent + limit, len(result.rows))
                if portal.sent - start == limit:
                    return [*result.rows[start : portal.sent], wire.PORTAL_SUSPENDED]
            tag = result.tag if start == 0 else _LAST_COUNT.sub(str(portal.sent - start), result.tag)
            return [*result.rows[start : portal.sent], wire.command_complete(tag)]
        if kind == b"C":
            target, name = wire.parse_target(frame.body)
            if target == "S":
                s.statements.pop(name, None)
            else:
                s.portals.pop(name, None)
            return [wire.CLOSE_COMPLETE]
        raise ProtocolViolation(f"message type {kind!r} is not supported by the embedded DuckDB backend")

    async def _parameter_oids(self, prepared: _Prepared) -> list[int]:
        """Each parameter's type: the one Parse gave, else DuckDB's (looked up once per prepared statement)."""
        plan, declared = prepared.plan, prepared.param_oids
        if prepared.inferred is None and (plan.local is not None or plan.param_oids):
            prepared.inferred = plan.param_oids or (TEXT,) * duck_params.count(plan.sql)
        elif prepared.inferred is None:
            sql = plan.cursor.query if isinstance(plan.cursor, duck_cursors.Declare) else plan.sql
            prepared.inferred = await self._in_worker(functools.partial(self._b.parameter_types, sql=sql))
        inferred = prepared.inferred + (TEXT,) * (len(declared) - len(prepared.inferred))
        return [declared[i] if i < len(declared) and declared[i] else oid for i, oid in enumerate(inferred)]

    async def _run_portal(self, name: str) -> _Portal:
        portal = self._s.portals.get(name)
        if portal is None:
            raise SQLFailure(f'portal "{name}" does not exist', "34000")
        if portal.result is None:
            if self._s.status == "E" and portal.plan.kind != "TRANSACTION":
                raise SQLFailure("current transaction is aborted, commands ignored", "25P02")
            portal.result = await self._execute(portal.plan, portal.params, portal.encode)
            self._track_transaction(portal.plan.sql, portal.plan.kind, failed=False)
        return portal
