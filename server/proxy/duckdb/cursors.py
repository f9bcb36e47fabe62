"""SQL cursors on the embedded backend: DECLARE, FETCH, MOVE and CLOSE, which DuckDB does not have.

psycopg2's named cursors and psycopg 3's server-side cursors declare a cursor for a query
and fetch from it a page at a time. DECLARE runs the query at once and keeps its rows,
which is also PostgreSQL's snapshot rule (a cursor sees the data as of its DECLARE) and
what PostgreSQL itself does for a WITH HOLD cursor at commit; the rows are encoded only
when fetched, in the format the FETCH asks for. A cursor WITHOUT HOLD lives until its
transaction ends; one WITH HOLD survives a commit, not a rollback of the transaction that
declared it, as in PostgreSQL.

Positions follow PostgreSQL's: 0 is before the first row, `len(rows) + 1` after the last,
and a fetch leaves the cursor on the last row it returned.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from rlqopt.server.proxy.duckdb import results as duck_results
from rlqopt.server.proxy.duckdb.errors import SQLFailure
from rlqopt.server.proxy.duckdb.results import Description
from rlqopt.server.proxy.wire import Column

_NAME = r'(?P<name>"(?:[^"]|"")+"|[A-Za-z_][A-Za-z0-9_$]*)'
_DECLARE = re.compile(
    r"\s*DECLARE\s+" + _NAME + r"\s+(?P<options>(?:(?:BINARY|ASENSITIVE|INSENSITIVE|NO\s+SCROLL|SCROLL)\s+)*)"
    r"CURSOR\s+(?:(?P<hold>WITH|WITHOUT)\s+HOLD\s+)?FOR\s+(?P<query>.*?)[\s;]*",
    re.I | re.S,
)
_COUNT = r"[+-]?\d+"
_FETCH = re.compile(
    r"\s*(?P<verb>FETCH|MOVE)\s+(?:(?P<direction>NEXT|PRIOR|FIRST|LAST|ALL"
    rf"|ABSOLUTE\s+(?P<absolute>{_COUNT})|RELATIVE\s+(?P<relative>{_COUNT})|(?P<count>{_COUNT})"
    rf"|FORWARD(?:\s+(?P<forward>{_COUNT}|ALL))?|BACKWARD(?:\s+(?P<backward>{_COUNT}|ALL))?)\s+)?"
    r"(?:(?:FROM|IN)\s+)?" + _NAME + r"[\s;]*",
    re.I,
)
_CLOSE = re.compile(r"\s*CLOSE\s+(?:(?P<all>ALL)|" + _NAME + r")[\s;]*", re.I)


def _name(text: str) -> str:
    """An identifier as PostgreSQL reads it: quoted kept as written, unquoted folded to lower case."""
    return text[1:-1].replace('""', '"') if text.startswith('"') else text.lower()


@dataclass(frozen=True)
class Declare:
    name: str
    query: str
    binary: bool  # FETCH in a simple Query sends binary rows
    scroll: bool  # False only for NO SCROLL: backward moves are refused
    hold: bool
    kind: str = "DECLARE"


@dataclass(frozen=True)
class Fetch:
    name: str
    mode: str  # "forward", "backward", "absolute" or "relative"
    count: int | None  # None: ALL
    move: bool  # MOVE: positions the cursor and returns no rows
    kind: str = "FETCH"


@dataclass(frozen=True)
class Close:
    name: str | None  # None: ALL
    kind: str = "CLOSE"


Command = Declare | Fetch | Close


def _fetch(found: re.Match[str]) -> Fetch:
    name, move = _name(found.group("name")), found.group("verb").upper() == "MOVE"
    word = (found.group("direction") or "NEXT").split()[0].upper()
    fixed = {"NEXT": ("forward", 1), "PRIOR": ("backward", 1), "FIRST": ("absolute", 1), "LAST": ("absolute", -1),
             "ALL": ("forward", None)}  # fmt: skip
    if word in fixed:
        mode, count = fixed[word]
        return Fetch(name, mode, count, move)
    if word in ("ABSOLUTE", "RELATIVE"):
        return Fetch(name, word.lower(), int(found.group(word.lower())), move)
    if word in ("FORWARD", "BACKWARD"):
        given = found.group(word.lower())
        count = None if given is not None and given.upper() == "ALL" else int(given or 1)
        return Fetch(name, word.lower(), count, move)
    return Fetch(name, "forward", int(found.group("count")), move)


def parse(sql: str) -> Command | None:
    """The cursor command `sql` is, or None when it is none."""
    head = sql.lstrip()[:8].upper()
    if head.startswith("DECLARE"):
        found = _DECLARE.fullmatch(sql)
        if found is None:
            return None
        options = found.group("options").upper().split()
        no_scroll = "NO" in options
        hold = (found.group("hold") or "WITHOUT").upper() == "WITH"
        return Declare(_name(found.group("name")), found.group("query"), "BINARY" in options, not no_scroll, hold)
    if head.startswith(("FETCH", "MOVE")):
        found = _FETCH.fullmatch(sql)
        return _fetch(found) if found is not None else None
    if head.startswith("CLOSE"):
        found = _CLOSE.fullmatch(sql)
        if found is None:
            return None
        return Close(None if found.group("all") else _name(found.group("name")))
    return None


@dataclass
class Cursor:
    declared: Declare
    description: Description
    rows: list[tuple[Any, ...]]
    committed: bool  # a WITH HOLD cursor outlives its transaction only once that has committed
    position: int = 0

    def columns(self) -> list[Column]:
        """What a Describe of the cursor's portal reports: text columns, or binary for a BINARY cursor."""
        return duck_results.columns(self.description, (1,) if self.declared.binary else ())

    def _to(self, target: int) -> list[tuple[Any, ...]]:
        """Move to row `target` (clamped to the two ends) and return it, if it is a row."""
        if target < self.position and not self.declared.scroll:
            raise SQLFailure("cursor can only scan forward", "55000")
        total = len(self.rows)
        self.position = min(max(target, 0), total + 1)
        return [self.rows[self.position - 1]] if 1 <= self.position <= total else []

    def fetch(self, command: Fetch) -> list[tuple[Any, ...]]:
        """The rows a FETCH returns (MOVE: the rows it passes), leaving the cursor where PostgreSQL leaves it."""
        total, count = len(self.rows), command.count
        if command.mode == "absolute":
            assert count is not None
            return self._to(count if count >= 0 else total + 1 + count)
        if command.mode == "relative" or count == 0:  # a count of 0 fetches the current row again
            return self._to(self.position + (count or 0))
        forward = (command.mode == "forward") == (count is None or count > 0)
        steps = total + 1 if count is None else abs(count)
        if forward:
            rows = self.rows[self.position : self.position + steps]
            self.position = min(self.position + steps, total + 1)
            return rows
        if not self.declared.scroll:
            raise SQLFailure("cursor can only scan forward", "55000")
        start = max(self.position - steps, 1)
        rows = self.rows[start - 1 : max(self.position - 1, 0)][::-1]
        self.position = max(self.position - steps, 0)
        return rows


