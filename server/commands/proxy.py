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

from connectors import Settings
from server.commands.errors import cli_error
from server.proxy.build import build_proxy
from server.proxy.server import new_event_loop

console = Console(stderr=True)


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
    log_level: Annotated[str, typer.Option(help="DEBUG, INFO, WARNING.")] = "INFO",
) -> None:
    """Run the proxy until interrupted; clients connect with their usual driver."""
    logging.basicConfig(level=log_level.upper(), format="%(asctime)s %(levelname)s %(name)s %(message)s")
    try:
        server = build_proxy(
            backend=backend,
            upstream_dsn=dsn or Settings().pg_dsn,
            listen_host=host,
            listen_port=port,
            duckdb_path=database,
            tls_cert=tls_cert,
            tls_key=tls_key,
            intercept=intercept,
            enumerator=enumerator,
            cost_model=cost_model,
            min_relations=min_relations,
            planning_budget_s=planning_budget_s,
            c_relay=c_relay,
        )
    except (OSError, ssl.SSLError) as exc:  # unreadable or mismatched certificate/key
        raise cli_error(console, f"cannot load TLS certificate {tls_cert} / key {tls_key}: {exc}") from None
    except Exception as exc:
        raise cli_error(console, exc) from None
    config = server.config
    target = f"DuckDB {database}" if config.backend == "duckdb" else f"{config.upstream_host}:{config.upstream_port}"

    def listening(bound: int) -> None:  # the real port, also when --port 0 let the system pick it
        hint = f"psql -h {host} -p {bound} -U postgres"
        console.print(f"rlqopt proxy on {host}:{bound} -> {target}; connect with: {hint}")

    try:
        with contextlib.suppress(KeyboardInterrupt), asyncio.Runner(loop_factory=new_event_loop) as runner:
            runner.run(server.serve_forever(listening))
    except OSError as exc:  # typically: the port is taken
        raise cli_error(console, f"cannot listen on {host}:{port}: {exc}") from None


if __name__ == "__main__":  # `python -m server.commands.proxy`: the same command without the rest of the CLI
    typer.run(proxy)
