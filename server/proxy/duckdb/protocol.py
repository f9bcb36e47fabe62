"""The PostgreSQL v3 frontend of a DuckDB session: the simple Query and the extended protocol
(Parse/Bind/Describe/Execute/Close/Sync), and their error and transaction rules.

Apart from the statements' planning and running (`execute`) because this is only the
wire's framing of them: what each message answers, the skipping up to Sync after an error, and
prepared statements and portals by name.
"""

from __future__ import annotations

import asyncio
import functools
import re

from rlqopt.server.proxy import wire
from rlqopt.server.proxy.duckdb import catalog_writes
from rlqopt.server.proxy.duckdb import cursors as duck_cursors
from rlqopt.server.proxy.duckdb import params as duck_params
from rlqopt.server.proxy.duckdb import results as duck_results
from rlqopt.server.proxy.duckdb.copy import CopyHandling
from rlqopt.server.proxy.duckdb.errors import SQLFailure
from rlqopt.server.proxy.duckdb.plan import Plan, Portal, Prepared, Result
from rlqopt.server.proxy.duckdb.types import TEXT
from rlqopt.server.proxy.planning import explain
from rlqopt.server.proxy.wire import Column, Frame, ProtocolViolation

_LAST_COUNT = re.compile(r"\d+$")  # the row count in a command tag (`SELECT 5`, `FETCH 5`)


class DuckSession(CopyHandling):
    async def run(self) -> None:
        while (frame := await self._next_frame()) is not None:
            out = await self._on_frame(frame)
            if out:
                self._client.write(b"".join(out))
            if not self._frames:
                await self._client.drain()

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
                texts = self._texts(text)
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
                    result = Result(None, [], "BEGIN")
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
                await self._run(Plan("ROLLBACK" if failed else "COMMIT", "TRANSACTION"), [])
            except SQLFailure as exc:  # a commit DuckDB refuses (a write conflict) rolls back: the client hears of it
                self._b._metrics.add(server_errors=1)
                out.append(self._error(exc))
                failed = True
            self._s.cursors.transaction_ended(committed=not failed)
        out.append(wire.ready_for_query(self._s.status))
        return out

    async def _extended(self, frame: Frame) -> list[bytes]:
        kind, s = frame.type, self._s
        if kind == b"P":
            msg = wire.parse_parse(frame.body)
            catalog_writes.check(self._cursor, msg.sql)
            plan = await self._plan(msg.sql, allow_params=True)
            if plan.copy is not None:
                raise SQLFailure("COPY FROM STDIN and TO STDOUT need the simple query protocol here", "0A000")
            s.statements[msg.name] = Prepared(plan, msg.param_oids)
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
            s.portals[bind.portal] = Portal(prepared.plan, values, encode)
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

    async def _parameter_oids(self, prepared: Prepared) -> list[int]:
        """Each parameter's type: the one Parse gave, else DuckDB's (looked up once per prepared statement)."""
        plan, declared = prepared.plan, prepared.param_oids
        if prepared.inferred is None and (plan.local is not None or plan.param_oids):
            prepared.inferred = plan.param_oids or (TEXT,) * duck_params.count(plan.sql)
        elif prepared.inferred is None:
            sql = plan.cursor.query if isinstance(plan.cursor, duck_cursors.Declare) else plan.sql
            prepared.inferred = await self._in_worker(functools.partial(self._b.parameter_types, sql=sql))
        inferred = prepared.inferred + (TEXT,) * (len(declared) - len(prepared.inferred))
        return [declared[i] if i < len(declared) and declared[i] else oid for i, oid in enumerate(inferred)]

    async def _run_portal(self, name: str) -> Portal:
        portal = self._s.portals.get(name)
        if portal is None:
            raise SQLFailure(f'portal "{name}" does not exist', "34000")
        if portal.result is None:
            if self._s.status == "E" and portal.plan.kind != "TRANSACTION":
                raise SQLFailure("current transaction is aborted, commands ignored", "25P02")
            portal.result = await self._execute(portal.plan, portal.params, portal.encode)
            self._track_transaction(portal.plan.sql, portal.plan.kind, failed=False)
        return portal
