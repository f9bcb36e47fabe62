"""`rlqopt bench ...`: the benchmark harness from the command line (a thin front for the bench/ scripts)."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from rlqopt.optimizer.cost_models import COST_MODELS
from rlqopt.optimizer.enumerators import ENUMERATORS
from rlqopt.server.commands.errors import cli_error

app = typer.Typer(help="Benchmarks: each prints a table and writes Markdown, CSV and PNG under docs/results/.")


class Workload(StrEnum):
    job = "job"
    tpch = "tpch"
    all = "all"


@app.command("plans")
def plans(
    workload: Annotated[Workload, typer.Option(help="job (synthetic IMDB), tpch, or all.")] = Workload.all,
    cost_model: Annotated[
        list[str] | None,
        typer.Option("--cost-model", help=f"Repeatable; one of {', '.join(COST_MODELS)} (default all)."),
    ] = None,
    enumerator: Annotated[
        list[str] | None,
        typer.Option("--enumerator", help=f"Repeatable; one of {', '.join(ENUMERATORS)} (default all)."),
    ] = None,
    sf: Annotated[float, typer.Option(help="Scale factor of the generated data.")] = 0.01,
    repeats: Annotated[int, typer.Option(help="Planning runs per cell (median time kept).")] = 3,
    limit: Annotated[int | None, typer.Option(help="Only the first N queries of each workload.")] = None,
    out: Annotated[Path | None, typer.Option(help="Output directory (default docs/results).")] = None,
    pg_dsn: Annotated[
        str | None, typer.Option(help="PostgreSQL server DSN: also price each plan with the engine's EXPLAIN cost.")
    ] = None,
) -> None:
    """Classical enumerators against exhaustive DP: relative plan cost and planning time (bench/plans.py)."""
    try:
        from rlqopt.bench import plans as bench_plans
    except ModuleNotFoundError as e:  # the reports' plotting comes with the [bench] extra
        raise cli_error(Console(stderr=True), f"{e.name} is missing: pip install 'rlqopt[bench]'") from None

    argv = ["--workload", workload.value, "--sf", str(sf), "--repeats", str(repeats)]
    for name in cost_model or []:
        if name not in COST_MODELS:
            raise typer.BadParameter(f"unknown cost model {name!r}; choose from {', '.join(COST_MODELS)}")
        argv += ["--cost-model", name]
    for name in enumerator or []:
        if name not in ENUMERATORS:
            raise typer.BadParameter(f"unknown enumerator {name!r}; choose from {', '.join(ENUMERATORS)}")
        argv += ["--enumerator", name]
    if limit:
        argv += ["--limit", str(limit)]
    if out:
        argv += ["--out", str(out)]
    if pg_dsn:
        argv += ["--pg-dsn", pg_dsn]
    raise typer.Exit(bench_plans.main(argv))
