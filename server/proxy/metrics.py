"""Counters the proxy keeps, in one small object the HTTP service can read.

Only the proxy's event-loop thread changes the counters, so the per-query hot path
increments them without a lock; `snapshot` (called from any thread, e.g. the HTTP
service) copies them under a lock so the reason table is never read mid-update.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rlqopt.server.proxy._relay import Counters
    from rlqopt.server.proxy.guard.policy import TemplateReport


@dataclass
class ProxyMetrics:
    queries: int = 0
    rewritten: int = 0
    fallbacks: int = 0
    errors: int = 0
    server_errors: int = 0
    sessions_opened: int = 0
    sessions_active: int = 0
    cancels: int = 0
    # Statements cancelled (PostgreSQL) or interrupted (DuckDB) because their session ended mid-statement.
    disconnect_cancels: int = 0
    planning_s_total: float = 0.0
    # The serving guard: executions it spent exploring, and variants that ran out of time (then ran natively).
    guard_explorations: int = 0
    guard_timeouts: int = 0
    # Executions of a measured template that ran native (measured) because their plan was not ready in time.
    guard_plans_not_ready: int = 0
    fallback_reasons: Counter[str] = field(default_factory=Counter)
    # Live counters of the C relay (`RelayOffload.counters`): its queries and server errors are added in.
    relay: Callable[[], Counters] | None = field(default=None, repr=False, compare=False)
    # The guard's per-template latencies (`Guard.report`), read on a scrape.
    guard: Callable[[], dict[str, TemplateReport]] | None = field(default=None, repr=False, compare=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def add(self, **deltas: float) -> None:
        for name, delta in deltas.items():
            setattr(self, name, getattr(self, name) + delta)

    def fallback(self, reason: str) -> None:
        with self._lock:
            self.fallbacks += 1
            self.fallback_reasons[reason] += 1

    def snapshot(self) -> dict[str, object]:
        relay = self.relay() if self.relay is not None else None
        with self._lock:
            snap: dict[str, object] = {
                "queries": self.queries + (relay["queries"] if relay else 0),
                "rewritten": self.rewritten,
                "fallbacks": self.fallbacks,
                "errors": self.errors,
                "server_errors": self.server_errors + (relay["server_errors"] if relay else 0),
                "sessions_opened": self.sessions_opened,
                "sessions_active": self.sessions_active,
                "cancels": self.cancels,
                "disconnect_cancels": self.disconnect_cancels,
                "planning_s_total": self.planning_s_total,
                "guard_explorations": self.guard_explorations,
                "guard_timeouts": self.guard_timeouts,
                "guard_plans_not_ready": self.guard_plans_not_ready,
                "fallback_reasons": dict(self.fallback_reasons),
            }
        if relay is not None:  # flat, as /metrics wants: a number, or a mapping of numbers by label
            snap["c_relay_attached"] = relay["attached"]
            snap["c_relay_handbacks"] = relay["handed_back"]
        if self.guard is not None:
            snap["guard_templates"] = self.guard()
        return snap
