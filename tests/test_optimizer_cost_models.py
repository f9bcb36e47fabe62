"""Cost models: hand-checked formulas, and each model's preferred plan shape (docs/cost-models.md)."""

from __future__ import annotations

import random

import pytest

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CM3, COST_MODELS, get_cost_model, plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.plan import Join, Leaf, is_bushy, is_left_deep, is_right_deep
from rlqopt.optimizer.synthetic import problem, random_problem


def star() -> PlanningContext:
    """A fact table with three dimensions of growing filtered size; every join column is indexed."""
    graph, est = problem(
        {"f": 1_000_000, "d1": 1000, "d2": 1000, "d3": 1000},
        {"f": 1e6, "d1": 10, "d2": 100, "d3": 1000},
        {("f", "d1"): 1e-3, ("f", "d2"): 1e-3, ("f", "d3"): 1e-3},
        {"f": {"d1", "d2", "d3"}, "d1": {"f"}, "d2": {"f"}, "d3": {"f"}},
    )
    return PlanningContext(graph, est)


def two_branches() -> PlanningContext:
    """Two big tables, each reduced by its own small filter table, joined to each other: bushy territory."""
    graph, est = problem(
        {"a_big": 1_000_000, "a": 1000, "b_big": 1_000_000, "b": 1000},
        {"a_big": 1e6, "a": 10, "b_big": 1e6, "b": 10},
        {("a_big", "a"): 1e-3, ("b_big", "b"): 1e-3, ("a_big", "b_big"): 1e-5},
    )
    return PlanningContext(graph, est)


def test_formulas_by_hand() -> None:
    ctx = star()
    f, d1, d2 = (ctx.graph.index(a) for a in ("f", "d1", "d2"))
    plan = Join(Join(Leaf(d1), Leaf(f)), Leaf(d2))
    # |d1|=10, |d1 f|=10·1e6·1e-3=1e4, |d1 f d2|=1e4·100·1e-3=1e3; |f|=1e6, |d2|=100
    assert plan_cost(plan, COST_MODELS["cout"], ctx) == pytest.approx(1e4 + 1e3)
    # CM1: f is reached from d1 by an index (INL: 10 + 1e4), d2 by its primary key (INL: 1e4 + 1e3)
    assert plan_cost(plan, COST_MODELS["cm1"], ctx) == pytest.approx((10 + 1e4) + (1e4 + 1e3))
    # CM2: d1 is a base relation on the build side (probe f: 1e6 + 1e4); then build on d1⋈f (1e4 + 100 + 1e3)
    assert plan_cost(plan, COST_MODELS["cm2"], ctx) == pytest.approx((1e6 + 1e4) + (1e4 + 100 + 1e3))
    # CM3 (budget 1e4): base reads are a constant left out; d1⋈f (1e4) fits, so it is free to read again
    assert plan_cost(plan, COST_MODELS["cm3"], ctx) == pytest.approx(1e4 + 1e3)
    # Budget 100: d1⋈f no longer fits and is read back at full size; each join still has an input that fits.
    assert plan_cost(plan, CM3(budget=100), ctx) == pytest.approx(1e4 + (1e4 + 1e3))
    # Budget 5: no join has an input that fits, so both are partitioned: 2·(|L| + |R|) each.
    assert plan_cost(plan, CM3(budget=5), ctx) == pytest.approx(1e4 + 2 * (10 + 1e6) + (1e4 + 1e3) + 2 * (1e4 + 100))


def test_cm1_prefers_left_deep_with_indexed_right_inputs() -> None:
    ctx = star()
    best = enumerate_plan("dpccp", ctx, COST_MODELS["cm1"])
    assert is_left_deep(best.plan)
    assert best.cost < enumerate_plan("right_deep", ctx, COST_MODELS["cm1"]).cost


def test_cm2_prefers_right_deep() -> None:
    ctx = star()
    best = enumerate_plan("dpccp", ctx, COST_MODELS["cm2"])
    assert is_right_deep(best.plan)
    assert best.cost < enumerate_plan("left_deep", ctx, COST_MODELS["cm2"]).cost


def test_cm3_prefers_bushy() -> None:
    ctx = two_branches()
    best = enumerate_plan("dpccp", ctx, COST_MODELS["cm3"])
    assert is_bushy(best.plan)
    assert best.cost < enumerate_plan("zigzag", ctx, COST_MODELS["cm3"]).cost


def test_shape_preferences_over_a_random_workload() -> None:
    """Across 60 random queries the optimum under CM1 is mostly left-deep and under CM2 mostly right-deep."""
    shares = {name: [0, 0] for name in COST_MODELS}
    for seed in range(60):
        rng = random.Random(seed)
        graph, est = random_problem(rng.randint(5, 8), rng, extra_edges=rng.randint(0, 3))
        for name, model in COST_MODELS.items():
            plan = enumerate_plan("dpccp", PlanningContext(graph, est), model).plan
            shares[name][0] += is_left_deep(plan)
            shares[name][1] += is_right_deep(plan)
    assert shares["cm1"][0] >= 40 and shares["cm1"][0] > shares["cout"][0]
    assert shares["cm2"][1] >= 55 and shares["cm2"][1] > shares["cout"][1]
    assert shares["cm1"][1] == 0 and shares["cm2"][0] == 0


def test_unknown_cost_model_names_the_choices() -> None:
    with pytest.raises(ValueError, match=r"cm4.*cm1"):
        get_cost_model("cm4")
