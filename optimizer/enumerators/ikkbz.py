"""IK-KBZ (Ibaraki-Kameda, Krishnamurthy-Boral-Zaniolo): optimal left-deep order for a tree query under C_out.

Cyclic graphs are first reduced to a minimum-selectivity spanning tree (the
textbook reduction). The algorithm runs once per root; each root's order is
then priced with the requested cost model, and the cheapest is returned, so
IK-KBZ is exact for C_out on trees and a heuristic everywhere else.
"""

from __future__ import annotations

from dataclasses import dataclass

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel, plan_cost
from rlqopt.optimizer.plan import Plan, left_deep


@dataclass(frozen=True)
class _Module:
    """A run of relations that must stay together: T = size factor, C = C_out cost of the run."""

    rels: tuple[int, ...]
    t: float
    c: float

    @property
    def rank(self) -> float:
        return (self.t - 1.0) / self.c if self.c > 0 else float("-inf")

    def then(self, other: _Module) -> _Module:
        return _Module(self.rels + other.rels, self.t * other.t, self.c + self.t * other.c)


def _spanning_tree(ctx: PlanningContext) -> tuple[list[list[int]], dict[tuple[int, int], float]]:
    graph = ctx.graph
    sel: dict[tuple[int, int], float] = {}
    for e in graph.edges:
        pair = (e.left, e.right)
        if pair not in sel:
            mask = e.mask
            sel[pair] = ctx.rows(mask) / (ctx.rows(1 << e.left) * ctx.rows(1 << e.right))
    parent = list(range(graph.n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    adjacency: list[list[int]] = [[] for _ in range(graph.n)]
    for (a, b), _ in sorted(sel.items(), key=lambda kv: (kv[1], kv[0])):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            adjacency[a].append(b)
            adjacency[b].append(a)
    return adjacency, sel


def _chain(
    v: int, parent: int, tree: list[list[int]], ctx: PlanningContext, sel: dict[tuple[int, int], float]
) -> list[_Module]:
    """The normalised, rank-ordered chain of v's subtree, v's own module first."""
    merged: list[_Module] = []
    for child in tree[v]:
        if child != parent:
            merged += _chain(child, v, tree, ctx, sel)
    merged.sort(key=lambda m: m.rank)  # children chains are each non-decreasing, so this is their merge
    t = sel[(min(v, parent), max(v, parent))] * ctx.rows(1 << v)
    chain = [_Module((v,), t, t), *merged]
    while len(chain) > 1 and chain[0].rank > chain[1].rank:
        chain[0:2] = [chain[0].then(chain[1])]
    return chain


def ikkbz(ctx: PlanningContext, model: CostModel, seed: int = 0) -> Plan:
    n = ctx.graph.n
    if n == 1:
        return left_deep([0])
    tree, sel = _spanning_tree(ctx)
    if any(not t for t in tree):
        raise ValueError("the join graph is not connected")
    best: tuple[float, Plan] | None = None
    for root in range(n):
        modules: list[_Module] = []
        for child in tree[root]:
            modules += _chain(child, root, tree, ctx, sel)
        modules.sort(key=lambda m: m.rank)
        plan = left_deep([root, *(r for m in modules for r in m.rels)])
        cost = plan_cost(plan, model, ctx)
        if best is None or cost < best[0]:
            best = (cost, plan)
    assert best is not None
    return best[1]
