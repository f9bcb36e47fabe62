"""The hybrid planner on synthetic join problems: DPccp below the threshold, learned descent + DP finish above it.

No engine is needed: the problems (`optimizer.synthetic`) fix every cardinality, and the network is a
seeded untrained one. Below the threshold the planner must not consult it at all (its plans are
DPccp's); above it, what the tests check holds for any network: valid plans, never cheaper than the
optimum, never dearer than the learned descent the DP finishes.
"""

from __future__ import annotations

import json
import random
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import COST_MODELS, plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.enumerators.windows import reoptimize_windows
from rlqopt.optimizer.featurize import Schema
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.learned import LearnedModel, LearnedPlanner, TrainConfig, featurizer_for
from rlqopt.optimizer.plan import Plan, validate
from rlqopt.optimizer.synthetic import FixedEstimator, random_problem
from rlqopt.rl import MLPConfig, QNetworkSpec, QPolicy
from rlqopt.rl.persist import MANIFEST_NAME
from tests.enumerator_golden import load_golden, problem_of


def untrained(graph: QueryGraph, est: FixedEstimator, cost_model: str, **config: Any) -> LearnedModel:
    """A seeded random Q-network for this problem's schema: the planner's mechanics, not a model's quality."""
    schema = Schema.from_catalog(est.catalog.tables, est.catalog)
    featurizer = featurizer_for(schema, [graph], cardinality_block=True)
    policy = QPolicy(QNetworkSpec(featurizer.state_dim, featurizer.action_dim, MLPConfig(hidden=(16, 8))), "min", 0)
    return LearnedModel(policy, featurizer, COST_MODELS[cost_model], TrainConfig(**config))


@pytest.mark.parametrize("case", load_golden(), ids=lambda c: c["name"])
def test_below_the_threshold_the_hybrid_is_dpccp(case: dict[str, Any]) -> None:
    """Same plan as DPccp (so the golden optimum) through plan() and enumerator(), for every cost model."""
    graph, est = problem_of(case)
    for name, expected in case["optimum"].items():
        planner = LearnedPlanner(untrained(graph, est, name, dp_threshold=graph.n + 1))
        dp = enumerate_plan("dpccp", PlanningContext(graph, est), COST_MODELS[name]).plan
        ctx = PlanningContext(graph, est)
        plan = planner.plan(ctx).plan
        assert plan == dp, name
        assert planner.enumerator()(ctx, COST_MODELS[name], 0) == dp, name
        assert plan_cost(plan, COST_MODELS[name], ctx) == pytest.approx(expected, rel=1e-12), name


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("model_name", sorted(COST_MODELS))
def test_the_dp_finish_only_improves_the_learned_descent(seed: int, model_name: str) -> None:
    graph, est = random_problem(11, random.Random(seed), extra_edges=2 + seed)
    model, cm = untrained(graph, est, model_name), COST_MODELS[model_name]
    optimum = enumerate_plan("dpccp", PlanningContext(graph, est), cm).cost

    def cost(beam_width: int, dp_finish: int) -> float:
        ctx = PlanningContext(graph, est)
        planner = LearnedPlanner(model, beam_width, dp_threshold=0, dp_finish=dp_finish, window=1, rival="")
        plan = planner.plan(ctx).plan
        validate(plan, graph)  # every relation once, no cross product
        return plan_cost(plan, cm, ctx)

    greedy = cost(1, 1)
    assert cost(3, 1) >= optimum * (1 - 1e-12)
    for finish in (3, 5, 7):
        finished = cost(1, finish)
        # The greedy descent to the same state, completed optimally from there: never worse than descending on.
        assert optimum * (1 - 1e-12) <= finished <= greedy * (1 + 1e-12), finish
        # A beam keeps the finished greedy plan among its candidates.
        assert optimum * (1 - 1e-12) <= cost(3, finish) <= finished * (1 + 1e-12), finish
    assert cost(1, graph.n) == pytest.approx(optimum, rel=1e-12)  # nothing left to descend: the DP plans it all


def test_dp_settings_that_leave_nothing_to_a_dp_plan_as_the_learned_search_alone() -> None:
    """A finish of one vertex is no finish, and below a threshold of 0, 1 or 2 no query of 2+ relations falls."""
    graph, est = random_problem(9, random.Random(5), extra_edges=3)
    model = untrained(graph, est, "cm1")
    plans = [LearnedPlanner(model, 2, t, 1, 1, "").plan(PlanningContext(graph, est)).plan for t in (0, 1, 2)]
    assert plans[0] == plans[1] == plans[2]
    assert plans[0] != LearnedPlanner(model, 2, 0, 5, 1, "").plan(PlanningContext(graph, est)).plan  # the finish acts


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("model_name", sorted(COST_MODELS))
def test_the_polish_never_serves_a_plan_dearer_than_the_learned_one_or_the_rivals(seed: int, model_name: str) -> None:
    """Window re-optimisation and the rival only ever lower the cost; with neither, the learned plan is served."""
    graph, est = random_problem(12, random.Random(100 + seed), extra_edges=seed)
    model, cm = untrained(graph, est, model_name), COST_MODELS[model_name]

    def served(**polish: Any) -> float:
        ctx = PlanningContext(graph, est)
        plan = LearnedPlanner(model, 2, dp_threshold=0, dp_finish=4, **polish).plan(ctx).plan
        validate(plan, graph)
        return plan_cost(plan, cm, ctx)

    learned = served(window=1, rival="")
    optimum = enumerate_plan("dpccp", PlanningContext(graph, est), cm).cost
    goo = enumerate_plan("goo", PlanningContext(graph, est), cm).cost
    windowed = served(window=4, rival="")
    assert optimum * (1 - 1e-12) <= windowed <= learned * (1 + 1e-12)
    both = served(window=4, rival="goo")
    assert optimum * (1 - 1e-12) <= both <= min(windowed, goo) * (1 + 1e-12)
    assert served(window=1, rival="goo") == pytest.approx(min(learned, goo), rel=1e-12)
    assert served(window=graph.n, rival="") == pytest.approx(optimum, rel=1e-12)  # one window spans the query


