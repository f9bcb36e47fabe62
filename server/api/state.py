"""What the routers share: settings, the data engine's connector, the job store, counters.

Built once by whoever starts the app (`rlqopt serve`, tests) and hung on ``app.state``, so the
routers hold no globals and a test can build an app on its own database.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from fastapi import Request

from rlqopt.connectors.base import Connector
from rlqopt.connectors.settings import Settings
from rlqopt.server.api.metrics import RequestMetrics
from rlqopt.server.jobs.store import JobStore
from rlqopt.server.workloads.store import WorkloadStore


@dataclass
class ApiState:
    settings: Settings
    connector: Connector
    store: JobStore
    # The user's workloads and the guard's statistics, in the same database as the jobs (built on first use).
    workloads: WorkloadStore | None = None
    # The proxy's counters when it runs in the same process (`rlqopt serve`): `ProxyMetrics.snapshot`,
    # read on each /metrics scrape. Values are numbers, or a mapping label -> number (fallback reasons).
    proxy_counters: Callable[[], Mapping[str, object]] | None = None
    requests: RequestMetrics = field(default_factory=RequestMetrics)


def get_state(request: Request) -> ApiState:
    state: ApiState = request.app.state.rlqopt
    return state


def get_workloads(state: ApiState) -> WorkloadStore:
    """The workload store, opened on the job database the first time a request needs it."""
    if state.workloads is None:
        state.workloads = WorkloadStore(state.store.dsn)
    return state.workloads
