"""The training pipeline of the DQ learned join optimizer, callable by `rlqopt train` and by the training job.

One function, `train_model`, takes an open connector, a `TrainingRequest`, a progress sink and a
stop predicate, and returns the trained model with its held-out metrics. The CLI shows the
progress as bars; the job turns it into events, and its stop predicate is the job's cancel flag,
checked between steps (every query sampled, every gradient step, every execution). Keeping the
pipeline here rather than in the CLI command is what lets the worker train in-process on the
connector it already holds, the only way under `rlqopt serve --backend duckdb`, where the serving
process holds the DuckDB file.

The data must already be loaded: the IMDB tables for job, the TPC-H tables for tpch. The schema the
featurizer uses is read from that database, so a model refuses to plan on a different schema.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from connectors import Connector
from optimizer.cardinality import TextbookEstimator
from optimizer.context import PlanningContext
from optimizer.cost_models import get_cost_model
from optimizer.extract import ColumnsOf
from optimizer.featurize import Schema
from optimizer.graph import QueryGraph
from optimizer.latency import LatencyConfig, LatencyQuery, compare, fine_tune, latency_metrics
from optimizer.learned import (
    LearnedModel,
    LearnedPlanner,
    QuerySamples,
    TrainConfig,
    featurizer_for,
    fit,
    geometric_mean,
    query_graph,
    refine,
    relative_costs,
    sample_workload,
)

WORKLOADS = ("job", "tpch")
TPCH_FOLDS = 4  # as many as JOB's, so a fold means the same range for both
Objective = Literal["cost", "latency"]


class RequestError(ValueError):
    """A training option is invalid; ``option`` names it (the CLI's flag without dashes, the API's field)."""

    def __init__(self, option: str, message: str) -> None:
        super().__init__(message)
        self.option = option


class MissingTablesError(ValueError):
    """The workload's queries name a table or column the database lacks: its data is not loaded."""


class TrainingStopped(Exception):
    """The stop predicate said stop; raised between steps, nothing is saved."""


@dataclass(frozen=True)
class TrainingRequest:
    """Everything `train_model` needs besides the database; the CLI flags and the API body map onto it."""

    workload: str = "job"
    cost_model: str = "cm1"  # what the planner minimises, or (objective latency) what it is pre-trained on
    objective: Objective = "cost"
    split: str = "random"
    fold: int = 0
    train_queries: int | None = None
    sf: float = 0.01  # tpch: the scale factor the query parameters are drawn for
    cardinality_features: bool = True
    train: TrainConfig = field(default_factory=TrainConfig)
    latency: LatencyConfig = field(default_factory=LatencyConfig)
    latency_queries: int | None = None  # objective latency: execute plans of only the first N training queries

    def __post_init__(self) -> None:
        if self.workload not in WORKLOADS:
            raise RequestError(
                "workload", f"unknown workload {self.workload!r}; expected one of {', '.join(WORKLOADS)}"
            )
        if self.split not in ("random", "cv"):
            raise RequestError("split", f"split must be 'random' or 'cv', got {self.split!r}")
        if self.objective not in ("cost", "latency"):
            raise RequestError("objective", f"objective must be 'cost' or 'latency', got {self.objective!r}")
        if self.sf <= 0:
            raise RequestError("sf", f"sf must be > 0, got {self.sf}")
        try:
            get_cost_model(self.cost_model)
        except ValueError as exc:
            raise RequestError("cost-model", str(exc)) from None

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["train"] = self.train.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainingRequest:
        train = dict(data["train"])
        train["hidden"] = tuple(train["hidden"])
        return cls(**{**data, "train": TrainConfig(**train), "latency": LatencyConfig(**data["latency"])})


class Progress(Protocol):
    """Where `train_model` reports: a phase with the number of steps it has, then one call per step."""

    def phase(self, name: str, total: int) -> None: ...

    def advance(self) -> None: ...


