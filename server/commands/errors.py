"""How a command reports a failure it expected (bad input, an unreachable engine): one red line, exit status 2.

Status 2 (not a traceback's 1) lets scripts tell a refused request from a crash.
"""

from __future__ import annotations

import typer
from rich.console import Console


def cli_error(console: Console, message: object) -> typer.Exit:
    """Print `message` as the command's error and return the Exit to raise (`raise cli_error(...) from None`)."""
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(2)
