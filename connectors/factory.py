"""Build the configured connector."""

from __future__ import annotations

from rlqopt.connectors.base import Connector
from rlqopt.connectors.settings import Settings, get_settings


def connect(settings: Settings | None = None) -> Connector:
    settings = settings or get_settings()
    if settings.backend == "postgres":
        from rlqopt.connectors.postgres import PostgresConnector

        return PostgresConnector(
            settings.pg_dsn,
            max_size=settings.pg_pool_max,
            connect_timeout_s=settings.connect_timeout_s,
            statement_timeout_s=settings.statement_timeout_s,
        )
    from rlqopt.connectors.duckdb import DuckDBConnector

    return DuckDBConnector(settings.duckdb_path, statement_timeout_s=settings.statement_timeout_s)
