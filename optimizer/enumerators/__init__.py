"""Classical join enumerators, by name, each timed the same way.

Every enumerator takes a `PlanningContext` for a connected graph and a cost
model and returns a cross-product-free plan; `enumerate_plan` adds the cost
and the wall time of the search itself (per-relation statistics were fetched
when the context was built, so I/O is not in the time).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel, plan_cost
from rlqopt.optimizer.enumerators.dpccp import dpccp
from rlqopt.optimizer.enumerators.geqo import geqo
from rlqopt.optimizer.enumerators.goo import goo
from rlqopt.optimizer.enumerators.ikkbz import ikkbz
from rlqopt.optimizer.enumerators.linear_dp import left_deep_dp, right_deep_dp, zigzag_dp
from rlqopt.optimizer.enumerators.quickpick import quickpick
from rlqopt.optimizer.plan import Leaf, Plan

Enumerator = Callable[[PlanningContext, CostModel, int], Plan]

ENUMERATORS: dict[str, Enumerator] = {
    "dpccp": dpccp,
    "left_deep": left_deep_dp,
    "right_deep": right_deep_dp,
    "zigzag": zigzag_dp,
    "goo": goo,
    "ikkbz": ikkbz,
    "quickpick": quickpick,
    "geqo": geqo,
}


@dataclass(frozen=True)
class EnumerationResult:
    enumerator: str
    plan: Plan
    cost: float
    planning_s: float


def get_enumerator(name: str) -> Enumerator:
    try:
        return ENUMERATORS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown enumerator {name!r}; choose one of {', '.join(ENUMERATORS)}") from None


def enumerate_plan(name: str, ctx: PlanningContext, model: CostModel, seed: int = 0) -> EnumerationResult:
    search = get_enumerator(name)
    start = time.perf_counter()
    plan: Plan = Leaf(0) if ctx.graph.n == 1 else search(ctx, model, seed)
    elapsed = time.perf_counter() - start
    return EnumerationResult(name, plan, plan_cost(plan, model, ctx), elapsed)
