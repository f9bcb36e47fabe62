"""The engines a benchmark runs on: an in-memory DuckDB always, PostgreSQL (RLQOPT_PG_DSN) when it answers.

A benchmark on a machine without PostgreSQL still produces its DuckDB numbers, and says that it is one-engine.
"""

from __future__ import annotations

from rich.console import Console

from rlqopt.connectors import Connector, ConnectorError, Settings
from rlqopt.connectors.duckdb import DuckDBConnector


def available_engines(console: Console, duckdb_only: str) -> list[Connector]:
    """DuckDB, then PostgreSQL if reachable; else prints "PostgreSQL unavailable, <duckdb_only> on DuckDB only"."""
    conns: list[Connector] = [DuckDBConnector(":memory:")]
    try:
        from rlqopt.connectors.postgres import PostgresConnector

        pg = PostgresConnector(Settings().pg_dsn)
        pg.fetch("SELECT 1")
        conns.append(pg)
    except ConnectorError as exc:
        console.print(f"[yellow]PostgreSQL unavailable, {duckdb_only} on DuckDB only:[/yellow] {exc}")
    return conns
