"""The training pipeline of the DQ learned join optimizer, called by `rlqopt train`, the training job and the bench.

`train_model` takes an open connector, a `Workload` (any user's or benchmark's queries), a
`TrainingRequest`, a progress sink and a stop predicate, and returns the trained model with its
metrics. The CLI shows the progress as bars; the job turns it into events, and its stop predicate is
the job's cancel flag, checked between steps (every query sampled, every gradient step, every
execution), so the worker can train in-process on the connector it already holds (the only way under
`rlqopt serve --backend duckdb`, where the serving process holds the DuckDB file).

Phases: statistics (a planning context per query, from the serving estimator, so a model sees at
training the cardinalities it will see when it plans); for objective latency, observed cardinalities
(EXPLAIN ANALYZE of the native plans) fit a correction of that estimator (`optimizer.correction`),
and everything after plans on the corrected sizes; sampling and Q-network training on the cost
model; refinement on the planner's own states; for objective latency, fine-tuning on measured
executions (`optimizer.latency`) and, on PostgreSQL, the hint-set arms (`execution`); then the
held-out evaluation. The schema the featurizer uses is read from the database, so a model refuses
to plan on a database with a different schema.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rlqopt.connectors import Connector
from rlqopt.connectors.scaleout.replicas import replicas_for
from rlqopt.optimizer.api import default_estimator
from rlqopt.optimizer.arms.hints import arms
from rlqopt.optimizer.arms.model import ArmModel, fit_arms
from rlqopt.optimizer.cardinality import Estimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.correction import CorrectedEstimator, SelectivityCorrection, fit_correction
from rlqopt.optimizer.cost_models import get_cost_model
from rlqopt.optimizer.featurize import Schema
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.latency import LatencyQuery, RunCache, compare, fine_tune, latency_metrics
from rlqopt.optimizer.learned import (
    LearnedModel,
    LearnedPlanner,
    QuerySamples,
    featurizer_for,
    fit_and_refine,
    geometric_mean,
    query_graph,
    relative_costs,
    sample_workload,
    training_steps,
)
from rlqopt.optimizer.trained import TrainedModel
from rlqopt.optimizer.training.budget import ExecutionBudget
from rlqopt.optimizer.training.execution import ServedLatency, compare_served, measure_arms, observe_cardinalities
from rlqopt.optimizer.training.request import (
    MissingTablesError,
    Progress,
    RequestError,
    TrainingRequest,
    TrainingStopped,
)
from rlqopt.optimizer.training.workload import Split, SplitError, Workload, split_workload

MIN_ARM_TIMEOUT_S = 0.05  # an arm of a query that takes microseconds still gets this long


@dataclass(frozen=True)
class PreparedWorkload:
    """The workload's split with each plannable query's join graph; queries without one are listed with why."""

    workload: Workload
    graphs: dict[str, QueryGraph]
    train: list[str]
    test: list[str]
    skipped: dict[str, str]


def prepare(workload: Workload, request: TrainingRequest, columns_of: Callable[[str], Any]) -> PreparedWorkload:
    """Split the workload and find each query's largest reorderable block on this database."""
    try:
        split: Split = split_workload(workload, request.split, request.fold, request.train.seed)
    except SplitError as exc:
        raise RequestError("fold" if "fold" in str(exc) else "split", str(exc)) from None
    graphs: dict[str, QueryGraph] = {}
    skipped: dict[str, str] = {}
    for name in (*split.train, *split.test):
        try:
            graph = query_graph(workload.queries[name], workload.dialect, columns_of)
        except ValueError as exc:
            skipped[name] = str(exc)
            continue
        if graph.n < 2 or len(graph.components()) != 1:
            skipped[name] = f"{graph.n} relation(s)" if graph.n < 2 else "the join graph is disconnected"
            continue
        graphs[name] = graph
    train = [n for n in split.train if n in graphs]
    test = [n for n in split.test if n in graphs]
    if not train:
        reasons = "; ".join(dict.fromkeys(skipped.values()))
        raise MissingTablesError(
            f"no query of workload {workload.name!r} can be planned on this database: {reasons or 'it has none'}"
        )
    return PreparedWorkload(workload, graphs, train[: request.train_queries] if request.train_queries else train,
                            test, skipped)  # fmt: skip


