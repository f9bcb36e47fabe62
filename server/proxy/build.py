"""One way to turn command-line or service settings into a running-ready `ProxyServer`.

`rlqopt proxy` and `rlqopt serve` both front an engine with the proxy; building the
config, the statistics side connection and the planner in one place keeps the two
from drifting apart (the upstream host/port come from the same DSN the proxy's own
statistics connection logs in with, in both).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from psycopg.conninfo import conninfo_to_dict

from rlqopt.connectors.fingerprint import schema_fingerprint
from rlqopt.server.proxy.config import ProxyConfig
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from rlqopt.server.proxy.guard.policy import Guard
from rlqopt.server.proxy.guard.recorder import CaptureConfig, Recorder
from rlqopt.server.proxy.metrics import ProxyMetrics
from rlqopt.server.proxy.planning.rewriter import PlanQueryRewriter, side_connector_factory
from rlqopt.server.proxy.server import ProxyServer

if TYPE_CHECKING:
    from rlqopt.connectors import Connector
    from rlqopt.server.active_model import PlannerChoice
    from rlqopt.server.workloads.store import WorkloadStore

BACKENDS = ("postgres", "duckdb")


def build_proxy(
    *,
    backend: str,
    upstream_dsn: str,
    listen_host: str,
    listen_port: int,
    duckdb_path: Path | None = None,
    duck_auth: DuckAuth | None = None,
    duck_external_access: bool = False,
    tls_cert: Path | None = None,
    tls_key: Path | None = None,
    intercept: bool = True,
    enumerator: str = "dpccp",
    cost_model: str = "cm1",
    min_relations: int = 3,
    planning_budget_s: float = 2.0,
    c_relay: bool = True,
    metrics: ProxyMetrics | None = None,
    choose: Callable[[Connector], PlannerChoice | None] | None = None,
    guard: bool = True,
    guard_explore_share: float = 0.05,
    store: WorkloadStore | None = None,
    capture: CaptureConfig | None = None,
) -> ProxyServer:
    """The proxy in front of `backend`; ValueError names a bad setting, OSError/ssl.SSLError a bad TLS file.

    With the duckdb backend `duckdb_path` is the served file, `duck_auth` says who may
    log in (required) and `upstream_dsn` is not used; with postgres, client sessions go
    to the DSN's host and port. The server owns the rewriter it is given and closes it
    when it stops.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be postgres or duckdb, got {backend!r}")
    if backend == "duckdb" and (duckdb_path is None or not duckdb_path.exists()):
        raise ValueError(f"DuckDB file {duckdb_path} does not exist (run `make demo` to build data/tpch.duckdb)")
    info = conninfo_to_dict(upstream_dsn)
    config = ProxyConfig(
        backend="duckdb" if backend == "duckdb" else "postgres",
        listen_host=listen_host,
        listen_port=listen_port,
        upstream_host=str(info.get("host") or "127.0.0.1"),
        upstream_port=int(info.get("port") or 5432),
        duckdb_path=duckdb_path if backend == "duckdb" else None,
        duck_auth=duck_auth or DuckAuth(),
        duck_external_access=duck_external_access,
        tls_cert=tls_cert,
        tls_key=tls_key,
        intercept=intercept,
        planning_budget_s=planning_budget_s,
        c_relay=c_relay,
        guard=guard,
        guard_explore_share=guard_explore_share,
    )
    rewriter = None
    if intercept:
        rewriter = PlanQueryRewriter(
            side_connector_factory(
                config.backend,
                stats_dsn=upstream_dsn,
                duckdb_path=str(duckdb_path) if duckdb_path else None,
                external_access=duck_external_access,
            ),
            dialect=config.backend,
            enumerator=enumerator,
            cost_model=cost_model,
            min_relations=min_relations,
            choose=choose,
        )
    recorder = None
    if store is not None and rewriter is not None:
        planner = rewriter

        def recorder(guard: Guard | None) -> Recorder:
            if guard is not None:
                guard.load(store.load_arms())
            return Recorder(
                store, guard, capture or CaptureConfig(), dialect=config.backend,
                fingerprint_of=lambda database: schema_fingerprint(planner.connector(database)),
            )  # fmt: skip

    return ProxyServer(config, rewriter=rewriter, metrics=metrics, recorder=recorder)