@dataclass
class Cursors:
    """One session's open cursors, by name."""

    open: dict[str, Cursor] = field(default_factory=dict)

    def check(self, command: Declare, in_block: bool) -> None:
        """Refuse a DECLARE before its query runs: a name in use, or WITHOUT HOLD outside a transaction."""
        if command.name in self.open:
            raise SQLFailure(f'cursor "{command.name}" already exists', "42P03")
        if not command.hold and not in_block:
            raise SQLFailure("DECLARE CURSOR can only be used in transaction blocks", "25P01")

    def declare(self, command: Declare, description: Description, rows: list[tuple[Any, ...]], in_block: bool) -> None:
        self.check(command, in_block)
        self.open[command.name] = Cursor(command, description, rows, committed=not in_block)

    def get(self, name: str) -> Cursor:
        cursor = self.open.get(name)
        if cursor is None:
            raise SQLFailure(f'cursor "{name}" does not exist', "34000")
        return cursor

    def close(self, command: Close) -> str:
        if command.name is None:
            self.open.clear()
            return "CLOSE CURSOR ALL"
        self.get(command.name)
        del self.open[command.name]
        return "CLOSE CURSOR"

    def transaction_ended(self, committed: bool) -> None:
        """Drop the cursors PostgreSQL drops when a transaction ends: WITHOUT HOLD, and uncommitted WITH HOLD."""
        for name, cursor in list(self.open.items()):
            if cursor.declared.hold and (committed or cursor.committed):
                cursor.committed = True
            else:
                del self.open[name]