def _ticker(progress: Progress, should_stop: Callable[[], bool]) -> Callable[..., None]:
    """A step callback for the learned-optimizer loops: advance the bar, then stop if asked."""

    def tick(*_: Any) -> None:
        progress.advance()
        if should_stop():
            raise TrainingStopped

    return tick


def _contexts(
    names: list[str], graphs: dict[str, QueryGraph], estimator: Estimator, progress: Progress, tick: Callable[..., None]
) -> dict[str, PlanningContext]:
    progress.phase("statistics", len(names))
    out = {}
    for name in names:
        out[name] = PlanningContext(graphs[name], estimator)
        tick()
    return out


def train_model(
    connector: Connector,
    workload: Workload,
    request: TrainingRequest,
    progress: Progress,
    should_stop: Callable[[], bool] = lambda: False,
    cache: RunCache | None = None,
) -> TrainedModel:
    """Train on the workload's training split and evaluate on its held-out queries (see the module docstring).

    The metrics (``model.metrics``) hold the held-out cost relative to DPccp (in-sample ones with split none),
    and for latency also the held-out measured latency against the engine's own plans, against the
    cost-model-only model and, on PostgreSQL, of the arms the arm model chooses. ``cache`` lets several
    trainings on one database (cross-validation folds) share their executions. Raises TrainingStopped when
    ``should_stop`` turns true.
    """
    tick = _ticker(progress, should_stop)
    started = time.monotonic()
    model, config = get_cost_model(request.cost_model), request.train
    estimator = default_estimator(connector)
    schema = Schema.from_catalog(connector.tables(), estimator.catalog)
    columns_of = estimator.catalog.columns
    prepared = prepare(workload, request, columns_of)
    train_names, test_names = prepared.train, prepared.test
    featurizer = featurizer_for(schema, prepared.graphs.values(), cardinality_block=request.cardinality_features)
    used = [*train_names, *test_names]
    contexts = _contexts(used, prepared.graphs, estimator, progress, tick)
    latency = request.objective == "latency"
    executed = train_names[: request.latency_queries] if request.latency_queries else train_names
    budget = ExecutionBudget(request.latency.time_budget_s, _executing_phases(request, connector))
    run = _Executing(connector, columns_of, request, prepared, executed, contexts, progress, tick, cache, budget)
    correction: SelectivityCorrection | None = None
    metrics: dict[str, Any] = {}
    if latency and request.latency.correct_cardinalities:
        correction, metrics = _correct(run, estimator)
        if correction.factors:
            contexts = _contexts(used, prepared.graphs, CorrectedEstimator(estimator, correction), progress, tick)
            run.contexts = contexts
    progress.phase(f"sample(G, ε={config.epsilon})", len(train_names))
    train_contexts = {n: contexts[n] for n in train_names}
    samples = sample_workload(
        train_contexts, model, featurizer, config.epsilon, config.episodes, config.seed, tick,
        completion=config.completion,
    )  # fmt: skip
    progress.phase("training", training_steps(config, len(train_names)))
    learned, samples = fit_and_refine(samples, train_contexts, featurizer, model, config, tick)
    trained = TrainedModel(learned, correction)
    if latency:
        trained.learned, tuned_metrics = _fine_tune_on_latency(run, learned, samples)
        metrics.update(tuned_metrics)
        if request.latency.arms and connector.dialect == "postgres":
            trained.arms, trained.heldout, arm_metrics = _train_arms(run, trained.learned)
            metrics.update(arm_metrics)
    if latency:  # what learning cost: every statement it ran (held-out measurements aside), and the wall time
        metrics["learning_executions"] = sum(
            metrics.get(k, 0) for k in ("correction_queries", "latency_train_executions", "arm_train_executions")
        )
    held_out_s = metrics.get("heldout_wall_s", 0.0) + metrics.get("heldout_arms_wall_s", 0.0)
    metrics["learning_wall_s"] = time.monotonic() - started - held_out_s
    evaluated = test_names or train_names
    progress.phase("held-out evaluation" if test_names else "in-sample evaluation", len(evaluated))
    planner = LearnedPlanner(trained.learned)
    ratios = {}
    for name in evaluated:
        ratios.update(relative_costs(planner, {name: contexts[name]}))
        tick()
    values = list(ratios.values())
    scope = "heldout" if test_names else "train"
    trained.metrics.update(
        {
            "workload": request.workload, "objective": request.objective, "split": request.split,
            "fold": request.fold if request.split == "cv" else None, "train_queries": len(train_names),
            "test_queries": len(test_names), "skipped_queries": len(prepared.skipped),
            "schema_fingerprint": workload.schema_fingerprint, "estimator": estimator.name,
            f"{scope}_geomean_vs_dpccp": geometric_mean(values), f"{scope}_max_vs_dpccp": max(values),
            f"{scope}_median_vs_dpccp": float(np.median(values)), **metrics,
        }
    )  # fmt: skip
    return trained


