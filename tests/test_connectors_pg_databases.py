"""The database helpers the fixtures and benchmarks share, on the real server."""

from __future__ import annotations

import uuid

import psycopg
from psycopg import sql

from rlqopt.connectors.pg_databases import database_dsn, ensure_database, scratch_database
from rlqopt.connectors.postgres import PostgresConnector


def _exists(server_dsn: str, name: str) -> bool:
    with psycopg.connect(server_dsn, autocommit=True) as conn:
        return conn.execute("SELECT 1 FROM pg_database WHERE datname = %s", [name]).fetchone() is not None


def test_scratch_database_is_dropped_even_with_a_connection_open(pg_server_dsn: str) -> None:
    with scratch_database(pg_server_dsn, "scratch") as dsn:
        name = psycopg.conninfo.conninfo_to_dict(dsn)["dbname"]
        assert isinstance(name, str) and name.startswith("rlqopt_scratch_")
        left_open = PostgresConnector(dsn)
        assert left_open.fetch("SELECT current_database()").rows == [(name,)]
    assert not _exists(pg_server_dsn, name)
    left_open.close()


def test_ensure_database_creates_once_and_keeps_what_is_there(pg_server_dsn: str) -> None:
    name = f"rlqopt_ensure_{uuid.uuid4().hex[:8]}"
    try:
        dsn = ensure_database(pg_server_dsn, name)
        assert dsn == database_dsn(pg_server_dsn, name)
        with psycopg.connect(dsn, autocommit=True) as conn:
            conn.execute("CREATE TABLE kept (x int)")
        again = ensure_database(pg_server_dsn, name)
        with psycopg.connect(again, autocommit=True) as conn:
            assert conn.execute("SELECT count(*) FROM kept").fetchone() == (0,)
    finally:
        with psycopg.connect(pg_server_dsn, autocommit=True) as conn:
            conn.execute(sql.SQL("DROP DATABASE IF EXISTS {} WITH (FORCE)").format(sql.Identifier(name)))
