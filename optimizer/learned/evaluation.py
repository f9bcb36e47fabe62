"""How a learned planner's plans compare with a classical enumerator's, query by query and in summary."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.learned.planner import LearnedPlanner
from rlqopt.optimizer.plan import validate


def relative_costs(
    planner: LearnedPlanner, contexts: dict[str, PlanningContext], reference: str = "dpccp"
) -> dict[str, float]:
    """cost(learned plan) / cost(reference enumerator's plan) per query, both priced by the model's cost model."""
    model = planner.model.cost_model
    out = {}
    for name, ctx in contexts.items():
        plan = planner.plan(ctx).plan
        validate(plan, ctx.graph)
        ref = enumerate_plan(reference, ctx, model).cost
        out[name] = plan_cost(plan, model, ctx) / max(ref, 1e-12)
    return out


def geometric_mean(values: Iterable[float]) -> float:
    arr = np.asarray(list(values), dtype=np.float64)
    return float(np.exp(np.log(arr).mean())) if arr.size else float("nan")
