"""Versioned, idempotent schema migrations from ``sql/migrations/NNNN_name.sql``.

Every start-up runs them; an advisory lock serialises concurrent starters (API and workers
booting together), and a checksum per applied file refuses to run against a schema whose
migration text was edited after it was applied, instead of silently diverging.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import psycopg

from connectors.base import ConfigError
from connectors.settings import REPO_ROOT

MIGRATIONS_DIR = REPO_ROOT / "sql" / "migrations"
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


def load_migrations(directory: Path = MIGRATIONS_DIR) -> list[Migration]:
    migrations = []
    for path in sorted(directory.glob("*.sql")):
        match = _NAME.match(path.name)
        if match is None:
            raise ConfigError(f"migration file {path.name!r} is not named NNNN_name.sql")
        migrations.append(Migration(int(match.group(1)), match.group(2), path.read_text()))
    versions = [m.version for m in migrations]
    if len(set(versions)) != len(versions):
        raise ConfigError(f"duplicate migration versions in {directory}: {versions}")
    return migrations


def migrate(dsn: str, directory: Path = MIGRATIONS_DIR) -> list[Migration]:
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
