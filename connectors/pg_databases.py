"""Creating PostgreSQL databases on a server for tests and benchmarks: a throwaway one, or a named one kept.

Tests and benchmarks each need a database of their own beside whatever the server already holds; these
helpers are the one place that spells the CREATE/DROP DATABASE and the DSN rewrite.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from contextlib import contextmanager

import psycopg
from psycopg import sql
from psycopg.conninfo import conninfo_to_dict, make_conninfo


def database_dsn(server_dsn: str, name: str) -> str:
    """`server_dsn` with its database replaced by `name` (host, port, user and options kept)."""
    info = conninfo_to_dict(server_dsn)
    info["dbname"] = name
    return make_conninfo(**info)  # type: ignore[arg-type]


def ensure_database(server_dsn: str, name: str) -> str:
    """Create database `name` unless it exists (a benchmark reuses its loaded data across runs); its DSN."""
    with psycopg.connect(server_dsn, autocommit=True) as conn:
        if conn.execute("SELECT 1 FROM pg_database WHERE datname = %s", [name]).fetchone() is None:
            conn.execute(sql.SQL("CREATE DATABASE {}").format(sql.Identifier(name)))
    return database_dsn(server_dsn, name)


@contextmanager
def scratch_database(server_dsn: str, prefix: str) -> Iterator[str]:
    """The DSN of a database `rlqopt_<prefix>_<random>` created for the block and dropped after it,
    even with connections still open (a failed test may leave some)."""
    name = f"rlqopt_{prefix}_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(server_dsn, autocommit=True) as conn:
        conn.execute(sql.SQL("CREATE DATABASE {}").format(sql.Identifier(name)))
    try:
        yield database_dsn(server_dsn, name)
    finally:
        with psycopg.connect(server_dsn, autocommit=True) as conn:
            conn.execute(sql.SQL("DROP DATABASE IF EXISTS {} WITH (FORCE)").format(sql.Identifier(name)))
