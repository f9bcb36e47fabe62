"""Enumerators on synthetic problems: validity, exactness of the DPs against brute force, seeded determinism."""

from __future__ import annotations

import random
from functools import cache

import pytest

from optimizer.context import PlanningContext
from optimizer.cost_models import COST_MODELS, CostModel, plan_cost
from optimizer.enumerators import ENUMERATORS, enumerate_plan
from optimizer.enumerators.dpccp import csg_cmp_pairs
from optimizer.graph import QueryGraph
from optimizer.plan import Join, Leaf, Plan, is_left_deep, is_right_deep, is_zigzag, validate
from optimizer.synthetic import random_problem


def brute_force(ctx: PlanningContext, model: CostModel, shape: str = "bushy") -> float:
    """Cheapest cross-product-free plan of the given shape, by enumerating every split of every set."""
    graph = ctx.graph

    @cache
    def best(mask: int) -> float:
        if mask & (mask - 1) == 0:
            return 0.0
        out = float("inf")
        sub = (mask - 1) & mask
        while sub:
            rest = mask ^ sub
            if graph.connected(sub) and graph.connected(rest) and graph.neighbours(sub) & rest:
                leafy = {"bushy": True, "left": rest & (rest - 1) == 0, "right": sub & (sub - 1) == 0}[shape]
                if leafy:
                    out = min(out, best(sub) + best(rest) + model.join(ctx, sub, rest))
            sub = (sub - 1) & mask
        return out

    return best(graph.full_mask)


def _pairs_brute(graph: QueryGraph) -> set[frozenset[int]]:
    out = set()
    for s1 in range(1, graph.full_mask + 1):
        for s2 in range(1, graph.full_mask + 1):
            if s1 & s2 or not (graph.connected(s1) and graph.connected(s2)) or not graph.neighbours(s1) & s2:
                continue
            out.add(frozenset((s1, s2)))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_csg_cmp_pairs_are_exactly_the_connected_pairs_once(seed: int) -> None:
    graph, _ = random_problem(6, random.Random(seed), extra_edges=seed)
    pairs = [p for bucket in csg_cmp_pairs(graph.adjacency) for p in bucket]
    assert len(pairs) == len({frozenset(p) for p in pairs}), "a pair was emitted twice"
    assert {frozenset(p) for p in pairs} == _pairs_brute(graph)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("model_name", sorted(COST_MODELS))
def test_dps_are_exact_and_every_enumerator_valid(seed: int, model_name: str) -> None:
    graph, est = random_problem(7, random.Random(seed), extra_edges=seed % 4)
    ctx = PlanningContext(graph, est)
    model = COST_MODELS[model_name]
    results = {name: enumerate_plan(name, ctx, model, seed=seed) for name in ENUMERATORS}
    for name, result in results.items():
        validate(result.plan, graph)
        assert result.cost == pytest.approx(plan_cost(result.plan, model, ctx)), name
        assert result.planning_s >= 0
    assert results["dpccp"].cost == pytest.approx(brute_force(ctx, model))
    assert results["left_deep"].cost == pytest.approx(brute_force(ctx, model, "left"))
    assert results["right_deep"].cost == pytest.approx(brute_force(ctx, model, "right"))
    assert is_left_deep(results["left_deep"].plan) and is_left_deep(results["ikkbz"].plan)
    assert is_right_deep(results["right_deep"].plan)
    assert is_zigzag(results["zigzag"].plan)
    for name, result in results.items():
        assert results["dpccp"].cost <= result.cost * (1 + 1e-9), name
    assert results["zigzag"].cost <= min(results["left_deep"].cost, results["right_deep"].cost) * (1 + 1e-9)


def test_ikkbz_is_optimal_left_deep_for_cout_on_trees() -> None:
    for seed in range(10):
        graph, est = random_problem(8, random.Random(100 + seed))  # a tree: no extra edges
        ctx = PlanningContext(graph, est)
        model = COST_MODELS["cout"]
        ik = enumerate_plan("ikkbz", ctx, model)
        assert ik.cost == pytest.approx(brute_force(ctx, model, "left"), rel=1e-9)


def test_randomised_enumerators_are_seeded() -> None:
    graph, est = random_problem(10, random.Random(7), extra_edges=5)
    model = COST_MODELS["cm1"]
    for name in ("quickpick", "geqo"):
        a = enumerate_plan(name, PlanningContext(graph, est), model, seed=3)
        b = enumerate_plan(name, PlanningContext(graph, est), model, seed=3)
        assert a.plan == b.plan and a.cost == b.cost


def test_single_relation_and_pair() -> None:
    graph, est = random_problem(2, random.Random(1))
    ctx = PlanningContext(graph, est)
    for name in ENUMERATORS:
        plan: Plan = enumerate_plan(name, ctx, COST_MODELS["cout"]).plan
        assert isinstance(plan, Join) and {plan.left, plan.right} == {Leaf(0), Leaf(1)}
