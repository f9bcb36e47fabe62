"""Linear-tree DP (System R style, no cross products): left-deep, right-deep and zig-zag.

All three extend a connected set S by one adjacent base relation j; they
differ only in which side j may take: right (left-deep), left (right-deep),
or either (zig-zag). Sets are processed by size, so each input is final.
"""

from __future__ import annotations

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.plan import Plan, from_masks


def _linear(ctx: PlanningContext, model: CostModel, *, leaf_right: bool, leaf_left: bool) -> Plan:
    graph, join = ctx.graph, model.join
    n = graph.n
    best: dict[int, tuple[float, int, int]] = {1 << i: (0.0, 0, 0) for i in range(n)}
    level = [1 << i for i in range(n)]
    for _ in range(n - 1):
        nxt: dict[int, None] = {}
        for s in level:
            base = best[s][0]
            frontier = graph.neighbours(s)
            while frontier:
                low = frontier & -frontier
                frontier ^= low
                union = s | low
                if leaf_right:
                    cost = base + join(ctx, s, low)
                    cur = best.get(union)
                    if cur is None or cost < cur[0]:
                        best[union] = (cost, s, low)
                if leaf_left:
                    cost = base + join(ctx, low, s)
                    cur = best.get(union)
                    if cur is None or cost < cur[0]:
                        best[union] = (cost, low, s)
                nxt[union] = None
        level = list(nxt)
    full = (1 << n) - 1
    if full not in best:
        raise ValueError("the join graph is not connected")
    return from_masks(best, full)


def left_deep_dp(ctx: PlanningContext, model: CostModel, seed: int = 0) -> Plan:
    return _linear(ctx, model, leaf_right=True, leaf_left=False)


def right_deep_dp(ctx: PlanningContext, model: CostModel, seed: int = 0) -> Plan:
    return _linear(ctx, model, leaf_right=False, leaf_left=True)


def zigzag_dp(ctx: PlanningContext, model: CostModel, seed: int = 0) -> Plan:
    return _linear(ctx, model, leaf_right=True, leaf_left=True)