class ThrottledProgress:
    """A `Progress` that emits (kind, data) records: each phase start, then at most one "progress" per interval."""

    def __init__(self, emit: Callable[[str, dict[str, Any]], None], interval_s: float = 1.0) -> None:
        self.emit = emit
        self.interval_s = interval_s
        self.name, self.total, self.done, self._last = "", 0, 0, 0.0

    def phase(self, name: str, total: int) -> None:
        self.name, self.total, self.done, self._last = name, total, 0, time.monotonic()
        self.emit("phase", {"phase": name, "total": total})

    def advance(self) -> None:
        self.done += 1
        now = time.monotonic()
        if self.done == self.total or now - self._last >= self.interval_s:
            self._last = now
            self.emit("progress", {"phase": self.name, "done": self.done, "total": self.total})


@dataclass(frozen=True)
class WorkloadSplit:
    """A workload's queries (SQL in ``dialect``) and graphs (largest reorderable block), trained and held out."""

    sql: dict[str, str]
    graphs: dict[str, QueryGraph]
    train: list[str]
    test: list[str]
    dialect: str = "postgres"


def _fold_error(fold: int, folds: int) -> RequestError:
    return RequestError("fold", f"fold must lie in 0..{folds - 1}, got {fold}")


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
    sql = load_queries()
    graphs = {name: query_graph(text, "postgres", columns_of) for name, text in sql.items()}
    return WorkloadSplit(sql, graphs, chosen.train, chosen.test)


def _tpch_split(columns_of: ColumnsOf, split: str, fold: int, sf: float) -> WorkloadSplit:
    """random: the same templates with fresh parameters; cv: the held-out fold's templates are never trained on."""
    from workloads.tpch.training import (
        TEST_PER_TEMPLATE,
        TEST_SEED,
        TRAIN_PER_TEMPLATE,
        TRAIN_SEED,
        named_queries,
        plannable_templates,
        template_folds,
    )

    if split == "cv" and not 0 <= fold < TPCH_FOLDS:
        raise _fold_error(fold, TPCH_FOLDS)
    templates = plannable_templates(columns_of, sf)
    held_out = set(template_folds(templates, TPCH_FOLDS)[fold]) if split == "cv" else set()
    trained = named_queries(templates, TRAIN_PER_TEMPLATE, TRAIN_SEED, sf, "train")
    tested = named_queries(templates, TEST_PER_TEMPLATE, TEST_SEED, sf, "test")
    sql = {name: q.sql for name, q in (trained | tested).items()}
    train = [name for name, q in trained.items() if q.template not in held_out]
    test = [name for name, q in tested.items() if split == "random" or q.template in held_out]
    graphs = {name: query_graph(text, "postgres", columns_of) for name, text in sql.items()}
    return WorkloadSplit(sql, graphs, train, test)


def workload_split(request: TrainingRequest, columns_of: ColumnsOf) -> WorkloadSplit:
    """The request's queries, planned against the database's catalog."""
    try:
        if request.workload == "job":
            return _job_split(columns_of, request.split, request.fold)
        return _tpch_split(columns_of, request.split, request.fold, request.sf)
    except RequestError:
        raise
    except ValueError as exc:
        raise MissingTablesError(f"the database does not hold the {request.workload} tables: {exc}") from None


def _ticker(progress: Progress, should_stop: Callable[[], bool]) -> Callable[..., None]:
    """A step callback for the learned-optimizer loops: advance the bar, then stop if asked."""

    def tick(*_: Any) -> None:
        progress.advance()
        if should_stop():
            raise TrainingStopped

    return tick


