"""`rlqopt proxy`: serve the PostgreSQL wire protocol, in front of PostgreSQL or over an embedded DuckDB file."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from rlqopt.connectors import ConnectorError, Settings
from rlqopt.server.active_model import model_source
from rlqopt.server.commands.duck_logins import DuckLogins, duck_logins, psql_line
from rlqopt.server.commands.errors import cli_error
from rlqopt.server.jobs.migrate import migrate
from rlqopt.server.jobs.store import JobStore
from rlqopt.server.proxy.build import build_proxy
from rlqopt.server.proxy.guard.recorder import CaptureConfig
from rlqopt.server.proxy.server import new_event_loop
from rlqopt.server.workloads.store import WorkloadStore

console = Console(stderr=True)
log = logging.getLogger("rlqopt.proxy")


def proxy(
    backend: Annotated[str, typer.Option(help="postgres (relay to a server) or duckdb (embedded file).")] = "postgres",
    database: Annotated[Path | None, typer.Option(help="DuckDB file for --backend duckdb.")] = None,
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port to listen on (0: any free port).")] = 6432,
    dsn: Annotated[
        str | None,
        typer.Option(
            help="Upstream PostgreSQL; its host/port receive client sessions, and the proxy's own "
            "statistics connection logs in with it (default: RLQOPT_PG_DSN)."
        ),
    ] = None,
    tls_cert: Annotated[Path | None, typer.Option(help="PEM certificate: answer SSLRequest with TLS.")] = None,
    tls_key: Annotated[Path | None, typer.Option(help="PEM private key for --tls-cert.")] = None,
    intercept: Annotated[bool, typer.Option(help="Rewrite multi-join SELECTs with the optimizer's join order.")] = True,
    enumerator: Annotated[str, typer.Option(help="Join enumerator used by plan_query.")] = "dpccp",
    cost_model: Annotated[str, typer.Option(help="Cost model used by plan_query.")] = "cm1",
    min_relations: Annotated[int, typer.Option(help="Smallest join worth rewriting.")] = 3,
    planning_budget_s: Annotated[float, typer.Option(help="Planning time after which the original runs.")] = 2.0,
    c_relay: Annotated[
        bool, typer.Option(help="Relay sessions that need no editing on the C thread (off: all in Python).")
    ] = True,
    model: Annotated[
        str | None,
        typer.Option(
            help="The learned model that plans: a model directory, a model id, or 'active' (the job store's active "
            "model, following activations). Default: RLQOPT_PROXY_MODEL, else the classical --enumerator."
        ),
    ] = None,
    guard: Annotated[
        bool | None,
        typer.Option(
            help="Choose each template's plan by measured latency, native first (off: always the rewrite). "
            "Default: RLQOPT_GUARD (on)."
        ),
    ] = None,
    explore_share: Annotated[
        float | None, typer.Option(help="Guard: most share of executions spent exploring (RLQOPT_GUARD_EXPLORE_SHARE).")
    ] = None,
    capture: Annotated[
        bool | None,
        typer.Option(help="Record sampled reorderable statements into the job database (RLQOPT_CAPTURE, off)."),
    ] = None,
    capture_sample: Annotated[
        float | None, typer.Option(help="Capture: share of executions recorded (RLQOPT_CAPTURE_SAMPLE).")
    ] = None,
    jobs_dsn: Annotated[
        str | None,
        typer.Option(help="PostgreSQL of rlqopt's own tables: models, workloads, guard state (RLQOPT_JOBS_DSN)."),
    ] = None,
    log_level: Annotated[str, typer.Option(help="DEBUG, INFO, WARNING.")] = "INFO",
) -> None:
    """Run the proxy until interrupted; clients connect with their usual driver."""
    logging.basicConfig(level=log_level.upper(), format="%(asctime)s %(levelname)s %(name)s %(message)s")
    overrides = {
        "proxy_model": model, "guard": guard, "guard_explore_share": explore_share, "capture": capture,
        "capture_sample": capture_sample, "jobs_dsn": jobs_dsn,
    }  # fmt: skip
    try:
        settings = Settings(**{k: v for k, v in overrides.items() if v is not None})  # type: ignore[arg-type]
    except ValueError as exc:
        raise cli_error(console, exc) from None
    logins: DuckLogins | None = None
    try:
        logins = duck_logins(settings) if backend == "duckdb" else None
    except ValueError as exc:
        raise cli_error(console, f"RLQOPT_DUCK_USERS: {exc}") from None
    store, jobs = _stores(settings, dsn)
    try:
        server = build_proxy(
            backend=backend,
            upstream_dsn=dsn or Settings().pg_dsn,
            listen_host=host,
            listen_port=port,
            duckdb_path=database,
            duck_auth=logins.auth if logins is not None else None,
            duck_external_access=settings.duck_external_access,
            tls_cert=tls_cert,
            tls_key=tls_key,
            intercept=intercept,
            enumerator=enumerator,
            cost_model=cost_model,
            min_relations=min_relations,
            planning_budget_s=planning_budget_s,
            c_relay=c_relay,
            choose=model_source(settings.proxy_model, jobs),
            guard=settings.guard,
            guard_explore_share=settings.guard_explore_share,
            store=store,
            capture=CaptureConfig(enabled=settings.capture, sample=settings.capture_sample),
        )
    except (OSError, ssl.SSLError) as exc:  # unreadable or mismatched certificate/key
        raise cli_error(console, f"cannot load TLS certificate {tls_cert} / key {tls_key}: {exc}") from None
    except Exception as exc:
        raise cli_error(console, exc) from None
    config = server.config
    target = f"DuckDB {database}" if config.backend == "duckdb" else f"{config.upstream_host}:{config.upstream_port}"

    def listening(bound: int) -> None:  # the real port, also when --port 0 let the system pick it
        hint = psql_line(host, bound, logins)
        console.print(f"rlqopt proxy on {host}:{bound} -> {target}; connect with: {hint}")

    try:
        with contextlib.suppress(KeyboardInterrupt), asyncio.Runner(loop_factory=new_event_loop) as runner:
            runner.run(server.serve_forever(listening))
    except OSError as exc:  # typically: the port is taken
        raise cli_error(console, f"cannot listen on {host}:{port}: {exc}") from None
    finally:
        for open_store in (store, jobs):
            if open_store is not None:
                open_store.close()


def _stores(settings: Settings, dsn: str | None) -> tuple[WorkloadStore | None, JobStore | None]:
    """rlqopt's own tables (migrated first): where the guard keeps its state, captures go and models are found.

    Without them the proxy still serves: the guard then keeps its statistics in memory only (a warning says so).
    """
    target = settings.jobs_dsn or dsn or settings.pg_dsn
    try:
        migrate(target)
        return WorkloadStore(target), JobStore(target)
    except ConnectorError as exc:
        if settings.proxy_model in ("active",) or settings.capture:
            raise cli_error(console, exc) from None
        log.warning("no job database (%s): the guard's statistics will not survive a restart", exc)
        return None, None


if __name__ == "__main__":  # `python -m rlqopt.server.commands.proxy`: the same command without the rest of the CLI
    typer.run(proxy)
