"""Enumerators on synthetic problems: validity, exactness of the DPs against brute force, seeded determinism,
and DPccp against the committed golden optima (`tests/enumerator_golden.py`)."""

from __future__ import annotations

import random
from typing import Any

import pytest

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import COST_MODELS, plan_cost
from rlqopt.optimizer.enumerators import ENUMERATORS, enumerate_plan
from rlqopt.optimizer.enumerators.dpccp import csg_cmp_pairs, dp_table
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.learned import contract, legal_pairs
from rlqopt.optimizer.plan import Join, Leaf, Plan, is_left_deep, is_right_deep, is_zigzag, validate
from rlqopt.optimizer.synthetic import random_problem
from tests.enumerator_golden import brute_force, load_golden, problem_of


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


@pytest.mark.parametrize("case", load_golden(), ids=lambda c: c["name"])
def test_dpccp_reproduces_the_golden_optima(case: dict[str, Any]) -> None:
    """DPccp's plan costs the brute-force optimum stored in the fixture, under every cost model."""
    graph, est = problem_of(case)
    assert set(case["optimum"]) == set(COST_MODELS)
    for name, expected in case["optimum"].items():
        ctx = PlanningContext(graph, est)
        result = enumerate_plan("dpccp", ctx, COST_MODELS[name])
        validate(result.plan, graph)
        assert result.cost == pytest.approx(expected, rel=1e-12, abs=0.0), name  # summation order only


@pytest.mark.parametrize("case", load_golden(), ids=lambda c: c["name"])
def test_left_deep_dp_reproduces_the_golden_left_deep_optima(case: dict[str, Any]) -> None:
    """Left-deep DP's plan costs the brute-force left-deep optimum stored in the fixture, and never less than the
    bushy optimum (which it equals only where the best plan happens to be left-deep)."""
    graph, est = problem_of(case)
    assert set(case["left_deep_optimum"]) == set(COST_MODELS)
    for name, expected in case["left_deep_optimum"].items():
        result = enumerate_plan("left_deep", PlanningContext(graph, est), COST_MODELS[name])
        validate(result.plan, graph)
        assert result.cost == pytest.approx(expected, rel=1e-12, abs=0.0), name
        assert expected >= case["optimum"][name] * (1 - 1e-12), name


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("model_name", sorted(COST_MODELS))
def test_dp_table_finishes_a_partly_contracted_problem_exactly(seed: int, model_name: str) -> None:
    """DP over fixed sub-plans (the hybrid planner's finish) against brute force over the same vertices."""
    rng = random.Random(seed)
    graph, est = random_problem(8, rng, extra_edges=seed)
    ctx, model = PlanningContext(graph, est), COST_MODELS[model_name]
    vertices = tuple(1 << i for i in range(graph.n))
    for _ in range(3):  # three random contractions: some vertices are now sub-plans of several relations
        vertices = contract(vertices, *rng.choice(legal_pairs(graph, vertices)))
    table = dp_table(ctx, model, vertices)
    assert table[graph.full_mask][0] == pytest.approx(brute_force(ctx, model, vertices=vertices), rel=1e-12)
    assert all(table[v] == (0.0, 0, 0) for v in vertices)  # a vertex is a fixed input, never re-planned
