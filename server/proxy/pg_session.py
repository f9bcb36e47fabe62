"""One client session relayed to its own upstream PostgreSQL connection.

The relay forwards the client's bytes untouched except where it intercepts a SELECT.

Two modes. In fast mode (the usual one) bytes are forwarded as they arrive and only
ReadyForQuery, errors and DEALLOCATE/DISCARD tags are noted. When the proxy must send
something of its own, it switches to tracking mode, from a quiet point (every earlier
message answered): it keeps a queue with one entry per message the server answers
(`_Pending`), popping entries as their last response arrives, exactly as the v3
protocol orders them (after an error in the extended protocol the server skips
everything up to Sync, and so does the queue), so that the answers to its own messages
can be swallowed. Once the queue is empty again it returns to fast mode.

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
import functools
import logging
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from optimizer.arms.hints import ARM_GUCS, Arm, Proposal
from server.proxy import explain, wire
from server.proxy.cancel import CancelRegistry, upstream_cancel
from server.proxy.conn import Conn
from server.proxy.interceptor import Decision, Interceptor
from server.proxy.metrics import ProxyMetrics
from server.proxy.offload import FINAL, REASONS, Handback, RelayOffload
from server.proxy.statement_text import is_candidate, session_switch
from server.proxy.wire import Frame, FrameBuffer, ProtocolViolation

log = logging.getLogger("rlqopt.proxy")

_PORTAL = "__rlqopt_portal"
_FORCE = "__rlqopt_force"
_RESTORE = "__rlqopt_restore"
# Every planner setting an arm may change, and the time limit a guarded try runs under: the force helper saves
# each and sets those given as parameters (NULL keeps the current value); the restore helper puts them back.
_GUCS = (*ARM_GUCS, "statement_timeout")
_FORCE_SQL = "SELECT " + ", ".join(
    [f"set_config('rlqopt.saved_{g}', current_setting('{g}'), true)" for g in _GUCS]
    + [f"set_config('{g}', coalesce(${k}::text, current_setting('{g}')), true)" for k, g in enumerate(_GUCS, 1)]
)
_RESTORE_SQL = "SELECT " + ", ".join(f"set_config('{g}', current_setting('rlqopt.saved_{g}'), true)" for g in _GUCS)
_HELD_MAX = 8 * 1024 * 1024  # a guarded try's answer held back (to re-run it natively if it runs out of time)
# Responses that end the server's answer to each kind of client message.
_ENDS = {b"P": b"1", b"B": b"2", b"C": b"3", b"D": b"Tn", b"E": b"CIs"}
_ASYNC = b"NSA"  # NoticeResponse, ParameterStatus, NotificationResponse: may arrive at any time
_SYNC_POINTS = (b"Q", b"S")  # client messages answered by ReadyForQuery (a FunctionCall is queued as b"Q")
# The fast path compares message types as ints: indexing bytes gives an int without a new object.
_HEADER = struct.Struct("!BI")
_INT32 = struct.Struct("!I")
_Q, _Z, _C, _E = b"QZCE"


# A reply layout the fast mode has seen: (headers, their values, ReadyForQuery count, ErrorResponse count, offset of
# the last ReadyForQuery's status). `headers` unpacks each message's type and length and skips the bodies, so
# one C call checks every header of a chunk; equal headers from the chunk's start mean the same message
# boundaries. Learnt per chunk length, for replies of at most _SHAPE_MESSAGES messages, at most _SHAPES kept.
_Shape = tuple[struct.Struct, tuple[int, ...], int, int, int]
_SHAPE_MESSAGES = 16
_SHAPES = 32

_Finish = Callable[["Decision | None", list[bytes]], None]
_OnError = Callable[[], None] | None
# Called when a message's answer is complete, with the SQLSTATE of the batch's error (None: it succeeded);
# returns True when it has re-sent the statement itself, so the answer (and its ReadyForQuery) is swallowed.
_OnDone = Callable[[str | None], bool] | None


@dataclass(slots=True)
class _Pending:
    kind: bytes
    relay: bool = True
    on_error: _OnError = None
    on_done: _OnDone = None
    hold: bool = False  # keep its answer back until the batch ends (see `_held`)
    notice: bytes = b""  # kind N: no message of the client's, a NoticeResponse of the proxy's due here (`_route`)


class PostgresSession:
    def __init__(
        self,
        client: Conn,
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
        offload: RelayOffload | None = None,
    ) -> None:
        self._client = client
        self._startup_raw = startup_raw
        self.database = params.get("database") or params.get("user", "")
        self._upstream = upstream
        self._metrics = metrics
        self._registry = registry
        self._interceptor = interceptor
        self._timeout = message_timeout_s
        self._connect_timeout = connect_timeout_s
        self._up = Conn()
        self._client_buf = FrameBuffer(max_length=max_message_bytes, allowed=wire.FRONTEND_TYPES)
        self._up_buf = FrameBuffer(max_length=None)
        self._pending: deque[_Pending] = deque()
        self._tracking = False  # see the module docstring: per-message bookkeeping only while the proxy edits
        self._syncs_out = 0  # fast mode: Query/Sync/FunctionCall sent but not yet answered by ReadyForQuery
        self._unsynced = False  # fast mode: extended-protocol messages sent since the last Sync
        self._scan = bytearray()  # fast mode: the unfinished tail of what upstream sent (headers only matter)
        self._skip = 0  # fast mode: bytes of a long message still to pass before the next header
        self._shapes: dict[int, _Shape] = {}  # fast mode: reply layouts by chunk length
        self._last_len = 0  # fast mode: the previous chunk's length (a layout is learnt when one repeats)
        # Prepared statements the interceptor decided on: their Binds get the arm's settings (and are timed).
        self._forced: dict[str, Decision] = {}
        # Bound portals of those: the decision, when Bind went out, its text-format parameters (for capture).
        self._portals: dict[str, tuple[Decision, float, list[str | None] | None]] = {}
        self._data_rows = 0  # DataRows seen in tracking mode: a measured statement's row count is a difference
        self._held: list[bytes] | None = None  # a guarded try's answer, until its batch ends
        self._held_bytes = 0
        self._batch_error: str | None = None  # SQLSTATE of the first error since the last ReadyForQuery
        self._helpers_ready = False
        self._backlog: list[Frame] | None = None  # client messages held while the optimizer works
        self._tasks: set[asyncio.Task[None]] = set()
        self._stall: asyncio.TimerHandle | None = None
        self._ended: asyncio.Future[BaseException | None] | None = None
        self._lean = True  # see `_update_lean`
        self._offload = offload
        self._offload_key: int | None = None  # set while the C relay has this session's sockets
        self._reclaimed: asyncio.Future[None] | None = None  # the session is ending: wait for its sockets
        self._relay_done = False  # closed or detached: never attached again (EOF would just bounce back)
        self.enabled = True
        self.status = "I"
        self.key: tuple[int, int] | None = None

    # -- lifecycle ------------------------------------------------------------

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        host, port = self._upstream
        try:
            await asyncio.wait_for(loop.create_connection(lambda: self._up, host, port), self._connect_timeout)
        except (OSError, TimeoutError) as exc:
            self._metrics.add(errors=1)
            await self._fatal(f"rlqopt proxy cannot reach upstream PostgreSQL at {host}:{port}: {exc}", "08006")
            return
        try:
            self._up.write(self._startup_raw)
            if not await self._authenticate():
                return
            self._ended = loop.create_future()
            self._client.peer, self._up.peer = self._up, self._client
            self._up.relay(self._on_upstream_data)
            self._update_lean()  # authentication may have left part of a message in the buffer
            self._client.relay(self._on_client_data)
            self._maybe_offload()
            assert self._client.closed is not None and self._up.closed is not None
            watched: list[asyncio.Future[Any]] = [self._client.closed, self._up.closed, self._ended]
            await asyncio.wait(watched, return_when=asyncio.FIRST_COMPLETED)
            failure = self._ended.result() if self._ended.done() else None
            if isinstance(failure, ProtocolViolation):
                self._metrics.add(errors=1)
                log.warning("closing session on %s: %s", self.database, failure)
                await self._fatal(str(failure), "08P01")
            elif failure is not None and not isinstance(failure, ConnectionError):
                self._metrics.add(errors=1)
                log.error("proxy session failed", exc_info=failure)
                await self._fatal(f"rlqopt proxy internal error: {type(failure).__name__}: {failure}", "XX000")
        finally:
            await self._reclaim()
            for task in self._tasks:
                task.cancel()
            if self._stall is not None:
                self._stall.cancel()
            try:
                await self._cancel_abandoned()
            finally:
                self._registry.drop(self.key)
                self._up.write(wire.message(b"X"))
                self._up.close()
                await self._up.wait_closed()

    async def _cancel_abandoned(self) -> None:
        """Cancel what the upstream is still working on when the session ends without the client's Terminate.

        PostgreSQL notices a closed client socket only when it next writes to it, so a statement
        whose client died (or was cut off by the proxy) would otherwise run to completion
        (a `pg_sleep`, a long report) while holding its locks. A Terminate is different: the
        server runs everything sent before it, as it would without the proxy. The counters are
        the fast mode's, the C relay's as handed back, or the tracking queue.
        """
        terminated = self._ended is not None and self._ended.done() and self._ended.result() is None
        owed = self._pending or self._syncs_out or self._unsynced
        if terminated or not owed or self.key is None or self._up.is_closed:
            return
        action = self._registry.lookup(*self.key)
        if action is None:
            return
        self._metrics.add(disconnect_cancels=1)
        log.info("a session on %s ended with a statement in flight: sent the backend its CancelRequest", self.database)
        try:
            await action()
        except (OSError, TimeoutError) as exc:
            log.warning("could not cancel the statement of a session on %s that ended: %s", self.database, exc)

    def _end(self, failure: BaseException | None = None) -> None:
        if self._ended is not None and not self._ended.done():
            self._ended.set_result(failure)

    async def _fatal(self, text: str, code: str) -> None:
        with contextlib.suppress(Exception):
            self._client.write(wire.error_response(text, code=code, severity="FATAL"))
            await asyncio.wait_for(self._client.drain(), 1.0)

    # -- authentication: relayed, never terminated here -------------------------

    async def _authenticate(self) -> bool:
        """Relay the upstream's authentication exchange until ReadyForQuery; False if it ended the session."""
        while True:
            data = await self._up.read_some(self._timeout)
            if not data:
                return False
            self._up_buf.feed(data)
            out: list[bytes] = []
            for frame in self._up_buf.frames():
                if frame.type == b"K":
                    pid, secret = int.from_bytes(frame.body[:4]), int.from_bytes(frame.body[4:8])
                    host, port = self._upstream
                    self.key = self._registry.register(upstream_cancel(host, port, pid, secret, self._connect_timeout))
                    out.append(wire.backend_key_data(*self.key))
                    continue
                out.append(frame.raw)
                if frame.type in (b"E", b"Z"):
                    self._client.write(b"".join(out))
                    self.status = frame.body[:1].decode() if frame.type == b"Z" else self.status
                    return frame.type == b"Z"
                if frame.type == b"R" and int.from_bytes(frame.body[:4]) not in (0, 12):
                    # Every request except Ok and SASLFinal expects exactly one answer from the client.
                    self._client.write(b"".join(out))
                    out.clear()
                    answer = await self._one_client_frame()
                    if answer is None:
                        return False
                    self._up.write(answer.raw)
            if out:
                self._client.write(b"".join(out))

    async def _one_client_frame(self) -> Frame | None:
        while True:
            frames = self._client_buf.frames()
            if frames:
                if frames[0].type != b"p" or len(frames) > 1:
                    raise ProtocolViolation(
                        f"expected a password message during authentication, got {frames[0].type!r}"
                    )
                return frames[0]
            try:
                data = await self._client.read_some(self._timeout)
            except TimeoutError:
                raise ProtocolViolation(f"no authentication answer from the client in {self._timeout:g}s") from None
            if not data:
                return None
            self._client_buf.feed(data)

    # -- client -> upstream -------------------------------------------------------

    def _on_client_data(self, data: bytes) -> None:
        """Bytes from the client. The hot path comes first: `data` is exactly one simple Query without
        ``select`` and a comma or ``join`` (which `is_candidate` needs and more), and without ``rlqopt``,
        so it cannot be a candidate or the session switch, and it goes upstream as is. `_relay.c`
        applies the same filter to the sessions it relays.

        Every check on it is one C-level operation on the received bytes (no framing, no list, no
        message object, no method call): the text is looked at as Latin-1, which cannot fail and
        maps every ASCII byte to itself, so the filter needs no UTF-8 decode. Anything else (a
        partial or several messages, a possible candidate, a held backlog, tracking mode) goes the
        general way.
        """
        try:
            if (
                self._lean
                and data[0] == _Q
                and data[-1] == 0
                and len(data) > 5
                and _INT32.unpack_from(data, 1)[0] + 1 == len(data)
            ):
                text = data.decode("latin-1").lower()
                if "rlqopt" not in text and ("select" not in text or ("," not in text and "join" not in text)):
                    self._metrics.queries += 1
                    self._syncs_out += 1  # fast-mode accounting, as `_expect(b"Q")` does outside tracking
                    if self._forced:
                        self._forced.pop("", None)  # a simple Query destroys the unnamed statement
                    self._up.transport.write(data)  # type: ignore[union-attr]
                    return
            buf = self._client_buf
            buf.feed(data)
            frames = buf.frames()
            self._watch_stall(buf.partial)
            if self._backlog is not None:
                self._backlog.extend(frames)
            else:
                self._process(frames)
            self._update_lean()
            self._maybe_offload()
        except Exception as exc:
            self._failed(exc)

    # -- the C relay (offload.py) ----------------------------------------------------------

    def _maybe_offload(self) -> None:
        """Hand both sockets to the C relay if nothing here needs Python: fast mode, nothing buffered or held,
        no rewritten prepared statement (its Binds need the helpers), and no server message half-scanned."""
        if self._offload is None or self._offload_key is not None or self._relay_done or not self._lean:
            return
        if self._forced or self._scan or self._skip:
            return
        if self._ended is None or self._ended.done() or self._reclaimed is not None:
            return
        client_fd, up_fd = self._client.handoff_fd(), self._up.handoff_fd()
        if client_fd is None or up_fd is None:
            return
        key = self._offload.attach(
            client_fd,
            up_fd,
            syncs_out=self._syncs_out,
            unsynced=self._unsynced,
            status=self.status,
            on_handback=self._on_handback,
        )
        if key is None:  # the relay thread has stopped
            self._relay_done = True
            return
        # The thread cannot hand the session back before this callback returns: the loop runs that.
        self._offload_key = key
        self._client.pause("c relay")
        self._up.pause("c relay")

    def _on_handback(self, back: Handback) -> None:
        """Continue in Python from where the C relay stopped, with its bytes and fast-mode state."""
        self._offload_key = None
        self._relay_done = back.reason in FINAL
        self._syncs_out, self._unsynced, self.status = back.syncs_out, back.unsynced, back.status
        self._scan, self._skip = bytearray(back.scan), back.skip
        if back.helpers_gone:
            self._helpers_ready = False
        self._up.write(back.to_upstream)  # the tails of whole messages: the server must get them whole
        if self._reclaimed is not None:  # the session is ending: nothing more is relayed to the client
            self._reclaimed.set_result(None)
            return
        self._client.write(back.to_client)
        self._client.resume("c relay")
        self._up.resume("c relay")
        log.debug("C relay handed a session on %s back (%s)", self.database, REASONS[back.reason])
        if back.client_bytes:
            self._on_client_data(back.client_bytes)
        else:
            self._maybe_offload()

    async def _reclaim(self) -> None:
        """Take the sockets back before closing them: the relay thread must never use a closed descriptor."""
        if self._offload_key is None or self._offload is None:
            return
        reclaimed = self._reclaimed = asyncio.get_running_loop().create_future()
        self._offload.detach(self._offload_key)
        try:
            await asyncio.wait_for(asyncio.shield(reclaimed), 5.0)
        except TimeoutError:  # only a relay thread that is gone can miss it; close the session anyway
            log.error("the C relay did not hand a session on %s back within 5 s", self.database)
        except asyncio.CancelledError:  # cancelled again: still get the sockets back before they are closed
            with contextlib.suppress(TimeoutError, asyncio.CancelledError):
                await asyncio.wait_for(asyncio.shield(reclaimed), 5.0)
            raise

    def _update_lean(self) -> None:
        """Whether the next client chunk may take the hot path: nothing buffered, held or tracked."""
        self._lean = self._backlog is None and not self._tracking and not self._client_buf.partial

    def _failed(self, exc: BaseException) -> None:
        """A relay callback raised. A write that raced the end of the connection is not a failure of its own."""
        if self._up.closing or self._client.closing:
            return
        self._end(exc)

    def _watch_stall(self, partial: bool) -> None:
        """A message left half-sent for longer than the timeout ends the session instead of holding it open."""
        if self._stall is not None:
            self._stall.cancel()
            self._stall = None
        if partial:
            message = f"incomplete message from client: nothing more arrived in {self._timeout:g}s"
            self._stall = asyncio.get_running_loop().call_later(
                self._timeout, lambda: self._end(ProtocolViolation(message))
            )

    def _flush(self, out: list[bytes]) -> None:
        if out:
            self._up.write(b"".join(out))
            out.clear()

    def _process(self, frames: list[Frame]) -> None:
        out: list[bytes] = []
        for i, frame in enumerate(frames):
            ask = self._query_or_parse(frame, out) if frame.type in (b"Q", b"P") else None
            if ask is not None:
                self._flush(out)
                self._backlog = frames[i + 1 :]
                self._client.pause("optimizer")
                task = asyncio.get_running_loop().create_task(self._rewrite_then_continue(*ask))
                self._tasks.add(task)
                task.add_done_callback(self._tasks.discard)
                return
            if frame.type not in (b"Q", b"P") and self._on_client(frame, out):
                self._flush(out)
                self._end()
                return
        self._flush(out)

    async def _rewrite_then_continue(self, sql: str, allow_params: bool, finish: _Finish) -> None:
        try:
            assert self._interceptor is not None
            # A simple Query outside a transaction block can be run again if a guarded try runs out of time.
            can_retry = not allow_params and self.status == "I"
            decision = await self._interceptor.decide(
                sql, database=self.database, allow_params=allow_params, can_retry=can_retry
            )
            out: list[bytes] = []
            finish(decision, out)
            self._flush(out)
            backlog, self._backlog = self._backlog or [], None
            self._process(backlog)
            if self._backlog is None:
                self._client.resume("optimizer")
            self._update_lean()
        except Exception as exc:
            self._end(exc)

    def _send(
        self, out: list[bytes], raw: bytes, kind: bytes | None, *, relay: bool = True, on_error: _OnError = None,
        on_done: _OnDone = None, hold: bool = False,
    ) -> None:  # fmt: skip
        out.append(raw)
        if kind is not None:
            self._expect(kind, relay, on_error, on_done, hold)

    def _expect(
        self, kind: bytes, relay: bool = True, on_error: _OnError = None, on_done: _OnDone = None, hold: bool = False
    ) -> None:
        """Account for one message the server will answer (kind: the client message type, b"Q" for a FunctionCall).

        Positional, with defaults: the hot path calls it once per query, without a kwargs dict.
        """
        if self._tracking:
            self._pending.append(_Pending(kind, relay, on_error, on_done, hold))
        elif kind in _SYNC_POINTS:
            self._syncs_out += 1
            self._unsynced = self._unsynced and kind != b"S"
        else:
            self._unsynced = True

    def _can_edit(self) -> bool:
        """Whether the proxy may send something other than the client's bytes, starting tracking if needed.

        Tracking starts only from a quiet point (every earlier message answered), so the queue
        never has to account for responses that were already on their way; a client that is
        mid-pipeline gets its statement forwarded unchanged instead (a counted fallback).
        """
        if self._tracking:
            return True
        if self._syncs_out or self._unsynced or self._scan or self._skip:
            return False
        self._tracking, self._lean = True, False
        return True

    def _wants(self, sql: str, *, allow_params: bool) -> bool:
        return (
            self._interceptor is not None
            and self.enabled
            and self.status != "E"
            and is_candidate(explain.explained(sql), allow_params=allow_params)
        )

    def _query_or_parse(self, frame: Frame, out: list[bytes]) -> tuple[str, bool, _Finish] | None:
        """Handle a Query or Parse; when the optimizer must be asked first, return (sql, allow_params, finish)."""
        if frame.type == b"Q":
            self._metrics.queries += 1
            self._forced.pop("", None)  # a simple Query destroys the unnamed statement
            try:
                sql = wire.query_text(frame.body)
            except ProtocolViolation:
                self._send(out, frame.raw, b"Q")  # let the server word the rejection
                return None
            if b"rlqopt" in frame.body.lower():  # GUC names ignore case
                self._note_switch(sql)
            if not self._wants(sql, allow_params=False):
                self._send(out, frame.raw, b"Q")
                return None
            return sql, False, functools.partial(self._finish_query, frame)
        try:
            msg = wire.parse_parse(frame.body)
        except ProtocolViolation:
            self._send(out, frame.raw, b"P")
            return None
        if b"rlqopt" in frame.body.lower():  # GUC names ignore case
            self._note_switch(msg.sql)
        if not self._wants(msg.sql, allow_params=True):
            self._finish_parse(frame, msg, None, out)
            return None
        return msg.sql, True, functools.partial(self._finish_parse, frame, msg)

    def _finish_query(self, frame: Frame, decision: Decision | None, out: list[bytes]) -> None:
        if decision is None or not self._editable():
            self._send(out, frame.raw, b"Q")
            return
        assert self._interceptor is not None
        self._interceptor.started(decision)
        self._notify(decision)
        if decision.untouched:
            self._send(out, frame.raw, b"Q", on_done=self._timer(decision))
        else:
            self._simple_as_extended(decision, frame, out)

    def _timer(
        self, decision: Decision, start: float | None = None, params: list[str | None] | None = None
    ) -> _OnDone:
        """Report the statement's latency (from `start`, default now), rows and parameters to the interceptor when
        its answer is complete; an error leaves it unmeasured."""
        began = time.monotonic() if start is None else start
        rows_before = self._data_rows

        def done(code: str | None) -> bool:
            if code is None and self._interceptor is not None:
                self._interceptor.finished(
                    decision, time.monotonic() - began, rows=self._data_rows - rows_before, params=params
                )
            return False

        return done

    def _notify(self, decision: Decision) -> None:
        """An EXPLAIN's notice, due to the client just before the answers to what is sent next (tracking mode)."""
        for notice in explain.notices(decision):
            self._pending.append(_Pending(b"N", notice=notice))

    def _editable(self) -> bool:
        if self._can_edit():
            return True
        self._metrics.fallback("client pipeline busy")
        log.warning("fallback: a rewrite arrived while the client's pipeline was busy; the original runs")
        return False

    def _finish_parse(self, frame: Frame, msg: wire.ParseMsg, decision: Decision | None, out: list[bytes]) -> None:
        previous = self._forced.get(msg.name)

        def revert() -> None:  # a failed Parse leaves the old statement (if any) in place
            if previous is None:
                self._forced.pop(msg.name, None)
            else:
                self._forced[msg.name] = previous

        if decision is None or not self._editable():
            self._forced.pop(msg.name, None)
            self._send(out, frame.raw, b"P", on_error=revert)
            return
        self._forced[msg.name] = decision
        self._notify(decision)
        sql = msg.sql if decision.untouched else decision.proposal.sql
        self._send(out, wire.parse(msg.name, sql, msg.param_oids), b"P", on_error=revert)

    def _on_client(self, frame: Frame, out: list[bytes]) -> bool:
        """Queue what to send upstream for one client message other than Query/Parse; True on Terminate."""
        kind = frame.type
        if kind == b"B":
            self._on_bind(frame, out)
        elif kind == b"E":
            self._metrics.queries += 1
            self._on_execute(frame, out)
        elif kind == b"C":
            with contextlib.suppress(ProtocolViolation):
                target, name = wire.parse_target(frame.body)
                if target == "S":
                    self._forced.pop(name, None)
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

    def _on_bind(self, frame: Frame, out: list[bytes]) -> None:
        try:
            portal, statement = wire.bind_names(frame.body)
        except ProtocolViolation:
            portal, statement = "", None
        decision = self._forced.get(statement) if statement is not None else None
        if decision is None or not self._editable():
            self._send(out, frame.raw, b"B")
            return
        assert self._interceptor is not None
        self._interceptor.started(decision)
        self._portals[portal] = (decision, time.monotonic(), _text_params(frame.body))
        if decision.untouched or decision.explain is not None:  # an EXPLAIN plans at its Execute: `_on_execute`
            self._send(out, frame.raw, b"B")
            return
        self._helper(_FORCE, out, _force_params(decision.proposal, None))
        self._send(out, frame.raw, b"B")  # PostgreSQL plans at Bind, under the arm's settings
        self._helper(_RESTORE, out)

    def _on_execute(self, frame: Frame, out: list[bytes]) -> None:
        """An Execute of a portal bound from a decided statement is timed from its Bind to its completion."""
        try:
            portal, _ = wire.parse_execute(frame.body)
        except ProtocolViolation:
            portal = None
        explained = self._portals.get(portal) if portal is not None else None
        if portal is not None and explained is not None and explained[0].explain is not None:
            # EXPLAIN is a utility statement: PostgreSQL plans the explained statement when it runs, not at Bind.
            del self._portals[portal]
            if not explained[0].untouched and self._editable():
                self._helper(_FORCE, out, _force_params(explained[0].proposal, None))
                self._send(out, frame.raw, b"E")
                self._helper(_RESTORE, out)
                return
        bound = self._portals.pop(portal, None) if portal is not None and self._tracking else None
        if bound is None:
            self._send(out, frame.raw, b"E")
            return
        decision, start, params = bound
        self._send(out, frame.raw, b"E", on_done=self._timer(decision, start, params))

    def _simple_as_extended(self, decision: Decision, frame: Frame, out: list[bytes]) -> None:
        """Run a simple Query as its decided arm: Parse/Bind/Describe/Execute/Sync on the unnamed statement.

        The client sees RowDescription, DataRows, CommandComplete and ReadyForQuery, the
        same messages a simple Query yields; Parse/BindComplete and the helpers are swallowed.
        The arm's settings hold until the statement has run, as SET LOCAL would for a statement.

        A guarded try (a time limit set) is held back until its batch ends: if it ran out of time, the
        client's own Query (`frame`) runs instead and the client sees only that; the arm is banned.
        """
        limit = decision.timeout_s
        hold = limit is not None
        self._helper(_FORCE, out, _force_params(decision.proposal, limit))
        self._send(out, wire.parse("", decision.proposal.sql), b"P", relay=False)
        self._send(out, wire.bind("", ""), b"B", relay=False)
        self._send(out, wire.describe("P", ""), b"D", hold=hold)
        self._send(out, wire.execute(""), b"E", hold=hold)
        self._helper(_RESTORE, out)
        measured = self._timer(decision)

        def done(code: str | None) -> bool:
            assert self._interceptor is not None and measured is not None
            if code is None:
                return measured(None)
            if code != "57014" or not hold or self._held is None:
                return False  # the client's own error, or an answer already passed on: the client sees it
            self._interceptor.finished(decision, None)
            native = replace(decision, proposal=Proposal(Arm("native"), decision.original, ()))
            self._up.write(frame.raw)
            self._expect(b"Q", True, None, self._timer(native))
            return True

        if hold:
            self._held, self._held_bytes = [], 0
        self._send(out, wire.SYNC, b"S", on_done=done)

    def _helper(self, name: str, out: list[bytes], params: tuple[str | None, ...] = ()) -> None:
        if not self._helpers_ready:
            self._helpers_ready = True

            def not_ready() -> None:
                self._helpers_ready = False

            for helper, sql in ((_FORCE, _FORCE_SQL), (_RESTORE, _RESTORE_SQL)):
                # Close first: a helper left over from before a DEALLOCATE we could not attribute is harmless.
                self._send(out, wire.close("S", helper), b"C", relay=False, on_error=not_ready)
                self._send(out, wire.parse(helper, sql), b"P", relay=False, on_error=not_ready)
        self._send(out, wire.bind(_PORTAL, name, params), b"B", relay=False)
        self._send(out, wire.execute(_PORTAL), b"E", relay=False)
        self._send(out, wire.close("P", _PORTAL), b"C", relay=False)

    # -- upstream -> client -------------------------------------------------------

    def _on_upstream_data(self, data: bytes) -> None:
        try:
            if not self._tracking:
                self._client.transport.write(data)  # type: ignore[union-attr]
                # A layout learnt for this length (see `_Shape`) replaces the walk with one unpack, at a
                # boundary and while no tags need watching (no rewritten statement, no helpers).
                shape = self._shapes.get(len(data))
                if shape is None or self._skip or self._scan or self._helpers_ready or self._forced:
                    self._scan_fast(data)
                elif shape[0].unpack_from(data) == shape[1]:  # the same headers, so the same messages
                    _, _, replies, errors, status_at = shape
                    if replies:
                        self.status = chr(data[status_at])
                        left = self._syncs_out - replies
                        self._syncs_out = left if left > 0 else 0
                    if errors:
                        self._metrics.server_errors += errors
                else:
                    self._scan_fast(data)
                self._maybe_offload()
                return
            self._up_buf.feed(data)
            out: list[bytes] = []
            for frame in self._up_buf.frames():
                self._route(frame, out)
            if out:
                self._client.write(b"".join(out))
            if not self._pending and not self._up_buf.partial:
                self._tracking, self._syncs_out, self._unsynced = False, 0, False
                self._update_lean()
                self._maybe_offload()
        except Exception as exc:
            self._failed(exc)

    def _scan_fast(self, data: bytes) -> None:
        """Fast mode: the bytes already went to the client; only note ReadyForQuery, errors and DEALLOCATEs.

        The usual chunk starts at a message boundary and ends with a complete message (a
        whole reply, e.g. RowDescription, DataRow, CommandComplete, ReadyForQuery); when its
        layout was not learnt already (see `_on_upstream_data`), it is walked here header by header, with
        two comparisons for each message that needs no note. A chunk that starts or ends
        inside a message goes on in `_scan_split`.
        """
        if self._skip or self._scan:
            self._scan_split(data)
            return
        n = len(data)
        watch_tags = self._helpers_ready or bool(self._forced)
        pos = 0
        while n - pos >= 5:
            kind, length = _HEADER.unpack_from(data, pos)
            end = pos + 1 + length
            if end > n:
                break
            if kind == _Z:
                self.status = chr(data[pos + 5])
                if self._syncs_out:
                    self._syncs_out -= 1
            elif kind == _E or (kind == _C and watch_tags):
                self._note(kind, data, pos)
            pos = end
        if pos < n:
            self._skip = pos  # `_scan_split` resumes at the first incomplete message
            self._scan_split(data)
        elif n == self._last_len and not watch_tags:
            self._learn_shape(data)
        self._last_len = n

    def _learn_shape(self, data: bytes) -> None:
        """Remember the layout of `data` (whole messages only), seen at this length twice in a row."""
        fmt = ["!"]
        expected: list[int] = []
        replies = errors = 0
        status_at = pos = 0
        while pos < len(data):
            kind, length = _HEADER.unpack_from(data, pos)
            fmt.append(f"BI{length - 4}x")
            expected += (kind, length)
            if kind == _Z:
                replies, status_at = replies + 1, pos + 5
            errors += kind == _E
            pos += 1 + length
            if len(expected) > 2 * _SHAPE_MESSAGES:
                return  # a long reply: walking it costs little next to its size
        if len(self._shapes) >= _SHAPES:
            self._shapes.clear()
        self._shapes[len(data)] = (struct.Struct("".join(fmt)), tuple(expected), replies, errors, status_at)

    def _note(self, kind: int, buf: bytes | bytearray, pos: int) -> None:
        """A CommandComplete (complete, at `pos`) or an ErrorResponse (its header at least) in fast mode."""
        if kind == _E:
            self._metrics.server_errors += 1
        elif (self._helpers_ready or self._forced) and buf.startswith((b"DEALLOCATE", b"DISCARD"), pos + 5):
            # Only a session that has had a statement rewritten has helpers or forced statements to forget.
            self._helpers_ready = False
            if buf.startswith((b"DEALLOCATE ALL\0", b"DISCARD ALL\0"), pos + 5):
                self._forced.clear()

    def _scan_split(self, data: bytes) -> None:
        """`_scan_fast` for a chunk that starts inside a message or ends inside one (headers may be cut anywhere)."""
        if self._skip >= len(data):
            self._skip -= len(data)
            return
        if self._scan:  # a header or a short message was split across reads: join it with what follows
            self._scan += memoryview(data)[self._skip :]
            buf: bytes | bytearray = self._scan
            start = 0
        else:  # scan the received bytes in place, without copying them
            buf, start = data, self._skip
        self._skip = 0
        pos, n = start, len(buf)
        while n - pos >= 5:
            kind, length = _HEADER.unpack_from(buf, pos)
            end = pos + 1 + length
            if kind == _Z:
                if end > n:
                    break
                self.status = chr(buf[pos + 5])
                if self._syncs_out:
                    self._syncs_out -= 1
            elif kind == _C:
                if end > n:
                    break
                self._note(kind, buf, pos)
            elif kind == _E:
                self._note(kind, buf, pos)
            if end > n:  # a long message (a big DataRow): pass over its body without buffering it
                self._skip = end - n
                pos = n
                break
            pos = end
        if buf is self._scan:
            del self._scan[:pos]
        elif pos < n:
            self._scan += memoryview(buf)[pos:]

    def _route(self, frame: Frame, out: list[bytes]) -> None:
        """Advance the pending queue past one server message; put what the client should see into `out`."""
        kind = frame.type
        if kind in _ASYNC:
            out.append(frame.raw)
            return
        pending = self._pending
        while pending and pending[0].kind == b"N":  # a notice of the proxy's own, due before this answer
            out.append(pending.popleft().notice)
        if kind == b"Z":
            self.status = frame.body[:1].decode()
            code, self._batch_error = self._batch_error, None
            relay = swallow = False
            while pending:
                entry = pending.popleft()
                swallow = bool(entry.on_done is not None and entry.on_done(code)) or swallow
                if entry.kind in (b"Q", b"S"):
                    relay = entry.relay
                    break
            else:
                relay = True
            held, self._held = self._held, None
            if swallow:  # the statement was sent again: this answer and its ReadyForQuery are not the client's
                return
            out.extend(held or ())
            if relay:
                out.append(frame.raw)
            return
        if kind == b"D":
            self._data_rows += 1
        if not pending:
            out.append(frame.raw)
            return
        head = pending[0]
        if kind == b"E":
            self._metrics.server_errors += 1
            if self._batch_error is None:
                self._batch_error = wire.error_fields(frame.body).get("C", "")
            if head.kind == b"Q":
                self._emit(frame.raw, head.hold, out)
                return
            # Extended protocol: the server now discards everything up to Sync.
            while pending and pending[0].kind != b"S":
                entry = pending.popleft()
                if entry.on_error is not None:
                    entry.on_error()
                if entry.on_done is not None:
                    entry.on_done(self._batch_error)
            # An error in a helper aborts the client's batch too, so the client must see it (after a held try: then).
            self._emit(frame.raw, self._held is not None, out)
            return
        if kind == b"C":
            tag = wire.command_tag(frame.body)
            if tag.startswith(("DEALLOCATE", "DISCARD")):
                self._helpers_ready = False
                if tag in ("DEALLOCATE ALL", "DISCARD ALL"):
                    self._forced.clear()
        ends = _ENDS.get(head.kind)
        if ends is not None and kind in ends:
            pending.popleft()
            if head.on_done is not None:
                head.on_done(None)
        if head.relay:
            self._emit(frame.raw, head.hold, out)

    def _emit(self, raw: bytes, hold: bool, out: list[bytes]) -> None:
        """Pass a message to the client now, or keep it with a guarded try's answer (until that grows too large)."""
        held = self._held
        if not hold or held is None:
            out.append(raw)
            return
        held.append(raw)
        self._held_bytes += len(raw)
        if self._held_bytes > _HELD_MAX:  # too large to hold: pass it on; the try can no longer be re-run
            out.extend(held)
            self._held = None


def _force_params(proposal: Proposal, limit_s: float | None) -> tuple[str | None, ...]:
    """The force helper's parameters: the arm's value for each of `_GUCS`, None (keep the session's) for the rest."""
    settings = dict(proposal.settings)
    if limit_s is not None:
        settings["statement_timeout"] = str(max(1, int(limit_s * 1000)))
    return tuple(settings.get(g) for g in _GUCS)


def _text_params(bind_body: bytes) -> list[str | None] | None:
    """A Bind's parameter values when they are all text (what capture can write back into the statement), else None."""
    try:
        msg = wire.parse_bind(bind_body)
        if any(f != 0 for f in msg.param_formats):
            return None
        return [None if v is None else v.decode() for v in msg.params]
    except (ProtocolViolation, UnicodeDecodeError):
        return None