def test_the_dp_settings_travel_in_the_manifest_and_can_be_overridden(tmp_path: Path) -> None:
    graph, est = random_problem(6, random.Random(2), extra_edges=2)
    model = untrained(graph, est, "cm2", dp_threshold=5, dp_finish=4)
    model.save(tmp_path)
    loaded = LearnedModel.load(tmp_path, model.featurizer)
    planner = LearnedPlanner(loaded)
    assert (loaded.config.dp_threshold, loaded.config.dp_finish) == (planner.dp_threshold, planner.dp_finish) == (5, 4)
    overridden = LearnedPlanner(loaded, dp_threshold=0, dp_finish=1)
    assert (overridden.dp_threshold, overridden.dp_finish, overridden.beam_width) == (0, 1, loaded.config.beam_width)
    # A model saved before the settings existed plans with the defaults.
    manifest = json.loads((tmp_path / MANIFEST_NAME).read_text())
    del manifest["train"]["dp_threshold"], manifest["train"]["dp_finish"]
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(manifest))
    old = LearnedPlanner(LearnedModel.load(tmp_path, model.featurizer))
    assert (old.dp_threshold, old.dp_finish) == (TrainConfig.dp_threshold, TrainConfig.dp_finish)
    for bad in ({"dp_threshold": -1}, {"dp_finish": 0}):
        with pytest.raises(ValueError, match="dp_threshold must be >= 0 and dp_finish >= 1"):
            LearnedPlanner(loaded, **bad)
        with pytest.raises(ValueError, match="dp_threshold must be >= 0 and dp_finish >= 1"):
            replace(model.config, **bad)
    with pytest.raises(ValueError, match="window must be >= 1"):
        LearnedPlanner(loaded, window=0)
    with pytest.raises(ValueError, match="rival must be one of"):
        LearnedPlanner(loaded, rival="nope")


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("model_name", sorted(COST_MODELS))
def test_at_the_greedy_threshold_the_planner_descends_greedily_and_polishes(seed: int, model_name: str) -> None:
    """From ``greedy_threshold`` relations on, the plan is the greedy descent's with its DP finish, polished by
    windows of ``greedy_window`` (those inside the finish skipped at no cost); below it, the beam as configured."""
    graph, est = random_problem(12, random.Random(300 + seed), extra_edges=1 + seed)
    model, cm = untrained(graph, est, model_name), COST_MODELS[model_name]

    def served(planner: LearnedPlanner) -> tuple[Plan, float]:
        ctx = PlanningContext(graph, est)
        plan = planner.plan(ctx).plan
        validate(plan, graph)
        return plan, plan_cost(plan, cm, ctx)

    large = LearnedPlanner(model, 2, 0, 5, greedy_threshold=graph.n, greedy_window=4)
    assert (large.greedy_threshold, large.greedy_window) == (graph.n, 4)
    greedy, greedy_cost = served(LearnedPlanner(model, 1, 0, 5, 1, "", greedy_threshold=0))
    ctx = PlanningContext(graph, est)
    polished = plan_cost(reoptimize_windows(ctx, cm, greedy, 4), cm, ctx)
    assert served(large)[1] == pytest.approx(polished, rel=1e-12)
    assert polished <= greedy_cost * (1 + 1e-12)
    beam = LearnedPlanner(model, 2, 0, 5, 1, "", greedy_threshold=0)
    assert served(LearnedPlanner(model, 2, 0, 5, 1, "", greedy_threshold=graph.n + 1))[0] == served(beam)[0]
    unpolished = LearnedPlanner(model, 2, 0, 5, greedy_threshold=graph.n, greedy_window=1)
    assert served(unpolished)[0] == greedy


def test_the_greedy_settings_travel_in_the_manifest_and_old_models_get_the_defaults(tmp_path: Path) -> None:
    graph, est = random_problem(6, random.Random(2), extra_edges=2)
    model = untrained(graph, est, "cm2", greedy_threshold=9, greedy_window=3)
    model.save(tmp_path)
    loaded = LearnedModel.load(tmp_path, model.featurizer)
    planner = LearnedPlanner(loaded)
    assert (planner.greedy_threshold, planner.greedy_window) == (9, 3)
    assert LearnedPlanner(loaded, greedy_threshold=0).greedy_threshold == 0
    manifest = json.loads((tmp_path / MANIFEST_NAME).read_text())
    del manifest["train"]["greedy_threshold"], manifest["train"]["greedy_window"]
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(manifest))
    old = LearnedPlanner(LearnedModel.load(tmp_path, model.featurizer))
    assert (old.greedy_threshold, old.greedy_window) == (TrainConfig.greedy_threshold, TrainConfig.greedy_window)
    with pytest.raises(ValueError, match="greedy_threshold must be >= 0"):
        LearnedPlanner(loaded, greedy_threshold=-1)
    with pytest.raises(ValueError, match="greedy_window must be >= 1"):
        LearnedPlanner(loaded, greedy_window=0)
