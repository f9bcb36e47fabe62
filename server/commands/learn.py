"""`rlqopt train` and `rlqopt plan`: train the DQ learned join optimizer on a workload, and plan with it.

A workload is the user's own (`rlqopt workload import`, or captured by the proxy) or a benchmark's: job
(the IMDB tables, from `rlqopt workload imdb-synth` or the real IMDB CSVs) or tpch (`rlqopt workload
tpch-data`). Its data must be loaded in the database trained against. The schema the featurizer uses is
read from that database, so a model refuses to plan on a database with a different schema.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import sqlglot
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
from rich.table import Table

from rlqopt.connectors import Connector, ConnectorError, Settings, connect
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.optimizer.api import default_estimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.latency import LatencyConfig
from rlqopt.optimizer.learned import TrainConfig
from rlqopt.optimizer.model_store import load_served
from rlqopt.optimizer.plan import Plan, render
from rlqopt.optimizer.rewrite import apply_plans, find_blocks
from rlqopt.optimizer.training.pipeline import train_model
from rlqopt.optimizer.training.request import MissingTablesError, RequestError, TrainingRequest
from rlqopt.optimizer.training.workload import Workload
from rlqopt.rl import ModelLoadError
from rlqopt.server.active_model import directory_choice
from rlqopt.server.commands.engine_options import Backend, Dsn, engine_overrides, require_duckdb_file
from rlqopt.server.workloads.resolve import BUILTIN, UnknownWorkloadError, resolve_workload

console = Console()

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


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console
    )


class BarProgress:
    """`optimizer.training.pipeline.Progress` as rich progress bars, one per phase."""

    def __init__(self, progress: Progress) -> None:
        self.progress = progress
        self.task: TaskID | None = None

    def phase(self, name: str, total: int) -> None:
        self.task = self.progress.add_task(name, total=total)

    def advance(self) -> None:
        if self.task is not None:
            self.progress.advance(self.task)


def train(
    workload: Annotated[
        str, typer.Option(help="A stored workload (`rlqopt workload list`), or job (IMDB tables) or tpch (TPC-H).")
    ] = "job",
    cost_model: Annotated[
        str, typer.Option(help="cm1, cm2 or cm3 (or cout): minimised, or pre-trained on for --objective latency.")
    ] = "cm1",
    objective: Annotated[
        str, typer.Option(help="cost (the cost model) or latency (pre-train on it, fine-tune on measured runs).")
    ] = "cost",
    split: Annotated[
        str,
        typer.Option(
            help="none (train on every query), random (a fifth of the templates held out; job: its 90/23 split; "
            "tpch: held-out parameters) or cv (4 folds of templates)."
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
    latency_rounds: Annotated[int, typer.Option(help="latency: rounds of executing plans and fine-tuning.")] = 1,
    latency_plans: Annotated[
        int, typer.Option(help="latency: plans per training query and round (the model's own, then epsilon walks).")
    ] = 3,
    latency_repeats: Annotated[int, typer.Option(help="latency: runs per plan (the median counts).")] = 3,
    latency_timeout: Annotated[
        float, typer.Option(help="latency: seconds per execution before it is cancelled.")
    ] = 10.0,
    latency_updates: Annotated[int, typer.Option(help="latency: gradient steps per fine-tuning round.")] = 500,
    latency_queries: Annotated[
        int | None, typer.Option(help="latency: execute plans of only the first N training queries.")
    ] = None,
    latency_arms: Annotated[
        bool, typer.Option(help="latency, PostgreSQL: run each hint-set arm of the training queries; learn which wins.")
    ] = True,
    correct_cardinalities: Annotated[
        bool, typer.Option(help="latency: fit a cardinality correction from EXPLAIN ANALYZE of the native plans.")
    ] = True,
    time_budget: Annotated[
        float | None, typer.Option(help="latency: seconds for the phases that run training queries, shared among them.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Model directory (default: RLQOPT_MODELS_DIR/dq-<workload>-<cm>-<split>).")
    ] = None,
    backend: Backend = None,
    database: Database = None,
    dsn: Dsn = None,
    jobs_dsn: Annotated[
        str | None, typer.Option("--jobs-dsn", help="PostgreSQL of rlqopt's tables, where stored workloads are.")
    ] = None,
) -> None:
    """Train a DQ model on the training split, report held-out cost (and latency) against DPccp, and save it."""
    try:
        config = TrainConfig(
            gamma=gamma, epsilon=epsilon, episodes=episodes, hidden=tuple(int(w) for w in hidden.split(",")),
            updates=updates, refine_rounds=refine_rounds, seed=seed, completion=completion,  # type: ignore[arg-type]
        )  # fmt: skip
        latency = LatencyConfig(
            rounds=latency_rounds, plans_per_query=latency_plans, repeats=latency_repeats,
            timeout_s=latency_timeout, updates=latency_updates, seed=seed, arms=latency_arms,
            correct_cardinalities=correct_cardinalities, time_budget_s=time_budget,
        )  # fmt: skip
        request = TrainingRequest(
            workload=workload, cost_model=cost_model, objective=objective, split=split, fold=fold,  # type: ignore[arg-type]
            train_queries=train_queries, cardinality_features=cardinality_features, train=config,
            latency=latency, latency_queries=latency_queries,
        )  # fmt: skip
    except RequestError as exc:
        raise typer.BadParameter(str(exc), param_hint=f"--{exc.option}") from None
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    overrides = engine_overrides(backend, database, dsn) | ({"jobs_dsn": jobs_dsn} if jobs_dsn else {})
    settings = Settings(**overrides)  # type: ignore[arg-type]
    try:
        chosen = _workload(workload, sf, settings)
    except UnknownWorkloadError as exc:
        raise typer.BadParameter(str(exc), param_hint="--workload") from None
    except ConnectorError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    try:
        conn = open_connector(backend, database, dsn)
        _check_schema(chosen, conn)
    except (ConnectorError, MissingTablesError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    try:
        with _progress() as bars:
            learned = train_model(conn, chosen, request, BarProgress(bars))
    except RequestError as exc:
        raise typer.BadParameter(str(exc), param_hint=f"--{exc.option}") from None
    except (ValueError, ConnectorError) as exc:  # the tables are missing, or a plan could not be measured
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    if workload == "tpch":
        learned.metrics["sf"] = sf  # the query parameters depend on it
    name = learned.cost_model.name if objective == "cost" else f"latency-{learned.cost_model.name}"
    target = out or settings.models_dir / f"dq-{workload}-{name}-{split}"
    learned.save(target)
    table = Table("metric", "value", title=f"DQ on {workload}, {name}, split {split}")
    for key, value in learned.metrics.items():
        table.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
    console.print(table)
    console.print(f"model saved to {target}")


def _workload(name: str, sf: float, settings: Settings) -> Workload:
    """The workload called `name`: a benchmark, or one stored in rlqopt's tables in the job database of `settings`
    (as `rlqopt workload import` with the same options wrote it)."""
    if name in BUILTIN:
        return resolve_workload(name, None, sf=sf)
    from rlqopt.server.commands.user_workloads import open_store

    store = open_store(settings)
    try:
        return resolve_workload(name, store)
    finally:
        store.close()


def _check_schema(workload: Workload, conn: Connector) -> None:
    """Refuse a database whose tables changed shape since the workload was taken on it."""
    from rlqopt.connectors.fingerprint import schema_fingerprint

    here = schema_fingerprint(conn)
    if workload.schema_fingerprint and workload.schema_fingerprint != here:
        raise MissingTablesError(
            f"workload {workload.name!r} was taken on a schema with fingerprint {workload.schema_fingerprint}, this "
            f"database's is {here}: its tables changed shape; import it again (`rlqopt workload import --replace`)"
        )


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
        choice = directory_choice(model_dir, conn)
        served = load_served(model_dir, conn)
    except (ConnectorError, ModelLoadError, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    read = dialect or conn.dialect
    try:
        statement = sqlglot.parse_one(sql_text, read=read)
    except (sqlglot.errors.ParseError, ValueError) as exc:
        console.print(f"[red]error:[/red] cannot parse the query: {str(exc).splitlines()[0]}")
        raise typer.Exit(2) from None
    estimator = choice.estimator or default_estimator(conn)  # as the proxy plans: corrected sizes if it has them
    planner = served.planner
    learned = planner.model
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