def _executing_phases(request: TrainingRequest, connector: Connector) -> int:
    """How many phases of this training run queries, and so share its time budget (`ExecutionBudget`)."""
    if request.objective != "latency":
        return 0
    config = request.latency
    return 1 + int(config.correct_cardinalities) + int(config.arms and connector.dialect == "postgres")


@dataclass
class _Executing:
    """What the phases that run queries share: the engine and its catalog, the request, which training queries
    run, their planning contexts (corrected once the correction is fitted), progress, the cache and the time budget."""

    connector: Connector
    columns_of: Callable[[str], Any]
    request: TrainingRequest
    prepared: PreparedWorkload
    executed: list[str]
    contexts: dict[str, PlanningContext]
    progress: Progress
    tick: Callable[..., None]
    cache: RunCache | None
    budget: ExecutionBudget

    def queries(self, names: list[str]) -> list[LatencyQuery]:
        queries, dialect = self.prepared.workload.queries, self.prepared.workload.dialect
        return [LatencyQuery(n, queries[n], dialect, self.contexts[n]) for n in names]


def _correct(run: _Executing, estimator: Estimator) -> tuple[SelectivityCorrection, dict[str, Any]]:
    """Observed sub-join sizes of the executed training queries' native plans, and the correction fitted on them."""
    run.progress.phase("latency: observe cardinalities (EXPLAIN ANALYZE)", len(run.executed))
    replicas = replicas_for(run.connector)  # opening them is not the phase's time
    with run.budget.phase() as deadline:
        observed, timeouts = observe_cardinalities(
            run.connector, run.queries(run.executed), run.request.latency.timeout_s, run.tick, run.cache, deadline,
            replicas,
        )  # fmt: skip
    correction = fit_correction(observed, estimator.name)
    return correction, {
        "correction_queries": len(observed), "correction_timeouts": timeouts,
        "correction_observations": correction.observations, "correction_factors": len(correction.factors),
    }  # fmt: skip


