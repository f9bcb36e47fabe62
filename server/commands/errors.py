"""How a command reports a failure it expected (bad input, an unreachable engine): one red line, exit status 2.

Status 2 (not a traceback's 1) lets scripts tell a refused request from a crash. The message is printed
as plain text (a file name may hold rich markup such as ``[x]``) and never wrapped, so it stays one line.
"""

from __future__ import annotations

import typer
from rich.console import Console
from rich.text import Text


def cli_error(console: Console, message: object) -> typer.Exit:
    """Print `message` as the command's error and return the Exit to raise (`raise cli_error(...) from None`)."""
    console.print(Text.assemble(("error:", "red"), f" {message}"), soft_wrap=True)
    return typer.Exit(2)
