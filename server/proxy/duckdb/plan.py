"""What one statement is planned into, and which configuration a client may change: data, no DuckDB calls.

Apart from the session and the backend because both speak in these terms (the backend runs a
`Plan` and returns a `Result`; the session plans, prepares and binds them), and keeping them
free of I/O lets either side be read without the other.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rlqopt.server.proxy.duckdb import cursors as duck_cursors
from rlqopt.server.proxy.duckdb import savepoints as duck_savepoints
from rlqopt.server.proxy.duckdb.copy_command import CopyCommand
from rlqopt.server.proxy.duckdb.errors import SQLFailure
from rlqopt.server.proxy.duckdb.results import ResultEncoder
from rlqopt.server.proxy.planning.interceptor import Decision
from rlqopt.server.proxy.wire import Column

ROWS = frozenset({"SELECT", "EXPLAIN", "PRAGMA", "CALL", "RELATION", "LOGICAL_PLAN"})
# The configuration a client may change. Most of DuckDB's settings (threads, memory_limit, disabled_optimizers,
# ieee_floating_point_ops ...) hold for every session and for the proxy's own forced join orders, and some print
# on the proxy's own stdout (profiling), so a client's SET of a DuckDB setting other than these session ones is
# refused, as PostgreSQL refuses a superuser-only setting; a name DuckDB does not know goes on for DuckDB to
# refuse. Of the PRAGMAs (which set settings too) only the read-only ones run.
_SESSION_SETTINGS = frozenset({"search_path", "schema", "timezone"})
_SETTING = re.compile(
    r"^\s*(?:(?:SET|RESET)\s+(?:(?P<scope>SESSION|LOCAL|GLOBAL)\s+)?(?P<variable>VARIABLE\s+)?|PRAGMA\s+)"
    r'"?(?P<name>[A-Za-z_][A-Za-z0-9_]*)"?\s*(?:=|\bTO\b|\(|;|$)',
    re.I,
)
_READ_PRAGMAS = frozenset({
    "table_info", "show", "show_tables", "show_tables_expanded", "show_databases", "database_list",
    "database_size", "storage_info", "version", "platform", "functions", "collations", "metadata_info",
    "user_agent",
})  # fmt: skip


@dataclass
class Result:
    columns: list[Column] | None  # None: the statement returns no rows (NoData)
    rows: list[bytes]  # encoded DataRow messages
    tag: str
    seconds: float = 0.0  # how long DuckDB ran it (the backend's lock held: no wait for other sessions)


@dataclass(frozen=True)
class Local:
    """A session command the proxy answers itself (DuckDB would reject it), applied when it is executed."""

    run: Callable[[], Result]
    columns: list[Column] | None = None  # what Describe reports before it runs


@dataclass(frozen=True)
class Plan:
    """How to run one statement: in DuckDB, or answered by the proxy itself (`local`)."""

    sql: str
    kind: str
    forced: bool = False
    local: Local | None = None
    decision: Decision | None = None  # the interceptor's: timed, reported, and re-run natively past its limit
    copy: CopyCommand | None = None  # COPY FROM STDIN / TO STDOUT, served by the session over the wire
    cursor: duck_cursors.Command | None = None  # DECLARE/FETCH/MOVE/CLOSE, served by the session
    param_oids: tuple[int, ...] = ()  # the parameters' types, where the proxy's own statement fixes them


@dataclass
class Portal:
    plan: Plan
    params: list[Any]
    encode: ResultEncoder
    result: Result | None = None
    sent: int = 0  # rows sent so far, by Executes with a row limit


@dataclass
class Prepared:
    plan: Plan
    param_oids: tuple[int, ...]
    inferred: tuple[int, ...] | None = None  # every parameter's type, as DuckDB's plan gives it (`params`)


@dataclass
class SessionState:
    statements: dict[str, Prepared] = field(default_factory=dict)
    sql_prepared: dict[str, str] = field(default_factory=dict)  # PREPARE's names: the kind of statement each holds
    portals: dict[str, Portal] = field(default_factory=dict)
    status: str = "I"
    skipping: bool = False  # after an error in the extended protocol, until Sync
    enabled: bool = True
    statement_timeout_ms: int = 0  # per session and not transactional (DuckDB has no SET LOCAL)
    implicit: bool = False  # inside the transaction the proxy opened for one simple Query (status stays I)
    cursors: duck_cursors.Cursors = field(default_factory=duck_cursors.Cursors)
    savepoints: duck_savepoints.Savepoints = field(default_factory=duck_savepoints.Savepoints)
    executed: int = 0  # statements run or failed, savepoint commands aside: what a ROLLBACK TO would have to undo


def configuration_refused(sql: str, kind: str, duckdb_settings: frozenset[str]) -> SQLFailure | None:
    """Why a client's SET/RESET/PRAGMA may not run (see `_SETTING`); None when it only touches its own session.

    A statement whose setting the pattern cannot read is refused: what is not understood is not allowed.
    """
    if kind not in ("SET", "PRAGMA"):
        return None
    found = _SETTING.match(sql)
    name = found.group("name").lower() if found else "?"
    if found is None:
        allowed = False
    elif kind == "PRAGMA":
        allowed = name in _READ_PRAGMAS
    elif (found.group("scope") or "").upper() == "GLOBAL":
        allowed = False
    else:
        allowed = found.group("variable") is not None or name in _SESSION_SETTINGS or name not in duckdb_settings
    return None if allowed else SQLFailure(f'permission denied to set parameter "{name}"', "42501")
