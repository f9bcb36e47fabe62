"""DPccp (Moerkotte & Neumann 2006): exhaustive bushy DP over connected subgraph / complement pairs.

Only csg-cmp pairs are visited, so there are no cross products and no failed
connectivity tests. Pairs are bucketed by the size of their union before the
DP runs, which guarantees both inputs are final when a pair is costed, and
each pair is costed in both orientations because CM1-CM3 are asymmetric.
"""

from __future__ import annotations

from collections.abc import Sequence

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.plan import Plan, from_masks


def csg_cmp_pairs(adjacency: tuple[int, ...]) -> list[list[tuple[int, int]]]:
    """Every csg-cmp pair (S1, S2) once, bucketed by popcount(S1 | S2)."""
    n = len(adjacency)
    buckets: list[list[tuple[int, int]]] = [[] for _ in range(n + 1)]
    neigh_memo: dict[int, int] = {}

    def neighbours(s: int) -> int:
        hit = neigh_memo.get(s)
        if hit is None:
            out, m = 0, s
            while m:
                low = m & -m
                out |= adjacency[low.bit_length() - 1]
                m ^= low
            hit = neigh_memo[s] = out & ~s
        return hit

    def cmp_rec(s1: int, s2: int, x: int) -> None:
        n2 = neighbours(s2) & ~x
        sub = n2
        while sub:
            u = s2 | sub
            buckets[(s1 | u).bit_count()].append((s1, u))
            sub = (sub - 1) & n2
        sub = n2
        while sub:
            cmp_rec(s1, s2 | sub, x | n2)
            sub = (sub - 1) & n2

    def emit_csg(s1: int) -> None:
        low = (s1 & -s1).bit_length() - 1
        x = s1 | ((1 << (low + 1)) - 1)
        n1 = neighbours(s1) & ~x
        m = n1
        while m:
            top = m.bit_length() - 1
            m ^= 1 << top
            s2 = 1 << top
            buckets[(s1 | s2).bit_count()].append((s1, s2))
            cmp_rec(s1, s2, x | (((1 << (top + 1)) - 1) & n1))

    def csg_rec(s1: int, x: int) -> None:
        n1 = neighbours(s1) & ~x
        sub = n1
        while sub:
            emit_csg(s1 | sub)
            sub = (sub - 1) & n1
        sub = n1
        while sub:
            csg_rec(s1 | sub, x | n1)
            sub = (sub - 1) & n1

    for i in range(n - 1, -1, -1):
        emit_csg(1 << i)
        csg_rec(1 << i, (1 << (i + 1)) - 1)
    return buckets


def dpccp(ctx: PlanningContext, model: CostModel, seed: int = 0) -> Plan:
    n = ctx.graph.n
    full = (1 << n) - 1
    best = dp_table(ctx, model, tuple(1 << i for i in range(n)))
    if full not in best:
        raise ValueError("the join graph is not connected")
    return from_masks(best, full)


def dp_table(ctx: PlanningContext, model: CostModel, vertices: Sequence[int]) -> dict[int, tuple[float, int, int]]:
    """DPccp over ``vertices`` (disjoint relation masks, each a fixed sub-plan): union mask -> (cost, left, right).

    The search runs on the quotient graph (vertex k adjacent to vertex j when an edge joins their masks),
    so finishing a partly contracted query is the same exact DP over its few remaining vertices. A
    vertex's own cost is left out (0 here): it is the same in every completion.
    """
    graph, join = ctx.graph, model.join
    best: dict[int, tuple[float, int, int]] = {v: (0.0, 0, 0) for v in vertices}
    reach = [graph.neighbours(v) for v in vertices]
    adjacency = tuple(sum(1 << j for j, w in enumerate(vertices) if w & r) for r in reach)
    buckets = csg_cmp_pairs(adjacency)
    if any(v != 1 << k for k, v in enumerate(vertices)):  # local masks over the quotient -> relation masks
        relations = [0] * (1 << len(vertices))
        for local in range(1, len(relations)):
            relations[local] = relations[local & (local - 1)] | vertices[(local & -local).bit_length() - 1]
        buckets = [[(relations[s1], relations[s2]) for s1, s2 in bucket] for bucket in buckets]
    for bucket in buckets:
        for s1, s2 in bucket:
            base = best[s1][0] + best[s2][0]
            a = base + join(ctx, s1, s2)
            b = base + join(ctx, s2, s1)
            cost, left, right = (a, s1, s2) if a <= b else (b, s2, s1)
            union = s1 | s2
            cur = best.get(union)
            if cur is None or cost < cur[0]:
                best[union] = (cost, left, right)
    return best
