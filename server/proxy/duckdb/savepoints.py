"""SAVEPOINT, RELEASE and ROLLBACK TO on DuckDB, which has no savepoints: emulated only where that is honest.

Drivers open savepoints whether or not anything is ever rolled back to them (psycopg 3's
`conn.transaction()` inside a transaction, which SQLAlchemy's psycopg dialect uses at connect
to look up `hstore`), so refusing SAVEPOINT would refuse those clients outright. A savepoint
is kept per session as a name on a stack with the number of statements the session had run
when it was set. RELEASE only pops names. ROLLBACK TO can undo nothing, so it succeeds only
when no statement has run since that savepoint (then there is nothing to undo and it is a
no-op, as in PostgreSQL); otherwise it is refused with `0A000` and the transaction is aborted,
so no client goes on believing work was undone that was not.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from rlqopt.server.proxy.duckdb.errors import SQLFailure

_NAME = r'(?P<name>"(?:[^"]|"")+"|[A-Za-z_][A-Za-z0-9_$]*)'
_COMMAND = re.compile(
    r"^\s*(?:(?P<savepoint>SAVEPOINT)|(?P<release>RELEASE)(?:\s+SAVEPOINT)?"
    r"|(?P<rollback>ROLLBACK|ABORT)(?:\s+(?:WORK|TRANSACTION))?\s+TO(?:\s+SAVEPOINT)?)\s+" + _NAME + r"\s*;?\s*$",
    re.I,
)
_SPELLED = {"SAVEPOINT": "SAVEPOINT", "RELEASE": "RELEASE SAVEPOINT", "ROLLBACK": "ROLLBACK TO SAVEPOINT"}


@dataclass(frozen=True)
class Command:
    verb: str  # SAVEPOINT, RELEASE or ROLLBACK (the command tag PostgreSQL sends)
    name: str  # as PostgreSQL folds it: a quoted name as written, an unquoted one lower-cased


def parse(sql: str) -> Command | None:
    """`sql` as a savepoint command; None when it is none."""
    found = _COMMAND.match(sql)
    if found is None:
        return None
    raw = found.group("name")
    name = raw[1:-1].replace('""', '"') if raw.startswith('"') else raw.lower()
    verb = "SAVEPOINT" if found.group("savepoint") else "RELEASE" if found.group("release") else "ROLLBACK"
    return Command(verb, name)


@dataclass
class Savepoints:
    """One session's savepoints, innermost last: each name with the statement count when it was set."""

    stack: list[tuple[str, int]] = field(default_factory=list)

    def apply(self, command: Command, *, in_block: bool, executed: int) -> None:
        """Carry out `command`, `executed` being how many statements the session has run; SQLFailure when refused."""
        if not in_block:
            raise SQLFailure(f"{_SPELLED[command.verb]} can only be used in transaction blocks", "25P01")
        if command.verb == "SAVEPOINT":
            self.stack.append((command.name, executed))
            return
        at = self._find(command.name)
        if command.verb == "RELEASE":
            del self.stack[at:]
            return
        if self.stack[at][1] != executed:
            raise SQLFailure(
                f'ROLLBACK TO SAVEPOINT "{command.name}" cannot undo the statements run since it: '
                "the embedded DuckDB backend has no savepoints (the transaction is aborted)",
                "0A000",
            )
        del self.stack[at + 1 :]  # ROLLBACK TO keeps the savepoint itself, as in PostgreSQL

    def _find(self, name: str) -> int:
        for at in range(len(self.stack) - 1, -1, -1):
            if self.stack[at][0] == name:
                return at
        raise SQLFailure(f'savepoint "{name}" does not exist', "3B001")

    def clear(self) -> None:
        self.stack.clear()
