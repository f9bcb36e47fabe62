"""QuickPick (Waas & Pellenkoft): the best of many random cross-product-free bushy plans.

Each trial adds the join edges in a random order, joining two sub-plans
whenever an edge connects them; each join takes the cheaper orientation.
A trial stops early once it costs more than the best so far, which prunes
work without changing the result. Seeded, so runs are reproducible.
"""

from __future__ import annotations

import random

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.plan import Join, Leaf, Plan

TRIALS = 1000


def quickpick(ctx: PlanningContext, model: CostModel, seed: int = 0, trials: int = TRIALS) -> Plan:
    graph, join = ctx.graph, model.join
    rng = random.Random(seed)
    pairs = sorted({(e.left, e.right) for e in graph.edges})
    best: tuple[float, Plan] | None = None
    for _ in range(trials):
        rng.shuffle(pairs)
        owner = list(range(graph.n))  # relation -> representative relation of its sub-plan
        plans: dict[int, Plan] = {i: Leaf(i) for i in range(graph.n)}
        cost = 0.0
        for a, b in pairs:
            ra, rb = owner[a], owner[b]
            if ra == rb:
                continue
            pa, pb = plans.pop(ra), plans.pop(rb)
            ab, ba = join(ctx, pa.mask, pb.mask), join(ctx, pb.mask, pa.mask)
            cost += min(ab, ba)
            plans[ra] = Join(pa, pb) if ab <= ba else Join(pb, pa)
            for i in range(graph.n):
                if owner[i] == rb:
                    owner[i] = ra
            if best is not None and cost >= best[0]:
                break
        else:
            if len(plans) != 1:
                raise ValueError("the join graph is not connected")
            if best is None or cost < best[0]:
                best = (cost, next(iter(plans.values())))
    if best is None:  # every trial was pruned: impossible, the first always completes
        raise AssertionError("QuickPick produced no plan")
    return best[1]
