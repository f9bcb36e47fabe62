"""`rlqopt train` and `rlqopt plan`: train the DQ learned join optimizer on a workload, and plan with it.

The data the model is trained against (the IMDB tables for JOB) must already
be loaded: `rlqopt workload imdb-synth` or the real IMDB CSVs. The schema the
featurizer uses is read from that database, so a model refuses to plan on a
database with a different schema.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import sqlglot
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from connectors import Connector, ConnectorError, Settings, connect
from connectors.duckdb import DuckDBConnector
from optimizer.cardinality import TextbookEstimator
from optimizer.context import PlanningContext
from optimizer.cost_models import get_cost_model, plan_cost
from optimizer.enumerators import enumerate_plan
from optimizer.featurize import Schema
from optimizer.learned import (
    LearnedModel,
    LearnedPlanner,
    TrainConfig,
    featurizer_for,
    fit,
    geometric_mean,
    query_graph,
    refine,
    relative_costs,
    sample_workload,
)
from optimizer.model_store import featurizer_of
from optimizer.plan import Plan, render
from optimizer.rewrite import apply_plans, find_blocks
from rl import ModelLoadError

console = Console()

Backend = Annotated[str | None, typer.Option(help="postgres or duckdb (default: RLQOPT_BACKEND).")]
Database = Annotated[Path | None, typer.Option(help="DuckDB file holding the workload's tables.")]
Dsn = Annotated[str | None, typer.Option(help="PostgreSQL DSN (default: RLQOPT_PG_DSN).")]


def open_connector(backend: str | None, database: Path | None, dsn: str | None) -> Connector:
    """The engine holding the workload's data; a missing DuckDB file is a clear error, not an empty database."""
    overrides: dict[str, object] = {}
    if database:
        overrides.update(backend="duckdb", duckdb_path=database)
    if dsn:
        overrides.update(backend="postgres", pg_dsn=dsn)
    if backend:
        overrides["backend"] = backend
    settings = Settings(**overrides)  # type: ignore[arg-type]
    if settings.backend == "postgres":
        return connect(settings)
    if not Path(settings.duckdb_path).exists():
        raise ConnectorError(
            f"DuckDB file {settings.duckdb_path} does not exist (load the workload first, or pass --database)"
        )
    return DuckDBConnector(settings.duckdb_path, read_only=True)  # planning only reads; others may hold the file


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console
    )


def _workload_queries(workload: str, split: str, fold: int) -> tuple[dict[str, str], list[str], list[str]]:
    if workload != "job":
        raise typer.BadParameter(
            f"unknown workload {workload!r}; this command trains on 'job'", param_hint="--workload"
        )
    from workloads.job.queries import load_queries
    from workloads.job.splits import standard_folds, standard_split

    queries = load_queries()
    if split == "random":
        chosen = standard_split()
    elif split == "cv":
        folds = standard_folds()
        if not 0 <= fold < len(folds):
            raise typer.BadParameter(f"fold must lie in 0..{len(folds) - 1}, got {fold}", param_hint="--fold")
        chosen = folds[fold]
    else:
        raise typer.BadParameter(f"split must be 'random' or 'cv', got {split!r}", param_hint="--split")
    return queries, chosen.train, chosen.test


