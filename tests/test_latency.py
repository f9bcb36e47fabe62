"""Objective latency (optimizer/latency.py): walks that replay the planner, executions under a timeout, fine-tuning
on measured latency, and the held-out comparison, on the sf 0.01 TPC-H fixture."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, cast

import numpy as np
import pytest

from rlqopt.connectors.base import Connector, QueryResult, QueryTimeout
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.optimizer.cardinality import TextbookEstimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.latency import (
    Executor,
    LatencyConfig,
    LatencyError,
    LatencyQuery,
    compare,
    explore,
    fine_tune,
    latency_metrics,
    pairs_of,
    plan_of,
    relabel,
    replay,
    walk,
)
from rlqopt.optimizer.learned import (
    LearnedModel,
    LearnedPlanner,
    QuerySamples,
    StepSample,
    TrainConfig,
    sample_workload,
)
from rlqopt.optimizer.training.pipeline import prepare, train_model
from rlqopt.optimizer.training.request import ThrottledProgress, TrainingRequest
from rlqopt.server.workloads.resolve import tpch_workload
from tests.workload_fixtures import TPCH_SF

FAST = LatencyConfig(rounds=1, plans_per_query=2, repeats=1, updates=30, timeout_s=5.0, seed=1)


@dataclass(frozen=True)
class Workload:
    model: LearnedModel
    train: list[LatencyQuery]
    test: list[LatencyQuery]
    estimator: TextbookEstimator


@pytest.fixture(scope="module")
def workload(tpch_duck: DuckDBConnector) -> Workload:
    request = TrainingRequest(
        workload="tpch", train_queries=8, train=TrainConfig(updates=80, refine_rounds=0, hidden=(32,))
    )
    tpch = tpch_workload(TPCH_SF)
    model = train_model(tpch_duck, tpch, request, ThrottledProgress(lambda *_: None)).learned
    estimator = TextbookEstimator(tpch_duck)
    split = prepare(tpch, request, estimator.catalog.columns)

    def prepared(names: list[str]) -> list[LatencyQuery]:
        return [
            LatencyQuery(n, tpch.queries[n], tpch.dialect, PlanningContext(split.graphs[n], estimator)) for n in names
        ]

    return Workload(model, prepared(split.train[:8]), prepared(split.test[::4]), estimator)


def test_walks_replay_the_planner_and_any_plan(workload: Workload) -> None:
    """The walk's recorded contractions are the ones `sample` took: epsilon 0 is the greedy planner, replay any plan.

    The greedy planner here is the Q-network's descent alone (no DP finish), which is what a walk follows.
    """
    greedy = LearnedPlanner(workload.model, beam_width=1, dp_threshold=0, dp_finish=1, greedy_threshold=0)
    planner = LearnedPlanner(workload.model)
    rng = np.random.default_rng(0)
    for query in workload.train:
        walked = walk(query, workload.model, explore(workload.model, 0.0, rng))
        assert walked.plan == greedy.plan(query.ctx).plan
        planned = planner.plan(query.ctx).plan  # a beam search by default
        assert walk(query, workload.model, replay(planned)).plan == planned
        assert next(s.vertices for s in walked.samples.steps) == tuple(1 << i for i in range(query.ctx.graph.n))
        dp = enumerate_plan("dpccp", query.ctx, workload.model.cost_model).plan
        assert walk(query, workload.model, replay(dp)).plan == dp
        assert plan_of(pairs_of(dp), query.ctx.graph.n) == dp


class _Timing:
    """A connector whose forced-order runs time out, or return one row too many."""

    def __init__(self, inner: Connector, *, time_out: bool) -> None:
        self.inner, self.time_out, self.dialect = inner, time_out, inner.dialect

    def run_with_join_order(self, sql: str, timeout_s: float | None = None) -> QueryResult:
        if self.time_out:
            raise QueryTimeout(timeout_s or 0.0, sql)
        result = self.inner.run_with_join_order(sql, timeout_s)
        return QueryResult(result.columns, [*result.rows, result.rows[0]])

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def test_a_timed_out_execution_counts_as_the_timeout(workload: Workload, tpch_duck: DuckDBConnector) -> None:
    query = workload.train[0]
    sql = query.render(
        LearnedPlanner(workload.model).plan(query.ctx).plan, workload.estimator.catalog.columns, "duckdb"
    )
    executor = Executor(cast(Connector, _Timing(tpch_duck, time_out=True)), LatencyConfig(repeats=3, timeout_s=0.25))
    measured = executor.measure(sql, forced=True)
    assert (measured.seconds, measured.timeouts, measured.rows) == (0.25, 3, None)
    assert executor.executions == 3 == executor.timeouts
    # Every plan timing out leaves every ratio at 1: training goes on, and says what happened.
    conn = cast(Connector, _Timing(tpch_duck, time_out=True))
    columns = workload.estimator.catalog.columns
    _, stats = fine_tune(workload.model, workload.train[:2], {}, conn, columns, FAST)
    assert stats.timeouts == stats.executions >= 2


def test_a_plan_returning_other_rows_is_an_error(workload: Workload, tpch_duck: DuckDBConnector) -> None:
    conn = cast(Connector, _Timing(tpch_duck, time_out=False))
    with pytest.raises(LatencyError, match="row counts"):
        compare(
            {"m": LearnedPlanner(workload.model)}, workload.test[:1], conn, workload.estimator.catalog.columns, FAST
        )


def test_fine_tuning_on_measured_latency_moves_the_model_and_keeps_rows(
    workload: Workload, tpch_duck: DuckDBConnector
) -> None:
    columns = workload.estimator.catalog.columns
    contexts = {q.name: q.ctx for q in workload.train}
    base = sample_workload(contexts, workload.model.cost_model, workload.model.featurizer, 0.1, 1, 0)
    before = [p.detach().clone() for p in workload.model.policy.q_net.parameters()]
    executions: list[None] = []
    tuned, stats = fine_tune(
        workload.model, workload.train, base, tpch_duck, columns, FAST, lambda: executions.append(None)
    )
    # The model's plan, one epsilon walk and DPccp's plan per query; plans the walks share run once.
    assert len(workload.train) <= stats.plans_executed <= 3 * len(workload.train) == 24
    assert stats.executions == stats.plans_executed == len(executions) and stats.labelled_tuples > 0
    assert all(
        b.equal(p) for b, p in zip(before, workload.model.policy.q_net.parameters(), strict=True)
    )  # a copy trains
    assert any(not b.equal(p) for b, p in zip(before, tuned.policy.q_net.parameters(), strict=True))
    assert "latency_final_loss" in tuned.metrics and tuned.metrics["final_loss"] == workload.model.metrics["final_loss"]

    results = compare(
        {"tuned": LearnedPlanner(tuned), "cost_model": LearnedPlanner(workload.model)},
        workload.test, tpch_duck, columns, FAST,
    )  # fmt: skip
    assert [r.name for r in results] == [q.name for q in workload.test]
    metrics = latency_metrics(results, "tuned", "cost_model")
    ratios = [r.planners["tuned"].seconds / r.native.seconds for r in results]
    assert metrics["heldout_latency_geomean_vs_native"] == pytest.approx(
        math.exp(sum(map(math.log, ratios)) / len(ratios))
    )
    assert metrics["latency_test_queries"] == len(results) and metrics["heldout_latency_timeouts"] == 0
    for query in workload.test:  # the tuned plans, as executed, return the original rows
        sql = query.render(LearnedPlanner(tuned).plan(query.ctx).plan, columns, "duckdb")
        original = sorted(tpch_duck.fetch(query.native_sql("duckdb")).rows, key=repr)
        assert sorted(tpch_duck.run_with_join_order(sql).rows, key=repr) == original


def test_labels_scale_only_the_executed_contractions_and_add_the_walked_states() -> None:
    one = StepSample((1, 2, 4), np.zeros(2), np.zeros((3, 4)), np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0]))
    other = StepSample((3, 4), np.ones(2), np.ones((1, 4)), np.array([5.0]), np.array([0.0]))
    base = QuerySamples("q", 3, 11.0, (one,))
    walked = QuerySamples("q", 3, 11.0, (replace(one, step_costs=np.array([9.0, 9.0, 9.0])), other))
    merged = relabel(base, [walked], {((1, 2, 4), 1): 0.5, ((3, 4), 0): 2.0})
    first, second = merged.steps
    assert first.step_costs.tolist() == [1.0, 1.0, 3.0] and first.rest_costs.tolist() == [10.0, 10.0, 30.0]
    assert second.vertices == (3, 4) and second.step_costs.tolist() == [10.0] and merged.scale == 11.0
