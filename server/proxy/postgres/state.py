"""The state that the parts of a relayed PostgreSQL session share, declared once.

`PostgresSession` is one object made of parts split by what they hold (`reply_scan`, `tracking`,
`intercept`, and the I/O loop in `session`), as mixins rather than objects of their own: the fast
path reads and writes these attributes on every chunk, and a second object would add a lookup to each
access there. Declaring them here lets each part be type-checked alone; `PostgresSession.__init__` sets them.
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from rlqopt.server.proxy.conn import Conn
from rlqopt.server.proxy.metrics import ProxyMetrics
from rlqopt.server.proxy.planning.interceptor import Decision, Interceptor

# A reply layout the fast mode has seen (see `reply_scan`): (headers, their values, ReadyForQuery count,
# ErrorResponse count, offset of the last ReadyForQuery's status).
Shape = tuple[struct.Struct, tuple[int, ...], int, int, int]
OnError = Callable[[], None] | None
# Called when a message's answer is complete, with the SQLSTATE of the batch's error (None: it succeeded);
# returns True when it has re-sent the statement itself, so the answer (and its ReadyForQuery) is swallowed.
OnDone = Callable[[str | None], bool] | None


@dataclass(slots=True)
class Pending:
    kind: bytes
    relay: bool = True
    on_error: OnError = None
    on_done: OnDone = None
    hold: bool = False  # keep its answer back until the batch ends (see `_held`)
    notice: bytes = b""  # kind N: no message of the client's, a NoticeResponse of the proxy's due here (`_route`)


class SessionState:
    database: str
    status: str
    enabled: bool
    _metrics: ProxyMetrics
    _interceptor: Interceptor | None
    _up: Conn
    _pending: deque[Pending]
    _tracking: bool  # see `session`: per-message bookkeeping only while the proxy edits
    _lean: bool
    _syncs_out: int
    _unsynced: bool
    _scan: bytearray
    _skip: int
    _shapes: dict[int, Shape]
    _last_len: int
    _forced: dict[str, Decision]
    _portals: dict[str, tuple[Decision, float, list[str | None] | None]]
    _data_rows: int
    _held: list[bytes] | None
    _held_bytes: int
    _batch_error: str | None
    _helpers_ready: bool
