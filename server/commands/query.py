"""`rlqopt query`: run one SQL statement on the configured engine and show result and time."""

from __future__ import annotations

import time
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from rlqopt.connectors import ConnectorError, Settings, connect
from rlqopt.server.commands.engine_options import Backend, Database, Dsn, engine_overrides, require_duckdb_file
from rlqopt.server.commands.errors import cli_error

console = Console()


def query(
    sql_text: Annotated[str, typer.Argument(metavar="SQL", help="The statement to run.")],
    backend: Backend = None,
    database: Database = None,
    dsn: Dsn = None,
    max_rows: Annotated[int, typer.Option(help="Rows to print.")] = 20,
) -> None:
    """Run SQL and print the result and the wall time."""
    try:
        settings = Settings(**engine_overrides(backend, database, dsn))  # type: ignore[arg-type]
        require_duckdb_file(settings)
        conn = connect(settings)
        start = time.perf_counter()
        result = conn.fetch(sql_text)
        elapsed = time.perf_counter() - start
        conn.close()
    except ConnectorError as exc:
        raise cli_error(console, exc) from None
    table = Table(*result.columns)
    for row in result.rows[:max_rows]:
        table.add_row(*("NULL" if v is None else str(v) for v in row))
    console.print(table)
    more = f" (showing {max_rows})" if len(result.rows) > max_rows else ""
    console.print(f"{len(result.rows)} rows{more} in {elapsed * 1000:.1f} ms on {settings.backend}")
