"""EXPLAIN through the proxy: the plan of what the proxy would run, and a notice saying what that is.

A client's EXPLAIN of a multi-join would otherwise show the engine's plan of the client's own text,
while the proxy runs a rewrite under an arm's settings: the plan shown would not be the plan that runs.
So the interceptor treats ``EXPLAIN [options] <statement>`` as the statement itself: the same planning
(and cache), the same arms, and the arm the guard serves now (`Guard.choose(preview=True)`: an EXPLAIN
is not an execution, so it is not counted, does not explore, and is not measured, not even with ANALYZE,
whose instrumented run and unsent rows are not the statement's latency). The session then runs the
client's EXPLAIN prefix on that arm's text, the way it runs the statement: on PostgreSQL with the arm's
settings set by the same helpers (around a prepared EXPLAIN's Execute rather than its Bind: PostgreSQL plans
an EXPLAIN's statement when the EXPLAIN runs), on DuckDB with the forced order's optimizers off under the
exclusive lock.

The client hears of it in a NoticeResponse (NOTICE, SQLSTATE 00000) ahead of the plan: which arm, its
join order and settings, or that the guard serves the native plan and the text ran as written. An
EXPLAIN with nothing to reorder (not a multi-join, too few relations, a planning fallback) is relayed
as it came, without a notice, so it reads exactly as on the engine itself.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rlqopt.optimizer.arms.hints import DUCKDB_FORCED_OPTIMIZERS, FORCED_ORDER, Proposal
from rlqopt.server.proxy import wire

if TYPE_CHECKING:
    from rlqopt.server.proxy.planning.interceptor import Decision

# PostgreSQL's EXPLAIN: an option list in parentheses (no nested ones: option values are words, numbers or
# quoted strings), or the older ANALYZE / VERBOSE keywords; what follows is the explained statement.
_EXPLAIN = re.compile(r"^\s*EXPLAIN\b(?:\s*\([^()]*\)|(?:\s+(?:ANALYZE|ANALYSE|VERBOSE)\b)*)\s*", re.I)


@dataclass(frozen=True)
class Explain:
    prefix: str  # the client's own "EXPLAIN (ANALYZE, FORMAT JSON) ", as written
    statement: str  # what it explains


@dataclass(frozen=True)
class Note:
    """What an EXPLAIN's notice tells the client."""

    message: str
    detail: str = ""


def split(sql: str) -> Explain | None:
    """`sql` as an EXPLAIN prefix and its statement; None when it is no EXPLAIN."""
    found = _EXPLAIN.match(sql)
    if found is None:
        return None
    return Explain(sql[: found.end()], sql[found.end() :])


def explained(sql: str) -> str:
    """The statement an EXPLAIN explains, or `sql` itself: what decides whether the proxy plans it."""
    found = _EXPLAIN.match(sql)
    return sql if found is None else sql[found.end() :]


def note(proposal: Proposal, *, dialect: str, join_order: str, reason: str) -> Note:
    """The notice for an EXPLAIN shown as `proposal` runs (`reason`: why the guard serves it, if it decided)."""
    why = f" (guard: {reason})" if reason else ""
    if proposal.arm.is_native:
        return Note(f"rlqopt did not rewrite the explained statement: it runs as written, natively{why}")
    parts = []
    if proposal.arm.order == "learned":
        forced = dict(FORCED_ORDER.get(dialect, ()))
        how = (
            "kept by " + ", ".join(f"{k}={v}" for k, v in forced.items())
            if forced
            else f"kept by DuckDB's disabled_optimizers={','.join(DUCKDB_FORCED_OPTIMIZERS)}"
        )
        parts.append(f"join order {join_order or 'as rewritten'}, {how}")
    else:
        parts.append("the engine's own join order")
    hints = [(k, v) for k, v in proposal.settings if (k, v) not in FORCED_ORDER.get(dialect, ())]
    if hints:
        parts.append("with " + ", ".join(f"{k}={v}" for k, v in hints))
    return Note(
        f"rlqopt rewrote the explained statement: the plan shown is that of arm {proposal.label}{why}",
        "; ".join(parts),
    )


def notices(decision: Decision | None) -> list[bytes]:
    """The NoticeResponse an EXPLAIN's decision sends the client, or none (no decision, or no EXPLAIN)."""
    if decision is None or decision.explain is None:
        return []
    return [wire.notice_response(decision.explain.message, detail=decision.explain.detail)]