def _fine_tune_on_latency(
    run: _Executing, pretrained: LearnedModel, samples: dict[str, QuerySamples]
) -> tuple[LearnedModel, dict[str, Any]]:
    """Fine-tune ``pretrained`` on executions of the training queries; measure both models on the held-out ones.

    Rendering plans reads the catalog `train_model` already read, so it asks the database nothing again.
    """
    config, progress, tick = run.request.latency, run.progress, run.tick
    connector, columns_of = run.connector, run.columns_of
    executed = run.queries(run.executed)
    # Executions (an upper bound: a plan two walks share runs once) and gradient steps share one bar.
    steps = (
        len(executed) * (config.plans_per_query + 1) * config.repeats * config.rounds + config.updates * config.rounds
    )
    progress.phase("latency: execute plans and fine-tune", steps)
    with run.budget.phase() as deadline:
        tuned, stats = fine_tune(pretrained, executed, samples, connector, columns_of, config, tick, tick, run.cache,
                                 deadline)  # fmt: skip
    metrics: dict[str, Any] = {}
    held_out = run.queries(run.prepared.test)
    if config.compare_orders and held_out:
        progress.phase("latency: held-out executions", len(held_out))
        began = time.monotonic()
        results = compare(
            {"tuned": LearnedPlanner(tuned), "cost_model": LearnedPlanner(pretrained)},
            held_out, connector, columns_of, config, tick,
        )  # fmt: skip
        metrics = latency_metrics(results, "tuned", "cost_model")
        metrics["heldout_wall_s"] = time.monotonic() - began
    metrics.update(
        latency_train_queries=len(executed), latency_plans_executed=stats.plans_executed,
        latency_train_executions=stats.executions, latency_train_timeouts=stats.timeouts,
        latency_labelled_tuples=stats.labelled_tuples, latency_rounds=config.rounds,
        latency_timeout_s=config.timeout_s, latency_repeats=config.repeats,
        latency_pretrain_cost_model=pretrained.cost_model.name,
    )  # fmt: skip
    return tuned, metrics


def _train_arms(run: _Executing, tuned: LearnedModel) -> tuple[ArmModel | None, list[ServedLatency], dict[str, Any]]:
    """Measure every arm of the training queries, fit the arm model, and measure its choices on the held-out ones."""
    config, progress, tick = run.request.latency, run.progress, run.tick
    connector, columns_of = run.connector, run.columns_of
    planner = LearnedPlanner(tuned)
    executed = run.queries(run.executed)
    n_arms = len(arms(connector.dialect))
    progress.phase("latency: run every hint-set arm", len(executed) * n_arms)
    replicas = replicas_for(connector)
    with run.budget.phase() as deadline:
        samples, runs = measure_arms(
            connector, executed, planner, columns_of, repeats=config.repeats, timeout_s=config.timeout_s,
            timeout_factor=config.arm_timeout_factor, min_timeout_s=MIN_ARM_TIMEOUT_S, tick=tick, cache=run.cache,
            deadline=deadline, replicas=replicas,
        )  # fmt: skip
    metrics: dict[str, Any] = {
        "arm_samples": len(samples), "arm_train_executions": len(runs),
        "arm_train_timeouts": sum(r.timed_out for r in runs),
    }  # fmt: skip
    if not samples:
        return None, [], metrics
    arm_model = fit_arms(samples, risk=config.arm_risk, seed=config.seed)
    metrics["arm_fit_rmse"] = arm_model.rmse
    metrics["arm_bound"] = arm_model.finite_bound
    held_out = run.queries(run.prepared.test)
    served: list[ServedLatency] = []
    if held_out:
        progress.phase("latency: held-out arm choices", len(held_out))
        began = time.monotonic()
        served = compare_served(
            connector, held_out, planner, arm_model, columns_of, repeats=config.heldout_repeats,
            timeout_s=config.timeout_s,
            margin=config.arm_margin, tick=tick,
        )  # fmt: skip
        native_total = sum(r.native_s for r in served)
        served_total = sum(r.served_s for r in served)
        metrics.update(
            heldout_served_total_s=served_total, heldout_served_total_s_native=native_total,
            heldout_served_vs_native=served_total / max(native_total, 1e-9),
            heldout_served_geomean_vs_native=geometric_mean(r.served_s / max(r.native_s, 1e-9) for r in served),
            heldout_served_worst_vs_native=max(r.served_s / max(r.native_s, 1e-9) for r in served),
            heldout_served_variants=sum(r.arm != "native" for r in served),
        )  # fmt: skip
        metrics["heldout_arms_wall_s"] = time.monotonic() - began
    return arm_model, served, metrics
