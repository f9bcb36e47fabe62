"""Fast mode's reading of the server's replies: the bytes already went to the client, and only
ReadyForQuery, errors and DEALLOCATE/DISCARD tags are noted.

Apart from the rest of the session because it is the relay's hottest code, measured on its own
(`tests/test_proxy_wire.py`, `tests/test_proxy_c_relay.py` hold it against `_relay.c`, which does
the same walk): it touches only headers and the few counters below, never the pending queue.
"""

from __future__ import annotations

import struct

from rlqopt.server.proxy.postgres.state import SessionState

_HEADER = struct.Struct("!BI")
# The fast path compares message types as ints: indexing bytes gives an int without a new object.
_Z, _C, _E = b"ZCE"

# `Shape`'s headers unpack each message's type and length and skip the bodies, so one C call checks every
# header of a chunk; equal headers from the chunk's start mean the same message boundaries. Learnt per chunk
# length, for replies of at most _SHAPE_MESSAGES messages, at most _SHAPES kept.
_SHAPE_MESSAGES = 16
_SHAPES = 32


class ReplyScanner(SessionState):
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
