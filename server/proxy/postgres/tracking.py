"""Tracking mode's queue: one entry per message the server answers, so the answers to the proxy's own
messages can be swallowed and a guarded try's answer held back.

Apart from the interception that fills it because this is where the v3 protocol's ordering is
kept (what ends each answer, what an error skips up to Sync); the interception only says what
it sends and what to do when each answer is done.
"""

from __future__ import annotations

from rlqopt.server.proxy import wire
from rlqopt.server.proxy.postgres.state import OnDone, OnError, Pending, SessionState
from rlqopt.server.proxy.wire import Frame

_HELD_MAX = 8 * 1024 * 1024  # a guarded try's answer held back (to re-run it natively if it runs out of time)
# Responses that end the server's answer to each kind of client message.
_ENDS = {b"P": b"1", b"B": b"2", b"C": b"3", b"D": b"Tn", b"E": b"CIs"}
_ASYNC = b"NSA"  # NoticeResponse, ParameterStatus, NotificationResponse: may arrive at any time
_SYNC_POINTS = (b"Q", b"S")  # client messages answered by ReadyForQuery (a FunctionCall is queued as b"Q")


class PendingQueue(SessionState):
    def _send(
        self, out: list[bytes], raw: bytes, kind: bytes | None, *, relay: bool = True, on_error: OnError = None,
        on_done: OnDone = None, hold: bool = False,
    ) -> None:  # fmt: skip
        out.append(raw)
        if kind is not None:
            self._expect(kind, relay, on_error, on_done, hold)

    def _expect(
        self, kind: bytes, relay: bool = True, on_error: OnError = None, on_done: OnDone = None, hold: bool = False
    ) -> None:
        """Account for one message the server will answer (kind: the client message type, b"Q" for a FunctionCall).

        Positional, with defaults: the hot path calls it once per query, without a kwargs dict.
        """
        if self._tracking:
            self._pending.append(Pending(kind, relay, on_error, on_done, hold))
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
