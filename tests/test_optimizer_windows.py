"""Window re-optimisation: valid plans, never dearer than the input, exact when a window spans the query, and
windows inside an exact DP skipped at no cost."""

from __future__ import annotations

import random

import pytest

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import COST_MODELS, CostModel, plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.enumerators.dpccp import dp_table
from rlqopt.optimizer.enumerators.windows import _window, reoptimize_windows
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.plan import Join, Leaf, Plan, validate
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


def _random_plan(graph: QueryGraph, rng: random.Random) -> Plan:
    """Joins of uniformly drawn connected pairs until one plan is left (no cross products)."""
    plans: dict[int, Plan] = {1 << i: Leaf(i) for i in range(graph.n)}
    while len(plans) > 1:
        pairs = [(a, b) for a in plans for b in plans if a != b and graph.neighbours(a) & b]
        a, b = rng.choice(pairs)
        plans[a | b] = Join(plans.pop(a), plans.pop(b))
    return next(iter(plans.values()))


def _exact_top(
    ctx: PlanningContext, cm: CostModel, plan: Plan, fragments: int
) -> tuple[Plan, dict[int, tuple[int, int]]]:
    """``plan`` cut into ``fragments`` sub-plans, joined by DPccp over them as a DP finish does; and that DP's joins."""
    fixed, _ = _window(plan, fragments) if isinstance(plan, Join) else ({plan.mask: plan}, [])
    table = dp_table(ctx, cm, tuple(sorted(fixed)))
    exact: dict[int, tuple[int, int]] = {}

    def build(mask: int) -> Plan:
        if mask in fixed:
            return fixed[mask]
        _, left, right = table[mask]
        exact[mask] = left, right
        return Join(build(left), build(right))

    return build(plan.mask), exact


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("model_name", sorted(COST_MODELS))
def test_windows_inside_an_exact_dp_are_skipped_at_no_cost(seed: int, model_name: str) -> None:
    """Skipping the windows whose joins an exact DP chose (a DP finish's) serves the same cost as visiting them,
    and the skip is taken: claiming a dear plan's own joins exact leaves it as it is."""
    graph, est = random_problem(12, random.Random(200 + seed), extra_edges=seed)
    cm, ctx = COST_MODELS[model_name], PlanningContext(graph, est)
    for start in ("quickpick", "left_deep", "goo"):
        for fragments in (3, 5, 6):
            plan, exact = _exact_top(ctx, cm, enumerate_plan(start, ctx, cm, seed).plan, fragments)
            visited = plan_cost(reoptimize_windows(ctx, cm, plan, 4), cm, ctx)
            skipped = reoptimize_windows(ctx, cm, plan, 4, exact)
            validate(skipped, graph)
            assert plan_cost(skipped, cm, ctx) == pytest.approx(visited, rel=1e-12), (start, fragments)

    rng = random.Random(seed)
    dear = next(plan for plan in (_random_plan(graph, rng) for _ in range(200))
                if plan_cost(reoptimize_windows(ctx, cm, plan, 4), cm, ctx) < plan_cost(plan, cm, ctx))  # fmt: skip
    joins: list[Join] = []
    stack = [dear]
    while stack:
        node = stack.pop()
        if isinstance(node, Join):
            joins.append(node)
            stack += [node.left, node.right]
    claimed = {j.mask: (j.left.mask, j.right.mask) for j in joins}
    assert reoptimize_windows(ctx, cm, dear, 4, claimed) is dear
