"""`rlqopt query`: run one SQL statement on the configured engine and show result and time."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from connectors import ConnectorError, Settings, connect

console = Console()


def query(
    sql_text: Annotated[str, typer.Argument(metavar="SQL", help="The statement to run.")],
    backend: Annotated[str | None, typer.Option(help="postgres or duckdb (default: RLQOPT_BACKEND).")] = None,
    database: Annotated[Path | None, typer.Option(help="DuckDB file (default: RLQOPT_DUCKDB_PATH).")] = None,
    dsn: Annotated[str | None, typer.Option(help="PostgreSQL DSN (default: RLQOPT_PG_DSN).")] = None,
    max_rows: Annotated[int, typer.Option(help="Rows to print.")] = 20,
) -> None:
    """Run SQL and print the result and the wall time."""
    overrides: dict[str, object] = {}
    if backend:
        overrides["backend"] = backend
    if database:
        overrides["duckdb_path"] = database
    if dsn:
        overrides["pg_dsn"] = dsn
        overrides.setdefault("backend", "postgres")
    try:
        settings = Settings(**overrides)  # type: ignore[arg-type]
        if settings.backend == "duckdb" and not Path(settings.duckdb_path).exists():
            raise ConnectorError(
                f"DuckDB file {settings.duckdb_path} does not exist (run `make demo` or set RLQOPT_DUCKDB_PATH)"
            )
        conn = connect(settings)
        start = time.perf_counter()
        result = conn.fetch(sql_text)
        elapsed = time.perf_counter() - start
        conn.close()
    except ConnectorError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    table = Table(*result.columns)
    for row in result.rows[:max_rows]:
        table.add_row(*("NULL" if v is None else str(v) for v in row))
    console.print(table)
    more = f" (showing {max_rows})" if len(result.rows) > max_rows else ""
    console.print(f"{len(result.rows)} rows{more} in {elapsed * 1000:.1f} ms on {settings.backend}")
