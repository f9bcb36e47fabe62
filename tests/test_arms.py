"""Arms: what a statement may run as, how an arm's plan is re-costed, the arm model, and measuring arms for real."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.api import default_estimator, plan_query
from rlqopt.optimizer.arms.features import FEATURE_NAMES, recost
from rlqopt.optimizer.arms.hints import ARM_GUCS, Arm, arm_by_label, arms, hint_sets, proposals
from rlqopt.optimizer.arms.model import ArmModel, ArmSample, fit_arms
from rlqopt.optimizer.arms.predict import plan_costs, with_predictions
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import get_cost_model
from rlqopt.optimizer.engine_plans import postgres_plan
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.latency import LatencyQuery, RunCache
from rlqopt.optimizer.learned import LearnedPlan, query_graph
from rlqopt.optimizer.training.execution import choose, measure_arms

JOIN = "SELECT count(*) FROM arm_a a, arm_b b WHERE a.k = b.k AND a.v < 50"


class _DPccpPlanner:
    """Stands in for a trained planner: the learned order is DPccp's, which is all measuring arms needs of it."""

    def plan(self, ctx: PlanningContext) -> LearnedPlan:
        return LearnedPlan(enumerate_plan("dpccp", ctx, get_cost_model("cm1")).plan, 0.0)


@pytest.fixture(scope="module")
def arm_pg(pg: PostgresConnector) -> PostgresConnector:
    for statement in (
        "DROP TABLE IF EXISTS arm_a", "DROP TABLE IF EXISTS arm_b",
        "CREATE TABLE arm_a AS SELECT g AS k, g % 100 AS v FROM generate_series(1, 20000) AS t(g)",
        "CREATE TABLE arm_b AS SELECT g % 20000 AS k FROM generate_series(1, 40000) AS t(g)",
        "ANALYZE arm_a", "ANALYZE arm_b",
    ):  # fmt: skip
        pg.execute(statement)
    return pg


def test_postgres_has_twelve_arms_native_first_duckdb_two() -> None:
    pg_arms = arms("postgres")
    assert len(pg_arms) == 2 * len(hint_sets("postgres")) == 12 and pg_arms[0].is_native
    assert [a.label for a in arms("duckdb")] == ["native", "learned"]
    learned_no_nl = arm_by_label("learned+no_nestloop", "postgres")
    assert dict(learned_no_nl.settings("postgres")) == {
        "join_collapse_limit": "1", "from_collapse_limit": "1", "enable_nestloop": "off"
    }  # fmt: skip
    assert {k for a in pg_arms for k, _ in a.settings("postgres")} == set(ARM_GUCS)
    offered = proposals("postgres", "native text", None)
    assert {p.sql for p in offered} == {"native text"} and all(p.arm.order == "native" for p in offered)
    with pytest.raises(ValueError):
        Arm("sideways")


def test_recosting_ranks_a_rescanning_nested_loop_far_above_a_hash_join(arm_pg: PostgresConnector) -> None:
    estimator = default_estimator(arm_pg)
    graph = query_graph(JOIN, "postgres", estimator.catalog.columns)
    ctx = PlanningContext(graph, estimator)
    hashed = recost(postgres_plan(graph, arm_pg.explain(JOIN, settings={"enable_nestloop": "off",
                                                                       "enable_mergejoin": "off"}).raw[0]["Plan"]), ctx)
    looped = recost(postgres_plan(graph, arm_pg.explain(JOIN, settings={"enable_hashjoin": "off",
                                                                       "enable_mergejoin": "off"}).raw[0]["Plan"]), ctx)
    assert hashed.hash_joins == 1 and looped.nested_loops == 1
    assert looped.recost > 10 * hashed.recost  # no index on arm_b.k: every outer row rescans the inner side
    assert looped.max_log_nl_outer > 0 and hashed.max_log_nl_outer == 0


def test_the_arm_model_learns_a_relation_and_survives_a_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    samples = []
    for _ in range(400):
        x = rng.normal(size=len(FEATURE_NAMES))
        samples.append(ArmSample(x, 0.8 * x[0] - 0.5 * x[4], f"q{len(samples) // 8}"))  # 50 queries of 8 arms
    model = fit_arms(samples, updates=1500, seed=1)
    assert model.rmse < 0.15 and 0.0 < model.bound < 0.5  # a learnable relation: unseen queries are close too
    probe = rng.normal(size=(20, len(FEATURE_NAMES)))
    truth = 0.8 * probe[:, 0] - 0.5 * probe[:, 4]
    assert float(np.sqrt(np.mean((model.predict(probe) - truth) ** 2))) < 0.25
    model.save(tmp_path)
    loaded = ArmModel.load(tmp_path)
    assert loaded is not None and np.allclose(loaded.predict(probe), model.predict(probe))
    assert loaded.bound == model.bound and loaded.risk == model.risk
    assert ArmModel.load(tmp_path / "nowhere") is None


def _offset_queries(queries: int, seed: int) -> list[ArmSample]:
    """Queries of 6 arms whose latencies share a per-query offset (sd 0.5) that no feature shows."""
    rng = np.random.default_rng(seed)
    samples = []
    for q in range(queries):
        offset = rng.normal(scale=0.5)
        for _ in range(6):
            x = rng.normal(size=len(FEATURE_NAMES))
            samples.append(ArmSample(x, 0.8 * x[0] + offset, f"s{seed}q{q}"))
    return samples


