"""`rlqopt serve`, `rlqopt worker`, `rlqopt migrate`: run the HTTP service and its job worker.

`serve` runs the API, the worker (as a thread) and the proxy in one process. That is the only
way to serve an embedded DuckDB file: DuckDB lets one process open a file for writing, so the
API and the worker, training jobs included (server/jobs/training_job.py), share one connection.
`worker` runs a worker on its own, for a Postgres deployment with the API elsewhere (docker-compose.yml).
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import signal
import threading
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from rlqopt.connectors import ConnectorError, Settings, connect
from rlqopt.connectors.base import Connector
from rlqopt.server.commands.duck_logins import DuckLogins, duck_logins, psql_line
from rlqopt.server.commands.engine_options import Backend, Database, require_duckdb_file
from rlqopt.server.commands.errors import cli_error
from rlqopt.server.jobs.migrate import migrate as apply_migrations
from rlqopt.server.jobs.store import JobStore, jobs_dsn
from rlqopt.server.jobs.worker import Worker
from rlqopt.server.workloads.store import WorkloadStore

console = Console()

Dsn = Annotated[str | None, typer.Option(help="PostgreSQL DSN of the data (default: RLQOPT_PG_DSN).")]
JobsDsn = Annotated[
    str | None,
    typer.Option("--jobs-dsn", help="PostgreSQL DSN of the job tables (default: RLQOPT_JOBS_DSN, else the data DSN)."),
]
Heartbeat = Annotated[
    float | None, typer.Option(help="Seconds between job heartbeats (default: RLQOPT_JOBS_HEARTBEAT_S).")
]
StaleAfter = Annotated[
    float | None, typer.Option(help="Seconds without a heartbeat before a job's worker counts as dead.")
]


def _settings(**overrides: Any) -> Settings:
    given = {k: v for k, v in overrides.items() if v is not None}
    if "pg_dsn" in given:
        given.setdefault("backend", "postgres")
    try:
        return Settings(**given)
    except ValueError as exc:
        raise cli_error(console, exc) from None


def _open(settings: Settings) -> tuple[JobStore, Connector]:
    """Migrate the job database, then open it and the data engine; exit 2 with the reason if either fails."""
    try:
        applied = apply_migrations(jobs_dsn(settings))
        for m in applied:
            console.print(f"applied migration {m.version:04d}_{m.name}")
        store = JobStore(jobs_dsn(settings))
        require_duckdb_file(settings)
        if settings.backend == "duckdb":  # the file the proxy serves: opened with the options it opens it with
            from rlqopt.connectors.duckdb import DuckDBConnector

            return store, DuckDBConnector(
                settings.duckdb_path,
                statement_timeout_s=settings.statement_timeout_s,
                external_access=settings.duck_external_access,
            )
        return store, connect(settings)
    except ConnectorError as exc:
        raise cli_error(console, exc) from None


def _worker(settings: Settings, store: JobStore, connector: Connector) -> Worker:
    from rlqopt.server.jobs.handlers import (
        build_handlers,  # pulls in the optimizer and cleaning (torch): only when needed
    )

    return Worker(
        store,
        build_handlers(connector, store, settings),
        heartbeat_s=settings.jobs_heartbeat_s,
        stale_after_s=settings.jobs_stale_after_s,
    )


def migrate(jobs_dsn_opt: JobsDsn = None, dsn: Dsn = None) -> None:
    """Apply the job tables' migrations (sql/migrations) that are not applied yet."""
    settings = _settings(jobs_dsn=jobs_dsn_opt, pg_dsn=dsn)
    try:
        applied = apply_migrations(jobs_dsn(settings))
    except ConnectorError as exc:
        raise cli_error(console, exc) from None
    names = ", ".join(f"{m.version:04d}_{m.name}" for m in applied) or "nothing (up to date)"
    console.print(f"migrations applied: {names}")


def worker(
    backend: Backend = None,
    database: Database = None,
    dsn: Dsn = None,
    jobs_dsn_opt: JobsDsn = None,
    heartbeat: Heartbeat = None,
    stale_after: StaleAfter = None,
) -> None:
    """Run queued cleaning and training jobs until SIGTERM/SIGINT (finishing the current step first)."""
    settings = _settings(
        backend=backend,
        duckdb_path=database,
        pg_dsn=dsn,
        jobs_dsn=jobs_dsn_opt,
        jobs_heartbeat_s=heartbeat,
        jobs_stale_after_s=stale_after,
    )
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    store, connector = _open(settings)
    w = _worker(settings, store, connector)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: w.stop())
    console.print(f"worker {w.worker_id} on {settings.backend}, jobs in {jobs_dsn(settings)}")
    try:
        w.run_forever()
    finally:
        store.close()
        connector.close()


def _proxy_server(
    settings: Settings, port: int, metrics: Any, store: JobStore, workloads: Any, logins: DuckLogins | None
) -> Any:
    """The proxy in front of the same engine as the API: the active learned model plans (or RLQOPT_PROXY_MODEL's),
    else the default enumerator; the guard keeps its state, and capture writes, in the workload store."""
    from rlqopt.server.active_model import model_source
    from rlqopt.server.proxy.build import build_proxy
    from rlqopt.server.proxy.guard.recorder import CaptureConfig

    return build_proxy(
        backend=settings.backend,
        upstream_dsn=settings.pg_dsn,
        listen_host=settings.api_host,
        listen_port=port,
        duckdb_path=Path(settings.duckdb_path) if settings.backend == "duckdb" else None,
        duck_auth=logins.auth if logins is not None else None,
        duck_external_access=settings.duck_external_access,
        metrics=metrics,
        choose=model_source(settings.proxy_model or "active", store),
        guard=settings.guard,
        guard_explore_share=settings.guard_explore_share,
        store=workloads,
        capture=CaptureConfig(enabled=settings.capture, sample=settings.capture_sample),
    )


