"""One DuckDB session's statements: planning (the optimizer's decision, the commands answered here),
running them on the worker thread with cancel/timeout/guard, and transaction status.

The base of the session's parts: COPY (`copy`) and the wire protocols (`protocol`)
build on it, so it also holds the client I/O they share (the next frame, a flush). Kept apart
from the protocols because the same planning and running serve a simple Query, a Parse/Bind/Execute
and a DECLARE's query alike.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import re
from collections.abc import Callable
from dataclasses import replace
from typing import Any, TypeVar

import duckdb

from rlqopt.optimizer.arms.hints import Arm, Proposal
from rlqopt.server.proxy import wire
from rlqopt.server.proxy.conn import Conn
from rlqopt.server.proxy.duckdb import catalog as duck_catalog
from rlqopt.server.proxy.duckdb import catalog_writes
from rlqopt.server.proxy.duckdb import cursors as duck_cursors
from rlqopt.server.proxy.duckdb import pg_syntax as duck_pg_syntax
from rlqopt.server.proxy.duckdb import results as duck_results
from rlqopt.server.proxy.duckdb import savepoints as duck_savepoints
from rlqopt.server.proxy.duckdb import settings as duck_settings
from rlqopt.server.proxy.duckdb import typeinfo as duck_typeinfo
from rlqopt.server.proxy.duckdb.copy_command import is_copy, parse_copy
from rlqopt.server.proxy.duckdb.dialect import to_duckdb
from rlqopt.server.proxy.duckdb.engine import DuckEngine, failure
from rlqopt.server.proxy.duckdb.errors import SQLFailure
from rlqopt.server.proxy.duckdb.interrupt import (
    INTERRUPT_AGAIN_S,
    TIMEOUT_COLUMN,
    TIMEOUT_COMMAND,
    GuardTimeout,
    Statement,
    show_ms,
    timeout_ms,
)
from rlqopt.server.proxy.duckdb.plan import ROWS, Local, Plan, Result, SessionState, configuration_refused
from rlqopt.server.proxy.duckdb.results import ResultEncoder
from rlqopt.server.proxy.planning.statement_text import session_switch
from rlqopt.server.proxy.wire import Column, Frame, FrameBuffer, ProtocolViolation

log = logging.getLogger("rlqopt.proxy")

_ENDS = re.compile(r"^\s*(?:COMMIT|END)\b", re.I)
# SQL-level prepared statements (names unquoted: DuckDB's are case-insensitive); their kinds are kept per session.
_PREPARE = re.compile(r"^\s*PREPARE\s+(?P<name>\w+)\s+AS\s+(?P<body>.*)$", re.I | re.S)
_EXECUTE = re.compile(r"^\s*EXECUTE\s+(?P<name>\w+)\b", re.I)
_DEALLOCATE = re.compile(r"^\s*DEALLOCATE\s+(?:PREPARE\s+)?(\w+)\s*;?\s*$", re.I)
_T = TypeVar("_T")
_SAVEPOINT = "SAVEPOINT"  # the kind of SAVEPOINT, RELEASE and ROLLBACK TO, answered by the proxy (`savepoints`)
# What PostgreSQL answers a role without pg_read/write_server_files or pg_execute_server_program.
_COPY_FILE_REFUSED = {  # by COPY's direction: into the table (FROM a file) or out of it
    True: "must be superuser or have privileges of the pg_read_server_files role to COPY from a file",
    False: "must be superuser or have privileges of the pg_write_server_files role to COPY to a file",
}


class SessionExecution:
    def __init__(self, backend: DuckEngine, cursor: duckdb.DuckDBPyConnection, client: Conn) -> None:
        self._b = backend
        self._cursor = cursor
        self._client = client
        self._s = SessionState()
        self._cancel_requested: asyncio.Future[None] | None = None  # while a statement runs in DuckDB
        self._buf = FrameBuffer(max_length=backend._max, allowed=wire.FRONTEND_TYPES)
        self._frames: list[Frame] = []  # received and not yet handled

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

    async def _execute(self, plan: Plan, params: list[Any], encode: ResultEncoder | None = None) -> Result:
        """Run a planned statement; `encode` is the Bind's result formats (None: a simple Query's)."""
        self._b._metrics.add(queries=1)
        if plan.local is not None:
            return plan.local.run()
        if plan.kind == "TRANSACTION" and self._s.status == "E" and _ENDS.match(plan.sql):
            plan = Plan("ROLLBACK", "TRANSACTION")  # PostgreSQL's COMMIT of a failed transaction rolls it back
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
        except GuardTimeout:
            interceptor.finished(decision, None, params=texts)
            native = replace(decision, proposal=Proposal(Arm("native"), decision.original, ()))
            result = await self._run(Plan(decision.original, plan.kind), params, encode=encode)
            interceptor.finished(native, result.seconds, rows=len(result.rows), params=texts)
            return result
        interceptor.finished(decision, result.seconds, rows=len(result.rows), params=texts)
        return result

    async def _cursor_command(
        self, command: duck_cursors.Command, params: list[Any], encode: ResultEncoder | None
    ) -> Result:
        """DECLARE runs its query now and keeps the rows; FETCH and MOVE read them, CLOSE drops them."""
        cursors = self._s.cursors
        if isinstance(command, duck_cursors.Close):
            return Result(None, [], cursors.close(command))
        if isinstance(command, duck_cursors.Declare):
            cursors.check(command, self._in_block)
            catalog_writes.check(self._cursor, command.query)
            plan = await self._plan(command.query, allow_params=True)
            if plan.kind not in ROWS or plan.local is not None or plan.copy is not None or plan.cursor is not None:
                raise SQLFailure("DECLARE CURSOR needs a query that returns rows", "42601")
            kept: list[tuple[duck_results.Description, list[tuple[Any, ...]]]] = []

            def keep(
                description: duck_results.Description, rows: list[tuple[Any, ...]]
            ) -> tuple[list[Column], list[bytes]]:
                kept.append((description, rows))
                return duck_results.columns(description), []

            await self._execute(plan, params, keep)
            cursors.declare(command, *kept[0], in_block=self._in_block)
            return Result(None, [], "DECLARE CURSOR")
        cursor = cursors.get(command.name)
        rows = cursor.fetch(command)
        if command.move:
            return Result(None, [], f"MOVE {len(rows)}")
        # A simple Query's FETCH from a BINARY cursor sends binary rows; a Bind's formats hold otherwise.
        encode = encode or (duck_results.Encoding((1,)) if cursor.declared.binary else duck_results.TEXT)
        columns, encoded = encode(cursor.description, rows)
        return Result(columns, encoded, f"FETCH {len(rows)}")

    async def _run(
        self,
        plan: Plan,
        params: list[Any],
        guard_limit_s: float | None = None,
        encode: ResultEncoder = duck_results.TEXT,
    ) -> Result:
        """Run in DuckDB until done, cancelled, past the session's timeout, or past `guard_limit_s` (GuardTimeout)."""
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

    async def _in_worker(self, job: Callable[[Statement], _T], guard_limit_s: float | None = None) -> _T:
        """Run `job` on a worker thread, stopping it when the client cancels, goes, or a time limit passes."""
        loop = asyncio.get_running_loop()
        statement = Statement(self._cursor)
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
                    await asyncio.wait([work], timeout=INTERRUPT_AGAIN_S)
        if self._client.is_closed:  # nobody is left to answer: the session ends here, before any pipelined rest
            work.exception()  # retrieved, so asyncio does not report a failure no client will read
            raise ConnectionResetError("the client went away during a statement")
        if statement.stopped == "guard" and work.exception() is not None:
            raise GuardTimeout
        return work.result()

    async def _plan(self, sql: str, *, allow_params: bool) -> Plan:
        """How to run one statement's text: as is, rewritten with a forced join order, or answered here."""
        local = self._local_plan(sql)
        if local is not None:
            return local
        if duck_typeinfo.is_lookup(sql):  # asyncpg's type introspection, answered from duck_types
            return Plan(duck_typeinfo.ANSWER, "SELECT", param_oids=(duck_typeinfo.OID_ARRAY,))
        statements, sql = self._statements(sql)
        if len(statements) != 1:
            raise SQLFailure("cannot insert multiple commands into a prepared statement", "42601")
        kind = statements[0].type.name
        if kind in ("PREPARE", "EXECUTE"):
            executed = self._sql_prepared(sql, kind)
            if executed is not None:  # EXECUTE answers as the prepared statement would: rows, or its count
                return Plan(sql, executed)
        refused = configuration_refused(sql, kind, self._b._settings)
        if refused is not None:
            raise refused
        if kind == "COPY" and is_copy(sql):
            command = parse_copy(sql)
            if command.stdio:
                return Plan(sql, kind, copy=command)
            if not self._b._external:  # DuckDB would refuse it too, in its own words
                raise SQLFailure(_COPY_FILE_REFUSED[command.into], "42501")
        interceptor = self._b._interceptor
        planned = kind in ("SELECT", "EXPLAIN")  # an EXPLAIN shows the plan of the arm it would run (planning.explain)
        if planned and interceptor is not None and self._s.enabled and not duck_catalog.reads_catalog(sql):
            # An interrupted statement inside a transaction block would abort it: only outside one is a try re-run.
            decision = await interceptor.decide(
                sql, database=str(self._b.path), allow_params=allow_params, can_retry=not self._in_block
            )
            if decision is not None:
                text = sql if decision.untouched else decision.proposal.sql
                return Plan(text, kind, forced=decision.forced, decision=decision)
        return Plan(sql, kind)

    def _texts(self, sql: str) -> list[str]:
        """A simple Query's statements, one text each, the proxy's own commands (SAVEPOINT ...) among them.

        When DuckDB cannot read the whole text, each statement is read alone: one statement's refusal
        (a SAVEPOINT, a DROP of several tables) then does not make its neighbours unreadable.
        """
        try:
            return [statement.query for statement in self._statements(sql)[0]]
        except SQLFailure:
            pieces = duck_pg_syntax.split(sql)
            if len(pieces) < 2:
                raise
        texts: list[str] = []
        for piece in pieces:
            if self._local_plan(piece) is not None:
                texts.append(piece)
            else:
                texts += [statement.query for statement in self._statements(piece)[0]]
        return texts

    def _statements(self, sql: str) -> tuple[list[duckdb.Statement], str]:
        """DuckDB's parse of `sql` and the text it parsed: `sql`, or its translation when DuckDB's parser refuses it.

        A PostgreSQL setting or catalog query is first put in the terms DuckDB runs (`settings`, `catalog`).
        """
        sql = duck_settings.command(sql) or duck_catalog.rewrite(sql) or sql
        try:
            return self._cursor.extract_statements(sql), sql
        except (duckdb.ParserException, duckdb.NotImplementedException) as exc:
            translated = to_duckdb(sql)
            if translated is not None:
                text = ";\n".join(translated)
                with contextlib.suppress(duckdb.Error):
                    return self._cursor.extract_statements(text), text
            raise failure(exc) from None
        except duckdb.Error as exc:
            raise failure(exc) from None

    def _sql_prepared(self, sql: str, kind: str) -> str | None:
        """Keep a PREPARE's statement kind by name; the kind an EXECUTE runs (None: not one prepared here)."""
        found = _PREPARE.match(sql) if kind == "PREPARE" else _EXECUTE.match(sql)
        if found is None:
            return None
        name = found.group("name").lower()
        if kind == "EXECUTE":
            return self._s.sql_prepared.get(name)
        with contextlib.suppress(duckdb.Error, IndexError):  # DuckDB's PREPARE will refuse what does not parse
            self._s.sql_prepared[name] = self._cursor.extract_statements(found.group("body"))[0].type.name
        return None

    def _local_plan(self, sql: str) -> Plan | None:
        """Session commands answered by the proxy itself (DuckDB would reject them)."""
        cursor = duck_cursors.parse(sql)
        if cursor is not None:
            return Plan(sql, cursor.kind, cursor=cursor)
        savepoint = duck_savepoints.parse(sql)
        if savepoint is not None:
            return Plan(sql, _SAVEPOINT, local=Local(functools.partial(self._savepoint, savepoint)))
        switch = session_switch(sql)
        if switch is not None:  # the switch is the proxy's own; DuckDB has no such setting
            return Plan(sql, "SET", local=Local(functools.partial(self._switch, switch)))
        deallocate = _DEALLOCATE.match(sql)
        if deallocate is not None:  # drivers (psycopg on rollback) send this; prepared statements live here
            return Plan(sql, "DEALLOCATE", local=Local(functools.partial(self._deallocate, deallocate.group(1))))
        timeout = TIMEOUT_COMMAND.match(sql)
        if timeout is None:
            return None
        verb = (timeout.group("verb") or "SET").upper()
        if verb == "SHOW":
            return Plan(sql, verb, local=Local(self._show_timeout, [TIMEOUT_COLUMN]))
        return Plan(sql, verb, local=Local(functools.partial(self._set_timeout, verb, timeout.group("value"))))

    def _savepoint(self, command: duck_savepoints.Command) -> Result:
        self._s.savepoints.apply(command, in_block=self._s.status != "I", executed=self._s.executed)
        return Result(None, [], command.verb)

    def _switch(self, enabled: bool) -> Result:
        self._s.enabled = enabled
        return Result(None, [], "SET")

    def _deallocate(self, name: str) -> Result:
        if name.upper() == "ALL":
            self._s.statements.clear()
            return Result(None, [], "DEALLOCATE ALL")
        self._s.statements.pop(name, None)
        return Result(None, [], "DEALLOCATE")

    def _set_timeout(self, tag: str, value: str | None) -> Result:
        """SET (a number, a quoted string with a unit, or DEFAULT) or RESET (`value` None)."""
        if value is None or value.upper() == "DEFAULT":
            ms = 0
        else:
            ms = timeout_ms(value[1:-1].replace("''", "'") if value.startswith("'") else value)
        self._s.statement_timeout_ms = ms
        return Result(None, [], tag)

    def _show_timeout(self) -> Result:
        return Result([TIMEOUT_COLUMN], [wire.data_row([show_ms(self._s.statement_timeout_ms).encode()])], "SHOW")

    def _track_transaction(self, sql: str, kind: str, failed: bool) -> None:
        """ReadyForQuery status as PostgreSQL would report it: an error inside a transaction leaves it failed."""
        if failed or kind != _SAVEPOINT:
            self._s.executed += 1
        if failed:
            self._s.status = "E" if self._s.status != "I" else "I"
        elif kind == "TRANSACTION":
            first = sql.lstrip().split(None, 1)[0].upper().rstrip(";") if sql.strip() else ""
            before, self._s.status = self._s.status, "T" if first in ("BEGIN", "START") else "I"
            if self._s.status == "I" and not self._s.implicit:
                self._s.cursors.transaction_ended(committed=before == "T" and first in ("COMMIT", "END"))
                self._s.savepoints.clear()

    @staticmethod
    def _error(exc: SQLFailure | ValueError | ProtocolViolation) -> bytes:
        code = exc.code if isinstance(exc, SQLFailure) else "22P02" if isinstance(exc, ValueError) else "08P01"
        return wire.error_response(str(exc), code=code)

    async def _begin_implicit(self) -> None:
        await self._run(Plan("BEGIN", "TRANSACTION"), [])
        self._s.implicit = True
