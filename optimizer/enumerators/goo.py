"""GOO-style greedy: repeatedly perform the cheapest available contraction.

Fegaras's GOO picks the pair with the smallest result; here "cheapest" is
the cost model's own J for the better orientation, which is what the thesis
compares against (greedy descent on the one-step cost).
"""

from __future__ import annotations

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.plan import Join, Leaf, Plan


def goo(ctx: PlanningContext, model: CostModel, seed: int = 0) -> Plan:
    graph, join = ctx.graph, model.join
    parts: dict[int, Plan] = {1 << i: Leaf(i) for i in range(graph.n)}
    while len(parts) > 1:
        choice: tuple[float, int, int] | None = None
        masks = list(parts)
        for a_i, a in enumerate(masks):
            reach = graph.neighbours(a)
            for b in masks[a_i + 1 :]:
                if not reach & b:
                    continue
                for left, right in ((a, b), (b, a)):
                    cost = join(ctx, left, right)
                    if choice is None or cost < choice[0]:
                        choice = (cost, left, right)
        if choice is None:
            raise ValueError("the join graph is not connected")
        _, left, right = choice
        parts[left | right] = Join(parts.pop(left), parts.pop(right))
    return next(iter(parts.values()))