def examples(base: str, token: str) -> list[str]:
    """One curl line per endpoint, printed at start-up so the service can be tried by copy and paste."""
    auth = f'-H "Authorization: Bearer {token}"'
    json_h = "-H 'Content-Type: application/json'"
    q = (
        "SELECT count(*) FROM customer c, orders o, lineitem l "
        "WHERE c.c_custkey = o.o_custkey AND l.l_orderkey = o.o_orderkey"
    )
    return [
        f"curl -s {base}/healthz",
        f"curl -s {auth} {base}/metrics",
        f'curl -s {auth} {json_h} {base}/v1/optimize -d \'{{"sql": "{q}", "compare": ["goo", "left_deep"]}}\'',
        f'curl -s {auth} {json_h} {base}/v1/explain -d \'{{"sql": "{q}"}}\'',
        f'curl -s {auth} {json_h} {base}/v1/models -d \'{{"workload": "tpch", "objective": "cm1", "updates": 500}}\'',
        f"curl -s {auth} {base}/v1/models",
        f"curl -s {auth} -X POST {base}/v1/models/MODEL_ID/activate",
        f"curl -s -i {auth} {json_h} {base}/v1/cleaning/jobs -d "
        '\'{"table": "part", "k": 1, "spec": {"constraints": [{"fd": "p_brand => p_mfgr"}]}}\'',
        f"curl -s {auth} {base}/v1/cleaning/jobs/JOB_ID",
        f"curl -s -N {auth} {base}/v1/cleaning/jobs/JOB_ID/events",
        f"curl -s {auth} {base}/v1/cleaning/jobs/JOB_ID/program",
        f"curl -s {auth} -X POST {base}/v1/cleaning/jobs/JOB_ID/cancel",
        f"curl -s {auth} -X POST {base}/v1/cleaning/jobs/JOB_ID/acknowledge",
        f"curl -s {base}/openapi.json",
    ]


def serve(
    backend: Backend = None,
    database: Database = None,
    dsn: Dsn = None,
    jobs_dsn_opt: JobsDsn = None,
    host: Annotated[str | None, typer.Option(help="Listen address (default: RLQOPT_API_HOST).")] = None,
    port: Annotated[int | None, typer.Option(help="Listen port (default: RLQOPT_API_PORT).")] = None,
    token: Annotated[
        str | None, typer.Option(help="Bearer token (default: RLQOPT_API_TOKEN, else a random one).")
    ] = None,
    run_worker: Annotated[bool, typer.Option("--worker/--no-worker", help="Run a job worker in this process.")] = True,
    run_proxy: Annotated[
        bool, typer.Option("--proxy/--no-proxy", help="Run the PG-wire proxy in this process.")
    ] = True,
    proxy_port: Annotated[int, typer.Option(help="Port of the PG-wire proxy (0: any free port).")] = 6432,
) -> None:
    """Start the HTTP API, a job worker and the PG-wire proxy in one process; print an example curl per endpoint."""
    import uvicorn

    from rlqopt.server.api.app import create_app
    from rlqopt.server.api.state import ApiState
    from rlqopt.server.proxy import ProxyMetrics, running_in_thread

    settings = _settings(
        backend=backend, duckdb_path=database, pg_dsn=dsn, jobs_dsn=jobs_dsn_opt, api_host=host, api_port=port
    )
    # A token from the environment is a deployment secret: never echo it, show the variable instead.
    from_env = not token and bool(settings.api_token)
    if not from_env:
        settings = settings.model_copy(update={"api_token": token or secrets.token_urlsafe(24)})
    shown = "$RLQOPT_API_TOKEN" if from_env else settings.api_token
    try:
        logins = duck_logins(settings) if run_proxy and settings.backend == "duckdb" else None
    except ValueError as exc:
        raise cli_error(console, f"RLQOPT_DUCK_USERS: {exc}") from None
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    store, connector = _open(settings)
    proxy_metrics = ProxyMetrics()
    state = ApiState(settings=settings, connector=connector, store=store, workloads=WorkloadStore(store.dsn))
    if run_proxy:
        state.proxy_counters = proxy_metrics.snapshot
    app = create_app(state)
    worker = _worker(settings, store, connector) if run_worker else None
    thread = threading.Thread(target=worker.run_forever, name="worker", daemon=True) if worker else None
    if thread is not None:
        thread.start()
    base = f"http://{settings.api_host}:{settings.api_port}"
    stack, proxy = contextlib.ExitStack(), None
    if run_proxy:
        proxy = stack.enter_context(
            running_in_thread(_proxy_server(settings, proxy_port, proxy_metrics, store, state.workloads, logins))
        )
    console.print(f"rlqopt API on {base} (engine: {settings.backend}); token: {shown}")
    if proxy is not None:
        hint = psql_line(settings.api_host, proxy.port, logins)
        console.print(f"rlqopt proxy on {settings.api_host}:{proxy.port}: {hint}", highlight=False, soft_wrap=True)
    console.print("try:")
    for line in examples(base, shown):
        console.print(f"  {line}", highlight=False, soft_wrap=True)
    try:
        # Ctrl-C: uvicorn shuts down gracefully and re-raises the signal; that is the normal way out.
        with stack, contextlib.suppress(KeyboardInterrupt):
            uvicorn.run(app, host=settings.api_host, port=settings.api_port, log_level="info", lifespan="off")
    finally:
        if worker is not None and thread is not None:
            worker.stop()  # a running job stops at its next step and goes back to the queue
            thread.join(timeout=30)
        store.close()
        if state.workloads is not None:
            state.workloads.close()
        connector.close()
