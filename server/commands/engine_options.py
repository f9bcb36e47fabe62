"""The engine options (`--backend`, `--database`, `--dsn`) that several commands take, defined once.

Each command used to spell these out and turn them into Settings overrides by hand; keeping them here
means the help text and the rule "a --dsn implies the postgres backend" cannot drift apart.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rlqopt.connectors import ConnectorError, Settings

Backend = Annotated[str | None, typer.Option(help="postgres or duckdb (default: RLQOPT_BACKEND).")]
Database = Annotated[Path | None, typer.Option(help="DuckDB file (default: RLQOPT_DUCKDB_PATH).")]
Dsn = Annotated[str | None, typer.Option(help="PostgreSQL DSN (default: RLQOPT_PG_DSN).")]


def engine_overrides(backend: str | None, database: Path | None, dsn: str | None) -> dict[str, object]:
    """Settings overrides for the options given; a DSN without a backend means postgres."""
    overrides: dict[str, object] = {}
    if backend:
        overrides["backend"] = backend
    if database:
        overrides["duckdb_path"] = database
    if dsn:
        overrides["pg_dsn"] = dsn
        overrides.setdefault("backend", "postgres")
    return overrides


def require_duckdb_file(settings: Settings) -> None:
    """Fail before connecting: DuckDB would silently create an empty database at a mistyped path."""
    if settings.backend == "duckdb" and not Path(settings.duckdb_path).exists():
        raise ConnectorError(
            f"DuckDB file {settings.duckdb_path} does not exist (run `make demo` or set RLQOPT_DUCKDB_PATH)"
        )
