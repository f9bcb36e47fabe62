"""One client session relayed to its own upstream PostgreSQL connection: its lifecycle and I/O loop.

The relay forwards the client's bytes untouched except where it intercepts a SELECT.

Two modes. In fast mode (the usual one) bytes are forwarded as they arrive and only
ReadyForQuery, errors and DEALLOCATE/DISCARD tags are noted. When the proxy must send
something of its own, it switches to tracking mode, from a quiet point (every earlier
message answered): it keeps a queue with one entry per message the server answers
(`state.Pending`), popping entries as their last response arrives, exactly as the v3
protocol orders them (after an error in the extended protocol the server skips
everything up to Sync, and so does the queue), so that the answers to its own messages
can be swallowed. Once the queue is empty again it returns to fast mode.

The parts are modules by what they hold: fast mode's reply scanning in `reply_scan`, tracking
mode's queue in `tracking`, the rewriting of decided statements (forcing the join order) in
`intercept`; what stays here is the session's lifecycle, authentication, the client's hot path,
the hand-off to the C relay and the loop that feeds the parts.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import struct
from collections import deque
from typing import Any

from rlqopt.server.proxy import wire
from rlqopt.server.proxy.cancel import CancelRegistry, upstream_cancel
from rlqopt.server.proxy.conn import Conn
from rlqopt.server.proxy.metrics import ProxyMetrics
from rlqopt.server.proxy.offload import FINAL, REASONS, Handback, RelayOffload
from rlqopt.server.proxy.planning.interceptor import Interceptor
from rlqopt.server.proxy.postgres.intercept import Finish, Interception
from rlqopt.server.proxy.postgres.reply_scan import ReplyScanner
from rlqopt.server.proxy.wire import Frame, FrameBuffer, ProtocolViolation

log = logging.getLogger("rlqopt.proxy")

_INT32 = struct.Struct("!I")
# The fast path compares message types as ints: indexing bytes gives an int without a new object.
_Q = b"Q"[0]
# Client chunks a session stays on the Python relay after a statement the optimizer decided. Each decided statement
# needs Python (it is handed back from the C thread, then tracked to its end to time it), so a session that sends
# them one after another would otherwise move to the C thread and back for every statement: two thread hand-offs
# and their system calls, more CPU than relaying the few messages in between in Python.
PYTHON_STAY = 16


class PostgresSession(Interception, ReplyScanner):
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
        self._pending = deque()
        self._tracking = False  # see the module docstring: per-message bookkeeping only while the proxy edits
        self._syncs_out = 0  # fast mode: Query/Sync/FunctionCall sent but not yet answered by ReadyForQuery
        self._unsynced = False  # fast mode: extended-protocol messages sent since the last Sync
        self._scan = bytearray()  # fast mode: the unfinished tail of what upstream sent (headers only matter)
        self._skip = 0  # fast mode: bytes of a long message still to pass before the next header
        self._shapes = {}  # fast mode: reply layouts by chunk length
        self._last_len = 0  # fast mode: the previous chunk's length (a layout is learnt when one repeats)
        # Prepared statements the interceptor decided on: their Binds get the arm's settings (and are timed).
        self._forced = {}
        # Bound portals of those: the decision, when Bind went out, its text-format parameters (for capture).
        self._portals = {}
        self._data_rows = 0  # DataRows seen in tracking mode: a measured statement's row count is a difference
        self._held = None  # a guarded try's answer, until its batch ends
        self._held_bytes = 0
        self._batch_error = None  # SQLSTATE of the first error since the last ReadyForQuery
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
        self._python_for = 0  # client chunks left before the C relay may take the session again (`PYTHON_STAY`)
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
            if self._python_for:
                self._python_for -= 1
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
        no rewritten prepared statement (its Binds need the helpers), no server message half-scanned, and no
        statement decided in the last `PYTHON_STAY` client chunks."""
        if self._offload is None or self._offload_key is not None or self._relay_done or not self._lean:
            return
        if self._python_for:  # it decided a statement lately: the next one is likely to need Python too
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

    async def _rewrite_then_continue(self, sql: str, allow_params: bool, finish: Finish) -> None:
        try:
            assert self._interceptor is not None
            # A simple Query outside a transaction block can be run again if a guarded try runs out of time.
            can_retry = not allow_params and self.status == "I"
            decision = await self._interceptor.decide(
                sql, database=self.database, allow_params=allow_params, can_retry=can_retry
            )
            if decision is not None:
                self._python_for = PYTHON_STAY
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

    # -- upstream -> client -------------------------------------------------------

    def _on_upstream_data(self, data: bytes) -> None:
        try:
            if not self._tracking:
                self._client.transport.write(data)  # type: ignore[union-attr]
                # A layout learnt for this length (see `state.Shape`) replaces the walk with one unpack, at a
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