def train(
    workload: Annotated[str, typer.Option(help="Workload to train on.")] = "job",
    cost_model: Annotated[str, typer.Option(help="cm1, cm2 or cm3 (or cout).")] = "cm1",
    split: Annotated[str, typer.Option(help="random (the 90/23 split) or cv (4-fold).")] = "random",
    fold: Annotated[int, typer.Option(help="CV fold to hold out (with --split cv).")] = 0,
    train_queries: Annotated[int | None, typer.Option(help="Use only the first N training queries.")] = None,
    epsilon: Annotated[float, typer.Option(help="Exploration rate of sample(G, epsilon).")] = 0.1,
    gamma: Annotated[float, typer.Option(help="Discount of the Bellman targets.")] = 1.0,
    episodes: Annotated[int, typer.Option(help="Sampling walks per training query.")] = 3,
    updates: Annotated[int, typer.Option(help="Gradient steps.")] = 2000,
    completion: Annotated[
        str, typer.Option(help="Cost-to-go of the remainder: left_deep (the thesis) or zigzag DP.")
    ] = "zigzag",
    refine_rounds: Annotated[int, typer.Option(help="Rounds of labelling the planner's own states.")] = 1,
    cardinality_features: Annotated[
        bool, typer.Option(help="Add the (non-thesis) log-cardinality block to the features.")
    ] = True,
    hidden: Annotated[str, typer.Option(help="Hidden layer widths, comma-separated.")] = "128,64",
    seed: Annotated[int, typer.Option(help="Seed for sampling and training.")] = 0,
    out: Annotated[Path | None, typer.Option(help="Model directory (default: data/models/dq-<workload>-<cm>).")] = None,
    backend: Backend = None,
    database: Database = None,
    dsn: Dsn = None,
) -> None:
    """Train a DQ model on the training split, report held-out cost against exhaustive DP, and save it."""
    try:
        model = get_cost_model(cost_model)
        widths = tuple(int(w) for w in hidden.split(","))
        config = TrainConfig(
            gamma=gamma, epsilon=epsilon, episodes=episodes, hidden=widths, updates=updates,
            refine_rounds=refine_rounds, seed=seed, completion=completion,  # type: ignore[arg-type]
        )  # fmt: skip
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    queries, train_names, test_names = _workload_queries(workload, split, fold)
    train_names = train_names[:train_queries] if train_queries else train_names
    try:
        conn = open_connector(backend, database, dsn)
    except ConnectorError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    estimator = TextbookEstimator(conn)
    schema = Schema.from_catalog(conn.tables(), estimator.catalog)
    graphs = {name: query_graph(sql, "postgres", estimator.catalog.columns) for name, sql in queries.items()}
    featurizer = featurizer_for(schema, graphs.values(), cardinality_block=cardinality_features)
    with _progress() as progress:
        task = progress.add_task("statistics", total=len(graphs))
        contexts = {}
        for name, graph in graphs.items():
            contexts[name] = PlanningContext(graph, estimator)
            progress.advance(task)
        task = progress.add_task(f"sample(G, ε={epsilon})", total=len(train_names))
        samples = sample_workload(
            {n: contexts[n] for n in train_names}, model, featurizer, epsilon, episodes, seed,
            lambda _: progress.advance(task), completion=config.completion,
        )  # fmt: skip
        task = progress.add_task("training", total=updates)
        learned = fit(samples.values(), featurizer, model, config, lambda _step, _loss: progress.advance(task))
        if config.refine_rounds:
            train_contexts = {n: contexts[n] for n in train_names}
            label = progress.add_task("refine: label planner states", total=len(train_names) * config.refine_rounds)
            task = progress.add_task("refine: training", total=(updates // 2) * config.refine_rounds)
            learned, samples = refine(
                learned, samples, train_contexts,
                lambda _: progress.advance(label), lambda _step, _loss: progress.advance(task),
            )  # fmt: skip
        task = progress.add_task("held-out evaluation", total=len(test_names))
        planner = LearnedPlanner(learned)
        ratios = {}
        for name in test_names:
            ratios.update(relative_costs(planner, {name: contexts[name]}))
            progress.advance(task)
    values = list(ratios.values())
    learned.metrics.update(
        workload=workload, split=split, fold=fold if split == "cv" else None, test_queries=len(test_names),
        heldout_geomean_vs_dpccp=geometric_mean(values), heldout_max_vs_dpccp=max(values),
        heldout_median_vs_dpccp=float(np.median(values)),
    )  # fmt: skip
    target = out or Settings().data_dir / "models" / f"dq-{workload}-{model.name}-{split}"
    learned.save(target)
    table = Table("metric", "value", title=f"DQ on {workload}, {model.name}, split {split}")
    for key, value in learned.metrics.items():
        table.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
    console.print(table)
    console.print(f"model saved to {target}")


def plan(
    sql_text: Annotated[str, typer.Argument(metavar="SQL", help="The query to plan.")],
    model_dir: Annotated[Path, typer.Option("--model", help="A directory written by `rlqopt train`.")],
    dialect: Annotated[str | None, typer.Option(help="SQL dialect of the query (default: the engine's).")] = None,
    backend: Backend = None,
    database: Database = None,
    dsn: Dsn = None,
) -> None:
    """Plan every reorderable block of a query with a trained model; print the plan, its cost and the SQL."""
    try:
        conn = open_connector(backend, database, dsn)
        featurizer = featurizer_of(model_dir, conn)
        learned = LearnedModel.load(model_dir, featurizer)
    except (ConnectorError, ModelLoadError, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    read = dialect or conn.dialect
    try:
        statement = sqlglot.parse_one(sql_text, read=read)
    except (sqlglot.errors.ParseError, ValueError) as exc:
        console.print(f"[red]error:[/red] cannot parse the query: {str(exc).splitlines()[0]}")
        raise typer.Exit(2) from None
    estimator = TextbookEstimator(conn)
    planner = LearnedPlanner(learned)
    planned, report = [], []
    for found in find_blocks(statement, estimator.catalog.columns):
        block = found.block
        if block is None or block.graph.n < 2 or len(block.graph.components()) > 1:
            reason = found.reason if block is None else "fewer than 2 relations or a disconnected join graph"
            report.append({"block": found.select.sql(read)[:60], "planned": False, "reason": reason})
            continue
        ctx = PlanningContext(block.graph, estimator)
        result = planner.plan(ctx)
        best: Plan = enumerate_plan("dpccp", ctx, learned.cost_model).plan
        report.append({
            "relations": block.graph.n, "plan": render(result.plan, block.graph),
            "cost": plan_cost(result.plan, learned.cost_model, ctx),
            "dpccp_cost": plan_cost(best, learned.cost_model, ctx), "planning_ms": 1000 * result.planning_s,
        })  # fmt: skip
        planned.append((block, result.plan))
    if not planned:
        console.print("[yellow]nothing to reorder:[/yellow] " + "; ".join(str(r.get("reason")) for r in report))
        raise typer.Exit(1)
    console.print_json(json.dumps({"cost_model": learned.cost_model.name, "blocks": report}))
    console.print(apply_plans(statement, planned, conn.dialect), soft_wrap=True, markup=False, highlight=False)
