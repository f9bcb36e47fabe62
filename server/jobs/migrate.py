"""Versioned, idempotent schema migrations from ``sql/migrations/NNNN_name.sql`` (package data of `sql`).

Every start-up runs them; an advisory lock serialises concurrent starters (API and workers
booting together), and a checksum per applied file refuses to run against a schema whose
migration text was edited after it was applied, instead of silently diverging. Finding no migration
at all is an error too: it means an install without its package data, and "applying" nothing would
leave every job-table query to fail later.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from importlib.resources.abc import Traversable

import psycopg

from rlqopt.connectors.base import ConfigError
from rlqopt.sql import asset

MIGRATIONS_DIR = asset("migrations")
_NAME = re.compile(r"^(\d{4})_([a-z0-9_]+)\.sql$")
_LOCK_KEY = 0x726C716F7074  # "rlqopt"


@dataclass(frozen=True)
class Migration:
    version: int
    name: str
    sql: str

    @property
    def checksum(self) -> str:
        return hashlib.sha256(self.sql.encode()).hexdigest()


def load_migrations(directory: Traversable = MIGRATIONS_DIR) -> list[Migration]:
    files = (
        sorted((f for f in directory.iterdir() if f.name.endswith(".sql")), key=lambda f: f.name)
        if directory.is_dir()
        else []
    )
    if not files:
        raise ConfigError(f"no migrations (NNNN_name.sql) found in {directory}: the install lacks sql/migrations")
    migrations = []
    for path in files:
        match = _NAME.match(path.name)
        if match is None:
            raise ConfigError(f"migration file {path.name!r} is not named NNNN_name.sql")
        migrations.append(Migration(int(match.group(1)), match.group(2), path.read_text()))
    versions = [m.version for m in migrations]
    if len(set(versions)) != len(versions):
        raise ConfigError(f"duplicate migration versions in {directory}: {versions}")
    return migrations


def migrate(dsn: str, directory: Traversable = MIGRATIONS_DIR) -> list[Migration]:
    """Apply the migrations not yet applied, all in one transaction; return the ones applied now."""
    migrations = load_migrations(directory)
    try:
        conn = psycopg.connect(dsn, connect_timeout=5)
    except psycopg.Error as exc:
        raise ConfigError(f"cannot connect to the job database {dsn!r}: {str(exc).strip()}") from None
    with conn, conn.transaction():
        conn.execute("SELECT pg_advisory_xact_lock(%s)", [_LOCK_KEY])
        # A schema of their own keeps the job tables out of the data catalog the API validates names against.
        conn.execute("CREATE SCHEMA IF NOT EXISTS rlqopt")
        conn.execute(
            "CREATE TABLE IF NOT EXISTS rlqopt.schema_migrations ("
            "version integer PRIMARY KEY, name text NOT NULL, checksum text NOT NULL, "
            "applied_at timestamptz NOT NULL DEFAULT now())"
        )
        applied: dict[int, str] = dict(
            conn.execute("SELECT version, checksum FROM rlqopt.schema_migrations").fetchall()
        )
        done = []
        for m in migrations:
            if m.version in applied:
                if applied[m.version] != m.checksum:
                    raise ConfigError(
                        f"migration {m.version:04d}_{m.name} was edited after it was applied; add a new migration"
                    )
                continue
            conn.execute(m.sql.encode())
            conn.execute(
                "INSERT INTO rlqopt.schema_migrations (version, name, checksum) VALUES (%s, %s, %s)",
                [m.version, m.name, m.checksum],
            )
            done.append(m)
    return done