def test_the_bound_is_measured_on_queries_a_member_never_saw_not_on_the_fit() -> None:
    """The networks learn each training query's offset by heart (a small fit error), but an unseen query's
    offset is a surprise: the out-of-bag bound says so, and it holds on fresh queries about as often as asked."""
    model = fit_arms(_offset_queries(60, seed=0), updates=2000, risk=0.1, seed=2)
    assert model.bound > max(0.4, 1.5 * model.rmse)
    fresh = _offset_queries(60, seed=1)
    slower = np.array([s.target for s in fresh]) - model.predict(np.stack([s.features for s in fresh]))
    assert float(np.mean(slower > model.bound)) < 0.15  # asked: 0.1


def test_a_model_of_a_handful_of_queries_cannot_bound_its_guesses_and_native_stays(tmp_path: Path) -> None:
    samples = _offset_queries(5, seed=3)
    model = fit_arms(samples, updates=200, risk=0.1)
    assert model.bound == math.inf  # 5 out-of-bag queries cannot give a 90% quantile
    model.save(tmp_path)
    loaded = ArmModel.load(tmp_path)
    assert loaded is not None and loaded.bound == math.inf
    native, *variants = proposals("postgres", "SELECT 1", "SELECT 1")
    rows = np.stack([s.features for s in samples[:len(variants)]])
    assert np.isinf(loaded.estimate(rows)[1]).all()
    offered = [native, *(replace(p, predicted=-3.0, uncertainty=float(u))
                         for p, u in zip(variants, loaded.estimate(rows)[1], strict=False))]  # fmt: skip
    assert choose(offered, margin=0.1) is native  # even a variant predicted 20x faster
    faster = [native, replace(variants[0], predicted=-0.9, uncertainty=0.1), replace(variants[1], predicted=-1.0,
                                                                                      uncertainty=0.5)]  # fmt: skip
    assert choose(faster, margin=0.1) is faster[1]  # the better pessimistic guess, not the better guess
    assert choose(faster, margin=0.6) is native  # neither is surely 2.5x faster
    with pytest.raises(ValueError, match="risk"):
        fit_arms(samples, risk=1.0)
    with pytest.raises(ValueError, match="members"):
        fit_arms(samples, members=1)


def test_the_estimates_uncertainty_joins_the_members_spread_and_the_bound_and_a_negative_bound_counts_as_zero() -> None:
    model = fit_arms(_offset_queries(12, seed=4), updates=100)
    rows = np.stack([s.features for s in _offset_queries(2, seed=5)])
    spread = model.spread(rows)
    assert np.allclose(model.estimate(rows)[0], model.predict(rows))
    model.bound = 0.4
    assert np.allclose(model.estimate(rows)[1], np.hypot(spread, 0.4))
    model.bound = -0.3  # the model overestimated: no credit for it, the spread alone
    assert np.allclose(model.estimate(rows)[1], spread)


def test_arms_run_for_real_return_the_native_rows_and_label_each_arm(arm_pg: PostgresConnector) -> None:
    """Every arm of a query runs (native twice), within twice native's time; a cache replays the measurements."""
    estimator = default_estimator(arm_pg)
    rewrite = plan_query(JOIN + " AND b.k > 0", dialect="postgres", connector=arm_pg, min_relations=2)
    assert rewrite.changed
    graph = query_graph(JOIN + " AND b.k > 0", "postgres", estimator.catalog.columns)
    query = LatencyQuery("q", JOIN + " AND b.k > 0", "postgres", PlanningContext(graph, estimator))

    cache = RunCache()
    kwargs = {"repeats": 2, "timeout_s": 30.0, "timeout_factor": 2.0, "min_timeout_s": 0.05, "tick": lambda: None}
    planner = _DPccpPlanner()
    samples, runs = measure_arms(arm_pg, [query], planner, estimator.catalog.columns, cache=cache,  # type: ignore[arg-type]
                                 **kwargs)  # type: ignore[arg-type]  # fmt: skip
    assert len(samples) == 11 and len(runs) == 12 and runs[0].arm == "native"
    native_s = runs[0].seconds
    assert all(r.seconds <= max(0.05, 2 * native_s) + 0.05 for r in runs[1:])
    assert all(math.isfinite(s.target) for s in samples)
    again, _ = measure_arms(arm_pg, [query], planner, estimator.catalog.columns, cache=cache,  # type: ignore[arg-type]
                            **kwargs)  # type: ignore[arg-type]  # fmt: skip
    assert [s.target for s in again] == [s.target for s in samples] and cache.hits >= 12
    model = fit_arms(samples, updates=200)
    assert model.bound == math.inf  # one query: the model cannot say how far off it is on another
    offered = with_predictions(arm_pg, proposals("postgres", query.sql, query.sql), query.ctx, model)
    assert offered[0].predicted == 0.0 and len(plan_costs(arm_pg, offered, query.ctx)) == 12
    assert all(p.predicted is not None and math.isinf(p.uncertainty or 0.0) for p in offered[1:])
    assert choose(offered, margin=0.1) is offered[0]
