"""A GEQO-like genetic search, after PostgreSQL's geqo: steady-state GA over join-order permutations.

- A chromosome is a permutation of the relations; it is decoded as geqo's
  `merge_clump` does: each relation joins the first clump it is connected to,
  and grown clumps keep merging, so plans are bushy and cross-product-free.
- Pool size 2^(n+1) clamped to [50, 250] and as many generations (geqo's
  defaults at effort 5), linear-bias parent selection (bias 2), edge
  recombination crossover, and the child replaces the worst member if better.
"""

from __future__ import annotations

import math
import random

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.plan import Join, Leaf, Plan

BIAS = 2.0


def _decode(tour: list[int], ctx: PlanningContext, model: CostModel) -> tuple[float, Plan]:
    graph, join = ctx.graph, model.join
    clumps: list[tuple[float, Plan]] = []
    for rel in tour:
        new: tuple[float, Plan] = (0.0, Leaf(rel))
        merged = True
        while merged:
            merged = False
            for k, (cost, plan) in enumerate(clumps):
                if graph.neighbours(plan.mask) & new[1].mask:
                    ab = join(ctx, plan.mask, new[1].mask)
                    ba = join(ctx, new[1].mask, plan.mask)
                    total = cost + new[0] + min(ab, ba)
                    new = (total, Join(plan, new[1]) if ab <= ba else Join(new[1], plan))
                    del clumps[k]
                    merged = True
                    break
        clumps.append(new)
    if len(clumps) != 1:
        raise ValueError("the join graph is not connected")
    return clumps[0]


def _select(rng: random.Random, size: int) -> int:
    """geqo's linear bias: index 0 (the best) is BIAS times likelier than the worst."""
    r = rng.random()
    index = size * (BIAS - math.sqrt(BIAS * BIAS - 4.0 * (BIAS - 1.0) * r)) / 2.0 / (BIAS - 1.0)
    return min(size - 1, int(index))


def _edge_recombination(a: list[int], b: list[int], rng: random.Random) -> list[int]:
    n = len(a)
    edges: dict[int, set[int]] = {g: set() for g in a}
    for parent in (a, b):
        for i, g in enumerate(parent):
            edges[g].update((parent[i - 1], parent[(i + 1) % n]))
    for g in edges:
        edges[g].discard(g)
    current = a[0]
    child = [current]
    left = set(a) - {current}
    while left:
        for neighbours in edges.values():
            neighbours.discard(current)
        options = sorted(edges[current] & left)
        if options:
            fewest = min(len(edges[g]) for g in options)
            current = rng.choice([g for g in options if len(edges[g]) == fewest])
        else:
            current = rng.choice(sorted(left))
        child.append(current)
        left.discard(current)
    return child


def geqo(ctx: PlanningContext, model: CostModel, seed: int = 0) -> Plan:
    n = ctx.graph.n
    if n < 3:
        return _decode(list(range(n)), ctx, model)[1]
    rng = random.Random(seed)
    size = max(50, min(250, 2 ** (n + 1)))
    pool: list[tuple[float, list[int], Plan]] = []
    for _ in range(size):
        tour = list(range(n))
        rng.shuffle(tour)
        cost, plan = _decode(tour, ctx, model)
        pool.append((cost, tour, plan))
    pool.sort(key=lambda p: p[0])
    for _ in range(size):
        mother, father = pool[_select(rng, size)][1], pool[_select(rng, size)][1]
        child = _edge_recombination(mother, father, rng)
        cost, plan = _decode(child, ctx, model)
        if cost < pool[-1][0]:
            pool[-1] = (cost, child, plan)
            pool.sort(key=lambda p: p[0])
    return pool[0][2]
