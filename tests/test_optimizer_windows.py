"""Window re-optimisation: valid plans, never dearer than the input, exact when a window spans the query."""

from __future__ import annotations

import random

import pytest

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import COST_MODELS, plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.enumerators.windows import reoptimize_windows
from rlqopt.optimizer.plan import Join, Plan, validate
from rlqopt.optimizer.synthetic import random_problem


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("model_name", sorted(COST_MODELS))
def test_windows_never_make_a_plan_dearer_and_a_full_window_is_dpccp(seed: int, model_name: str) -> None:
    graph, est = random_problem(10, random.Random(seed), extra_edges=seed)
    cm, ctx = COST_MODELS[model_name], PlanningContext(graph, est)
    optimum = enumerate_plan("dpccp", ctx, cm).cost
    for start in ("quickpick", "left_deep", "goo"):
        plan = enumerate_plan(start, ctx, cm, seed).plan
        before = plan_cost(plan, cm, ctx)
        for width in (2, 3, 4, 6):
            better = reoptimize_windows(ctx, cm, plan, width)
            validate(better, graph)
            cost = plan_cost(better, cm, ctx)
            assert optimum * (1 - 1e-12) <= cost <= before * (1 + 1e-12), (start, width)
        # A window of every relation is DP over single relations at the root: the optimum.
        assert plan_cost(reoptimize_windows(ctx, cm, plan, graph.n), cm, ctx) == pytest.approx(optimum, rel=1e-12)


def test_a_window_fixes_a_bad_local_order_and_keeps_a_good_plan_as_it_is() -> None:
    graph, est = random_problem(8, random.Random(11), extra_edges=2)
    cm, ctx = COST_MODELS["cm2"], PlanningContext(graph, est)
    optimal = enumerate_plan("dpccp", ctx, cm).plan
    assert reoptimize_windows(ctx, cm, optimal, 4) is optimal  # nothing cheaper: the same object back

    def worst_first(plan: Plan) -> Plan:  # every join with its inputs swapped where that is dearer
        if not isinstance(plan, Join):
            return plan
        left, right = worst_first(plan.left), worst_first(plan.right)
        swap = cm.join(ctx, right.mask, left.mask) > cm.join(ctx, left.mask, right.mask)
        return Join(right, left) if swap else Join(left, right)

    bad = worst_first(optimal)
    assert plan_cost(bad, cm, ctx) > plan_cost(optimal, cm, ctx)
    # Windows of two fragments are each join's orientation: the optimum's own orientations come back.
    assert plan_cost(reoptimize_windows(ctx, cm, bad, 2), cm, ctx) == pytest.approx(plan_cost(optimal, cm, ctx))
    with pytest.raises(ValueError, match="at least 2 fragments"):
        reoptimize_windows(ctx, cm, bad, 1)
