"""How a DuckDB statement is stopped, and the `statement_timeout` the proxy keeps for it.

Apart from the session because stopping a statement in the worker thread has its own rules
(the interrupt must land while the client's query runs, see `Statement`), and DuckDB has no
``statement_timeout``: the proxy parses, shows and enforces PostgreSQL's setting itself.
"""

from __future__ import annotations

import contextlib
import re
import threading
from collections.abc import Iterator

import duckdb

from rlqopt.server.proxy.duckdb.errors import SQLFailure
from rlqopt.server.proxy.duckdb.types import TEXT
from rlqopt.server.proxy.wire import Column

# PostgreSQL's `statement_timeout`, kept by the proxy: SET [SESSION] ... =/TO value|DEFAULT, RESET, SHOW.
TIMEOUT_COMMAND = re.compile(
    r"^\s*(?:SET\s+(?:SESSION\s+)?statement_timeout\s*(?:=|\bTO\b)\s*(?P<value>'(?:[^']|'')*'|[^\s;']+)"
    r"|(?P<verb>RESET|SHOW)\s+statement_timeout)\s*;?\s*$",
    re.I,
)
_TIME_VALUE = re.compile(r"\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([a-zA-Z]*)\s*")
_MS_PER_UNIT = {"us": 0.001, "ms": 1, "s": 1000, "min": 60_000, "h": 3_600_000, "d": 86_400_000}
_TIMEOUT_MAX_MS = 2**31 - 1
TIMEOUT_COLUMN = Column("statement_timeout", TEXT)
# Why a statement was interrupted, worded as PostgreSQL words it (the last one no client reads).
_STOPPED = {
    "timeout": "canceling statement due to statement timeout",
    "guard": "canceling a guarded try that ran out of time",  # never reaches a client: the native plan runs
    "cancel": "canceling statement due to user request",
    "closed": "canceling statement because its session ended",
}
INTERRUPT_AGAIN_S = 0.1


class GuardTimeout(Exception):
    """A guarded try ran past the guard's limit and was interrupted: the native plan runs instead."""


def timeout_ms(value: str) -> int:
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


def show_ms(ms: int) -> str:
    """How PostgreSQL's SHOW prints a value in milliseconds: in the largest unit that divides it."""
    if ms == 0:
        return "0"
    for unit in ("d", "h", "min", "s"):
        if ms % _MS_PER_UNIT[unit] == 0:
            return f"{ms // int(_MS_PER_UNIT[unit])}{unit}"
    return f"{ms}ms"


class Statement:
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
