"""Quiet PostgreSQL sessions relayed by the C engine in `_relay.c`, off the event loop.

A session that needs no editing spends its life forwarding small messages, and every
Python callback on that path costs CPU the database needs on a small machine (a bare
uvloop relay already costs more per transaction than PgBouncer). So `PostgresSession`
hands such a session's two sockets to one C thread at a quiet point and gets it back,
with every byte the thread did not forward, at the first message that needs Python.
This module owns that thread and routes each hand-back to the session it belongs to.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

try:
    import rlqopt.server.proxy._relay as _relay  # (not `from ... import`: its error would blame a circular import)
except ImportError as exc:  # not built: no compiler at install time, or not Linux (setup.py)
    _relay = None  # type: ignore[assignment]
    UNAVAILABLE: str | None = f"the C relay extension is not built ({exc})"
else:
    UNAVAILABLE = None

if TYPE_CHECKING:
    from rlqopt.server.proxy._relay import Counters

REASONS = ("python", "partial", "closed", "detached")  # why the C relay handed a session back, by code
FINAL = frozenset(REASONS.index(r) for r in ("closed", "detached"))  # such a session is never attached again

log = logging.getLogger("rlqopt.proxy")


class Handback(NamedTuple):
    """A session returned by the C relay: its unforwarded bytes and the fast-mode state to continue from."""

    key: int
    reason: int  # an index into REASONS
    client_bytes: bytes  # from the first client message the relay left to Python
    to_upstream: bytes  # forwarded but not yet taken by the socket
    to_client: bytes
    scan: bytes  # `PostgresSession._scan`: the start of an incomplete server message
    skip: int  # `PostgresSession._skip`
    syncs_out: int
    unsynced: bool
    status: str
    helpers_gone: bool  # a DEALLOCATE or DISCARD went by


class RelayOffload:
    """The C relay thread of one proxy, and who gets each session back."""

    def __init__(self, max_message_bytes: int) -> None:
        if _relay is None:
            raise RuntimeError(UNAVAILABLE)
        self._engine = _relay.Engine(max_message_bytes)
        self._thread = threading.Thread(target=self._run, name="rlqopt-relay", daemon=True)
        self._owners: dict[int, Callable[[Handback], None]] = {}
        self._keys = itertools.count(1)  # one key per attach, so a late detach never hits a later attach
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._thread.start()
        loop.add_reader(self._engine.fileno(), self._collect)

    def _run(self) -> None:
        try:
            self._engine.run()
        except OSError:  # it handed every session back first; they carry on in Python
            log.exception("the C relay thread failed; sessions continue on the Python relay")

    def stop(self) -> None:
        """Stop the thread; sessions still attached are handed back first (normally there are none)."""
        if self._loop is None:
            return
        self._engine.stop()
        self._thread.join(5)
        self._collect()
        self._loop.remove_reader(self._engine.fileno())
        self._loop = None

    def attach(
        self,
        client_fd: int,
        upstream_fd: int,
        *,
        syncs_out: int,
        unsynced: bool,
        status: str,
        on_handback: Callable[[Handback], None],
    ) -> int | None:
        """A key for `detach`, or None when the thread has stopped (the session stays on the Python relay)."""
        key = next(self._keys)
        try:
            self._engine.attach(key, client_fd, upstream_fd, syncs_out, unsynced, status)
        except RuntimeError:
            return None
        self._owners[key] = on_handback
        return key

    def detach(self, key: int) -> None:
        self._engine.detach(key)

    def counters(self) -> Counters:
        return self._engine.counters()

    def _collect(self) -> None:
        for item in self._engine.collect():
            back = Handback(*item)
            try:
                self._owners.pop(back.key)(back)
            except Exception:  # one session's failure must not strand the others handed back with it
                log.exception("a session handed back by the C relay failed to resume")
