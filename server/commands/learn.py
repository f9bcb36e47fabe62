"""`rlqopt train` and `rlqopt plan`: train the DQ learned join optimizer on a workload, and plan with it.

The data the model is trained against must already be loaded: the IMDB tables
for JOB (`rlqopt workload imdb-synth` or the real IMDB CSVs), the TPC-H tables
for tpch (`rlqopt workload tpch-data`). The schema the
featurizer uses is read from that database, so a model refuses to plan on a
database with a different schema.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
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
from optimizer.extract import ColumnsOf
from optimizer.featurize import Schema
from optimizer.graph import QueryGraph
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
from server.commands.engine_options import Backend, Dsn, require_duckdb_file

console = Console()

WORKLOADS = ("job", "tpch")
TPCH_FOLDS = 4  # as many as JOB's, so `--fold` (and the API's fold field) means the same range for both

Database = Annotated[Path | None, typer.Option(help="DuckDB file holding the workload's tables.")]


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
    require_duckdb_file(settings)
    return DuckDBConnector(settings.duckdb_path, read_only=True)  # planning only reads; others may hold the file


@dataclass(frozen=True)
class WorkloadSplit:
    """A workload's query graphs (largest reorderable block of each query) and the names trained and held out."""

    graphs: dict[str, QueryGraph]
    train: list[str]
    test: list[str]


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console
    )


def _fold_error(fold: int, folds: int) -> typer.BadParameter:
    return typer.BadParameter(f"fold must lie in 0..{folds - 1}, got {fold}", param_hint="--fold")


def _job_split(columns_of: ColumnsOf, split: str, fold: int) -> WorkloadSplit:
    from workloads.job.queries import load_queries
    from workloads.job.splits import standard_folds, standard_split

    if split == "random":
        chosen = standard_split()
    else:
        folds = standard_folds()
        if not 0 <= fold < len(folds):
            raise _fold_error(fold, len(folds))
        chosen = folds[fold]
    graphs = {name: query_graph(sql, "postgres", columns_of) for name, sql in load_queries().items()}
    return WorkloadSplit(graphs, chosen.train, chosen.test)


def _tpch_split(columns_of: ColumnsOf, split: str, fold: int, sf: float) -> WorkloadSplit:
    """random: the same templates with fresh parameters; cv: the held-out fold's templates are never trained on."""
    from workloads.tpch.training import (
        TEST_PER_TEMPLATE,
        TEST_SEED,
        TRAIN_PER_TEMPLATE,
        TRAIN_SEED,
        plannable_templates,
        template_folds,
        tpch_graphs,
    )

    if split == "cv" and not 0 <= fold < TPCH_FOLDS:
        raise _fold_error(fold, TPCH_FOLDS)
    templates = plannable_templates(columns_of, sf)
    train = tpch_graphs(columns_of, templates, TRAIN_PER_TEMPLATE, TRAIN_SEED, sf, "train")
    test = tpch_graphs(columns_of, templates, TEST_PER_TEMPLATE, TEST_SEED, sf, "test")
    held_out = set(template_folds(templates, TPCH_FOLDS)[fold]) if split == "cv" else set()
    train_names = [n for n, (t, _) in train.items() if t not in held_out]
    test_names = [n for n, (t, _) in test.items() if split == "random" or t in held_out]
    graphs = {n: g for n, (_, g) in {**train, **test}.items()}
    return WorkloadSplit(graphs, train_names, test_names)


def _workload_split(workload: str, columns_of: ColumnsOf, split: str, fold: int, sf: float) -> WorkloadSplit:
    return _job_split(columns_of, split, fold) if workload == "job" else _tpch_split(columns_of, split, fold, sf)


def train(
    workload: Annotated[str, typer.Option(help="job (IMDB tables) or tpch (TPC-H tables).")] = "job",
    cost_model: Annotated[str, typer.Option(help="cm1, cm2 or cm3 (or cout).")] = "cm1",
    split: Annotated[
        str,
        typer.Option(
            help="random (job: the 90/23 split; tpch: held-out parameters) or cv (4-fold; tpch: over templates)."
        ),
    ] = "random",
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
    sf: Annotated[float, typer.Option(help="tpch: the scale factor the query parameters are drawn for.")] = 0.01,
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
    if workload not in WORKLOADS:
        expected = ", ".join(WORKLOADS)
        raise typer.BadParameter(f"unknown workload {workload!r}; expected one of {expected}", param_hint="--workload")
    if split not in ("random", "cv"):
        raise typer.BadParameter(f"split must be 'random' or 'cv', got {split!r}", param_hint="--split")
    if sf <= 0:
        raise typer.BadParameter(f"sf must be > 0, got {sf}", param_hint="--sf")
    try:
        conn = open_connector(backend, database, dsn)
    except ConnectorError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    estimator = TextbookEstimator(conn)
    schema = Schema.from_catalog(conn.tables(), estimator.catalog)
    try:
        chosen = _workload_split(workload, estimator.catalog.columns, split, fold, sf)
    except ValueError as exc:  # a query names a table or column the database lacks
        console.print(f"[red]error:[/red] the database does not hold the {workload} tables: {exc}")
        raise typer.Exit(2) from None
    graphs, test_names = chosen.graphs, chosen.test
    train_names = chosen.train[:train_queries] if train_queries else chosen.train
    featurizer = featurizer_for(schema, graphs.values(), cardinality_block=cardinality_features)
    with _progress() as progress:
        used = [*train_names, *test_names]
        task = progress.add_task("statistics", total=len(used))
        contexts = {}
        for name in used:
            contexts[name] = PlanningContext(graphs[name], estimator)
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
    if workload == "tpch":
        learned.metrics["sf"] = sf  # the query parameters depend on it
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
