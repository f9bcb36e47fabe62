"""One client session relayed to its own upstream PostgreSQL connection.

The relay forwards the client's bytes untouched except where it intercepts a SELECT.
To know which server responses belong to which message, it keeps a queue with one
entry per client message that the server answers (`_Pending`), popping entries as
their last response arrives, exactly as the v3 protocol orders them; after an error
in the extended protocol the server skips everything up to Sync, and so does the queue.

Forcing the join order: a rewritten statement must be planned with
``join_collapse_limit=1`` (and ``from_collapse_limit=1``) without touching the client's
own settings. The proxy sends, on the client's session and in the same pipeline, a
helper statement that saves the current values into ``rlqopt.saved_*`` and sets both
limits to 1 with ``set_config(..., is_local => true)``, then the client's planning step
(Bind, where PostgreSQL plans), then a helper that puts the saved values back. Both are
transaction-local, so if anything in between fails, the transaction's rollback (the
implicit one in idle state, or the client's own) restores the values by itself. The
helpers' responses are swallowed, so the client sees exactly the original message flow.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from server.proxy import wire
from server.proxy.cancel import CancelRegistry, upstream_cancel
from server.proxy.metrics import ProxyMetrics
from server.proxy.rewriter import Interceptor, session_switch
from server.proxy.wire import Frame, FrameBuffer, ProtocolViolation

log = logging.getLogger("rlqopt.proxy")

_CHUNK = 65536
_PORTAL = "__rlqopt_portal"
_FORCE = "__rlqopt_force"
_RESTORE = "__rlqopt_restore"
_LIMITS = ("join_collapse_limit", "from_collapse_limit")
_FORCE_SQL = "SELECT " + ", ".join(
    [f"set_config('rlqopt.saved_{g}', current_setting('{g}'), true)" for g in _LIMITS]
    + [f"set_config('{g}', '1', true)" for g in _LIMITS]
)
_RESTORE_SQL = "SELECT " + ", ".join(f"set_config('{g}', current_setting('rlqopt.saved_{g}'), true)" for g in _LIMITS)
# Responses that end the server's answer to each kind of client message.
_ENDS = {b"P": b"1", b"B": b"2", b"C": b"3", b"D": b"Tn", b"E": b"CIs"}
_ASYNC = b"NSA"  # NoticeResponse, ParameterStatus, NotificationResponse: may arrive at any time


@dataclass(slots=True)
class _Pending:
    kind: bytes
    relay: bool = True
    on_error: Callable[[], None] | None = None


class PostgresSession:
    def __init__(
        self,
        client_reader: asyncio.StreamReader,
        client_writer: asyncio.StreamWriter,
        startup_raw: bytes,
        params: dict[str, str],
        *,
        upstream: tuple[str, int],
        metrics: ProxyMetrics,
        registry: CancelRegistry,
        interceptor: Interceptor | None,
        max_message_bytes: int,
        message_timeout_s: float,
        connect_timeout_s: float,
    ) -> None:
        self._cr, self._cw = client_reader, client_writer
        self._startup_raw = startup_raw
        self.database = params.get("database") or params.get("user", "")
        self._upstream = upstream
        self._metrics = metrics
        self._registry = registry
        self._interceptor = interceptor
        self._max = max_message_bytes
        self._timeout = message_timeout_s
        self._connect_timeout = connect_timeout_s
        self._ur: asyncio.StreamReader | None = None
        self._uw: asyncio.StreamWriter | None = None
        self._pending: deque[_Pending] = deque()
        self._forced: set[str] = set()  # prepared statements whose text was rewritten
        self._helpers_ready = False
        self.enabled = True
        self.status = "I"
        self.key: tuple[int, int] | None = None

    # -- lifecycle ------------------------------------------------------------

    async def run(self) -> None:
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection(*self._upstream), self._connect_timeout)
        except (OSError, TimeoutError) as exc:
            self._metrics.add(errors=1)
            host, port = self._upstream
            await self._fatal(f"rlqopt proxy cannot reach upstream PostgreSQL at {host}:{port}: {exc}", "08006")
            return
        self._ur, self._uw = reader, writer
        try:
            writer.write(self._startup_raw)
            if not await self._authenticate():
                return
            tasks = [asyncio.create_task(self._pump_client()), asyncio.create_task(self._pump_upstream())]
            try:
                done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for task in tasks:
                    task.cancel()
            for task in done:
                failure = task.exception()
                if isinstance(failure, ProtocolViolation):
                    self._metrics.add(errors=1)
                    log.warning("closing session on %s: %s", self.database, failure)
                    await self._fatal(str(failure), "08P01")
                elif isinstance(failure, ConnectionError):
                    pass  # the peer went away; nothing left to tell it
                elif failure is not None:
                    self._metrics.add(errors=1)
                    log.error("proxy session failed", exc_info=failure)
                    await self._fatal(f"rlqopt proxy internal error: {type(failure).__name__}: {failure}", "XX000")
        finally:
            self._registry.drop(self.key)
            await self._close_upstream()

    async def _close_upstream(self) -> None:
        if self._uw is None:
            return
        with contextlib.suppress(Exception):
            if not self._uw.is_closing():
                self._uw.write(wire.message(b"X"))
            self._uw.close()
            await asyncio.wait_for(self._uw.wait_closed(), 1.0)

    async def _fatal(self, text: str, code: str) -> None:
        with contextlib.suppress(Exception):
            self._cw.write(wire.error_response(text, code=code, severity="FATAL"))
            await asyncio.wait_for(self._cw.drain(), 1.0)

    async def _read(self, reader: asyncio.StreamReader, buf: FrameBuffer, who: str) -> bytes:
        """Next chunk; a message left half-sent longer than the timeout is a protocol violation."""
        if not buf.partial:
            return await reader.read(_CHUNK)
        try:
            return await asyncio.wait_for(reader.read(_CHUNK), self._timeout)
        except TimeoutError:
            raise ProtocolViolation(
                f"incomplete message from {who}: nothing more arrived in {self._timeout:g}s"
            ) from None

    # -- authentication: relayed, never terminated here -------------------------

    async def _authenticate(self) -> bool:
        """Relay the upstream's authentication exchange until ReadyForQuery; False if it ended the session."""
        assert self._ur is not None and self._uw is not None
        up = FrameBuffer(max_length=None)
        client = FrameBuffer(max_length=self._max, allowed=frozenset(b"p"))
        while True:
            await self._uw.drain()
            data = await self._ur.read(_CHUNK)
            if not data:
                return False
            up.feed(data)
            out: list[bytes] = []
            for frame in up.frames():
                if frame.type == b"K":
                    pid, secret = int.from_bytes(frame.body[:4]), int.from_bytes(frame.body[4:8])
                    host, port = self._upstream
                    self.key = self._registry.register(upstream_cancel(host, port, pid, secret, self._connect_timeout))
                    out.append(wire.backend_key_data(*self.key))
                    continue
                out.append(frame.raw)
                if frame.type == b"E":
                    self._cw.write(b"".join(out))
                    await self._cw.drain()
                    return False
                if frame.type == b"Z":
                    self.status = frame.body[:1].decode()
                    self._cw.write(b"".join(out))
                    await self._cw.drain()
                    return True
                if frame.type == b"R" and int.from_bytes(frame.body[:4]) not in (0, 12):
                    # Every request except Ok and SASLFinal expects exactly one answer from the client.
                    self._cw.write(b"".join(out))
                    out.clear()
                    await self._cw.drain()
                    answer = await self._one_client_frame(client)
                    if answer is None:
                        return False
                    self._uw.write(answer.raw)
            if out:
                self._cw.write(b"".join(out))
                await self._cw.drain()

    async def _one_client_frame(self, buf: FrameBuffer) -> Frame | None:
        while True:
            for frame in buf.frames():
                return frame
            data = await self._read(self._cr, buf, "client")
            if not data:
                return None
            buf.feed(data)

    # -- client -> upstream -------------------------------------------------------

    async def _pump_client(self) -> None:
        assert self._uw is not None
        buf = FrameBuffer(max_length=self._max, allowed=wire.FRONTEND_TYPES)
        while True:
            data = await self._read(self._cr, buf, "client")
            if not data:
                return
            buf.feed(data)
            out: list[bytes] = []
            for frame in buf.frames():
                if await self._on_client(frame, out):
                    self._uw.write(b"".join(out))
                    return
            if out:
                self._uw.write(b"".join(out))
                await self._uw.drain()

    def _send(self, out: list[bytes], raw: bytes, kind: bytes | None, **pending: object) -> None:
        if kind is not None:
            self._pending.append(_Pending(kind, **pending))  # type: ignore[arg-type]
        out.append(raw)

    async def _rewrite(self, sql: str, *, allow_params: bool) -> str | None:
        if self._interceptor is None or not self.enabled or self.status == "E":
            return None
        return await self._interceptor.rewrite(sql, database=self.database, allow_params=allow_params)

    async def _on_client(self, frame: Frame, out: list[bytes]) -> bool:
        """Queue what to send upstream for one client message; True once the client said Terminate."""
        kind = frame.type
        if kind == b"Q":
            self._metrics.add(queries=1)
            self._forced.discard("")  # a simple Query destroys the unnamed statement
            try:
                sql = wire.query_text(frame.body)
            except ProtocolViolation:
                self._send(out, frame.raw, b"Q")  # let the server word the rejection
                return False
            self._note_switch(sql)
            new_sql = await self._rewrite(sql, allow_params=False)
            if new_sql is None:
                self._send(out, frame.raw, b"Q")
            else:
                self._simple_as_extended(new_sql, out)
        elif kind == b"P":
            await self._on_parse(frame, out)
        elif kind == b"B":
            self._on_bind(frame, out)
        elif kind == b"E":
            self._metrics.add(queries=1)
            self._send(out, frame.raw, b"E")
        elif kind == b"C":
            with contextlib.suppress(ProtocolViolation):
                target, name = wire.parse_target(frame.body)
                if target == "S":
                    self._forced.discard(name)
            self._send(out, frame.raw, b"C")
        elif kind in (b"D", b"S"):
            self._send(out, frame.raw, kind)
        elif kind == b"F":
            self._send(out, frame.raw, b"Q")  # a FunctionCall is answered up to ReadyForQuery, like a Query
        elif kind == b"X":
            out.append(frame.raw)
            return True
        else:  # Flush, COPY data/done/fail, password messages: no answer of their own
            out.append(frame.raw)
        return False

    def _note_switch(self, sql: str) -> None:
        switch = session_switch(sql)
        if switch is not None:
            self.enabled = switch
            log.info("interception %s for a session on %s", "on" if switch else "off", self.database)

    async def _on_parse(self, frame: Frame, out: list[bytes]) -> None:
        try:
            msg = wire.parse_parse(frame.body)
        except ProtocolViolation:
            self._send(out, frame.raw, b"P")
            return
        self._note_switch(msg.sql)
        was_forced = msg.name in self._forced

        def revert() -> None:  # a failed Parse leaves the old statement (if any) in place
            (self._forced.add if was_forced else self._forced.discard)(msg.name)

        new_sql = await self._rewrite(msg.sql, allow_params=True)
        if new_sql is None:
            self._forced.discard(msg.name)
            self._send(out, frame.raw, b"P", on_error=revert)
        else:
            self._forced.add(msg.name)
            self._send(out, wire.parse(msg.name, new_sql, msg.param_oids), b"P", on_error=revert)

    def _on_bind(self, frame: Frame, out: list[bytes]) -> None:
        try:
            _, statement = wire.bind_names(frame.body)
        except ProtocolViolation:
            statement = None
        if statement is None or statement not in self._forced:
            self._send(out, frame.raw, b"B")
            return
        self._helper(_FORCE, out)
        self._send(out, frame.raw, b"B")  # PostgreSQL plans at Bind, under the forced limits
        self._helper(_RESTORE, out)

    def _simple_as_extended(self, sql: str, out: list[bytes]) -> None:
        """Run a rewritten simple Query as Parse/Bind/Describe/Execute/Sync on the unnamed statement.

        The client sees RowDescription, DataRows, CommandComplete and ReadyForQuery, the
        same messages a simple Query yields; Parse/BindComplete and the helpers are swallowed.
        The limits stay forced until the statement has run, as SET LOCAL would for a statement.
        """
        self._helper(_FORCE, out)
        self._send(out, wire.parse("", sql), b"P", relay=False)
        self._send(out, wire.bind("", ""), b"B", relay=False)
        self._send(out, wire.describe("P", ""), b"D")
        self._send(out, wire.execute(""), b"E")
        self._helper(_RESTORE, out)
        self._send(out, wire.SYNC, b"S")

    def _helper(self, name: str, out: list[bytes]) -> None:
        if not self._helpers_ready:
            self._helpers_ready = True

            def not_ready() -> None:
                self._helpers_ready = False

            for helper, sql in ((_FORCE, _FORCE_SQL), (_RESTORE, _RESTORE_SQL)):
                # Close first: a helper left over from before a DEALLOCATE we could not attribute is harmless.
                self._send(out, wire.close("S", helper), b"C", relay=False, on_error=not_ready)
                self._send(out, wire.parse(helper, sql), b"P", relay=False, on_error=not_ready)
        self._send(out, wire.bind(_PORTAL, name), b"B", relay=False)
        self._send(out, wire.execute(_PORTAL), b"E", relay=False)
        self._send(out, wire.close("P", _PORTAL), b"C", relay=False)

    # -- upstream -> client -------------------------------------------------------

    async def _pump_upstream(self) -> None:
        assert self._ur is not None
        buf = FrameBuffer(max_length=None)
        while True:
            data = await self._ur.read(_CHUNK)
            if not data:
                return
            buf.feed(data)
            out = [frame.raw for frame in buf.frames() if self._route(frame)]
            if out:
                self._cw.write(b"".join(out))
                await self._cw.drain()

    def _route(self, frame: Frame) -> bool:
        """Advance the pending queue past one server message; True if the client should see it."""
        kind = frame.type
        if kind in _ASYNC:
            return True
        pending = self._pending
        if kind == b"Z":
            self.status = frame.body[:1].decode()
            relay = True
            while pending:
                entry = pending.popleft()
                if entry.kind in (b"Q", b"S"):
                    relay = entry.relay
                    break
            return relay
        if not pending:
            return True
        head = pending[0]
        if kind == b"E":
            self._metrics.add(server_errors=1)
            if head.kind == b"Q":
                return True
            # Extended protocol: the server now discards everything up to Sync.
            while pending and pending[0].kind != b"S":
                entry = pending.popleft()
                if entry.on_error is not None:
                    entry.on_error()
            return True  # an error in a helper aborts the client's batch too, so the client must see it
        if kind == b"C":
            tag = wire.command_tag(frame.body)
            if tag.startswith(("DEALLOCATE", "DISCARD")):
                self._helpers_ready = False
                if tag in ("DEALLOCATE ALL", "DISCARD ALL"):
                    self._forced.clear()
        ends = _ENDS.get(head.kind)
        if ends is not None and kind in ends:
            pending.popleft()
        return head.relay