def train_model(
    connector: Connector,
    request: TrainingRequest,
    progress: Progress,
    should_stop: Callable[[], bool] = lambda: False,
) -> LearnedModel:
    """Train on the request's training split and evaluate on the held-out queries.

    Every model is trained on the cost model first; objective latency then fine-tunes it on measured
    executions (`optimizer.latency`). The metrics (``model.metrics``) always hold the held-out cost
    relative to DPccp, and for latency also the held-out measured latency against the engine's own
    plans and against the cost-model-only model. Raises TrainingStopped when ``should_stop`` turns true.
    """
    tick = _ticker(progress, should_stop)
    model, config = get_cost_model(request.cost_model), request.train
    estimator = TextbookEstimator(connector)
    schema = Schema.from_catalog(connector.tables(), estimator.catalog)
    columns_of = estimator.catalog.columns
    chosen = workload_split(request, columns_of)
    graphs, test_names = chosen.graphs, chosen.test
    train_names = chosen.train[: request.train_queries] if request.train_queries else chosen.train
    featurizer = featurizer_for(schema, graphs.values(), cardinality_block=request.cardinality_features)
    used = [*train_names, *test_names]
    progress.phase("statistics", len(used))
    contexts = {}
    for name in used:
        contexts[name] = PlanningContext(graphs[name], estimator)
        tick()
    progress.phase(f"sample(G, ε={config.epsilon})", len(train_names))
    train_contexts = {n: contexts[n] for n in train_names}
    samples = sample_workload(
        train_contexts, model, featurizer, config.epsilon, config.episodes, config.seed, tick,
        completion=config.completion,
    )  # fmt: skip
    progress.phase("training", config.updates)
    learned = fit(samples.values(), featurizer, model, config, tick)
    if config.refine_rounds:
        progress.phase("refine", (len(train_names) + config.updates // 2) * config.refine_rounds)
        learned, samples = refine(learned, samples, train_contexts, tick, tick)
    metrics: dict[str, Any] = {}
    if request.objective == "latency":
        learned, metrics = _fine_tune_on_latency(
            connector, columns_of, request, chosen, train_names, contexts, learned, samples, progress, tick
        )
    progress.phase("held-out evaluation", len(test_names))
    planner = LearnedPlanner(learned)
    ratios = {}
    for name in test_names:
        ratios.update(relative_costs(planner, {name: contexts[name]}))
        tick()
    values = list(ratios.values())
    learned.metrics.update(
        workload=request.workload, objective=request.objective, split=request.split,
        fold=request.fold if request.split == "cv" else None, test_queries=len(test_names),
        heldout_geomean_vs_dpccp=geometric_mean(values), heldout_max_vs_dpccp=max(values),
        heldout_median_vs_dpccp=float(np.median(values)), **metrics,
    )  # fmt: skip
    if request.workload == "tpch":
        learned.metrics["sf"] = request.sf  # the query parameters depend on it
    return learned


def _fine_tune_on_latency(
    connector: Connector,
    columns_of: ColumnsOf,
    request: TrainingRequest,
    chosen: WorkloadSplit,
    train_names: list[str],
    contexts: dict[str, PlanningContext],
    pretrained: LearnedModel,
    samples: dict[str, QuerySamples],
    progress: Progress,
    tick: Callable[..., None],
) -> tuple[LearnedModel, dict[str, Any]]:
    """Fine-tune ``pretrained`` on executions of the training queries; measure both models on the held-out ones.

    ``columns_of`` is the catalog `train_model` already read, so rendering plans asks the database nothing again.
    """
    config = request.latency

    def prepared(names: list[str]) -> list[LatencyQuery]:
        return [LatencyQuery(n, chosen.sql[n], chosen.dialect, contexts[n]) for n in names]

    executed = prepared(train_names[: request.latency_queries] if request.latency_queries else train_names)
    # Executions (an upper bound: a plan two walks share runs once) and gradient steps share one bar.
    steps = (
        len(executed) * (config.plans_per_query + 1) * config.repeats * config.rounds + config.updates * config.rounds
    )
    progress.phase("latency: execute plans and fine-tune", steps)
    tuned, stats = fine_tune(pretrained, executed, samples, connector, columns_of, config, tick, tick)
    held_out = prepared(chosen.test)
    progress.phase("latency: held-out executions", len(held_out))
    results = compare(
        {"tuned": LearnedPlanner(tuned), "cost_model": LearnedPlanner(pretrained)},
        held_out, connector, columns_of, config, tick,
    )  # fmt: skip
    metrics = latency_metrics(results, "tuned", "cost_model")
    metrics.update(
        latency_train_queries=len(executed), latency_plans_executed=stats.plans_executed,
        latency_train_executions=stats.executions, latency_train_timeouts=stats.timeouts,
        latency_labelled_tuples=stats.labelled_tuples, latency_rounds=config.rounds,
        latency_timeout_s=config.timeout_s, latency_repeats=config.repeats,
        latency_pretrain_cost_model=pretrained.cost_model.name,
    )  # fmt: skip
    return tuned, metrics
