"""What an arm's plan looks like to the arm model: the engine's choices re-costed with the optimizer's cardinalities.

The engine picks operators from its own estimates; when those are wrong (a nested loop over an input it
thinks is tiny), its cost for the plan is wrong the same way, so it cannot tell which arm is fast. The
optimizer's sizes, corrected from executions (`optimizer.correction`), can: each arm's EXPLAIN plan is
priced again with them by a simple physical cost (``recost``): a hash or merge join reads both inputs and
writes its output; a nested loop probes its inner side once per outer row, by an index (a logarithm of the
table) or by rescanning it; a sort pays n log n; a sequential scan reads the whole table.

Features are relative to the native plan of the same statement (the model predicts an arm's latency
relative to native): the log ratios of both costs, plus the shape of the arm's plan, how badly the engine
underestimates its intermediates, and which hint set and order it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rlqopt.optimizer.arms.hints import Arm, hint_sets
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.engine_plans import PlanNode

_PROBES = frozenset({"Index Scan", "Index Only Scan", "Bitmap Heap Scan", "Memoize"})
_SCANS = frozenset({"Seq Scan", "Index Scan", "Index Only Scan", "Bitmap Heap Scan", "Tid Scan"})

FEATURE_NAMES: tuple[str, ...] = (
    "log_recost_ratio", "log_engine_cost_ratio", "log_recost", "log_native_recost",
    "nested_loops", "hash_joins", "merge_joins", "max_log_nl_outer", "max_log_underestimate",
    "native_max_log_underestimate", "relations",
    *(f"hints_{h.name}" for h in hint_sets("postgres")), "learned_order",
)  # fmt: skip


@dataclass(frozen=True)
class PlanCost:
    """An arm's plan re-costed: the total, and the facts about its joins the features use."""

    recost: float
    engine_cost: float
    nested_loops: int
    hash_joins: int
    merge_joins: int
    max_log_nl_outer: float  # log rows of the largest outer input of a nested loop (0 without one)
    max_log_underestimate: float  # log(optimizer's rows / engine's rows), the worst join (0 if none is under)


def recost(plan: PlanNode, ctx: PlanningContext) -> PlanCost:
    """Price the engine's plan with the optimizer's sub-join sizes (``ctx.rows``), the engine's where it has none."""
    counts = {"Nested Loop": 0, "Hash Join": 0, "Merge Join": 0}
    worst = {"nl_outer": 0.0, "under": 0.0}

    def rows(node: PlanNode) -> float:
        if node.mask is not None:
            return ctx.rows(node.mask)
        return max(1.0, node.plan_rows)

    def base(node: PlanNode) -> float:
        """A scan's whole table (what a sequential scan reads, what an index probes into)."""
        single = node.mask is not None and node.mask & (node.mask - 1) == 0
        return ctx.base_rows[node.mask.bit_length() - 1] if single and node.mask else rows(node)

    def cost(node: PlanNode) -> float:
        kind = node.kind
        if kind in _SCANS:
            return base(node) if kind == "Seq Scan" else rows(node)
        if kind in counts:
            counts[kind] += 1
            outer, inner = node.children[0], node.children[1]
            out = rows(node)
            if node.mask is not None and node.plan_rows > 0:
                worst["under"] = max(worst["under"], math.log(out / max(1.0, node.plan_rows)))
            if kind == "Nested Loop":
                n_outer = rows(outer)
                worst["nl_outer"] = max(worst["nl_outer"], math.log(n_outer))
                probe = _probe_kind(inner)
                per_probe = math.log2(max(2.0, base(probe))) if probe.kind in _PROBES else rows(inner)
                return cost(outer) + n_outer * per_probe + out
            return cost(outer) + cost(inner) + rows(outer) + rows(inner) + out
        if kind == "Sort":
            n = rows(node)
            return sum(cost(c) for c in node.children) + n * math.log2(n + 2)
        return sum(cost(c) for c in node.children)

    total = cost(plan)
    return PlanCost(
        max(total, 1.0), max(plan.total_cost, 1e-3), counts["Nested Loop"], counts["Hash Join"],
        counts["Merge Join"], worst["nl_outer"], worst["under"],
    )  # fmt: skip


def _probe_kind(inner: PlanNode) -> PlanNode:
    """The node a nested loop's inner side probes through: looks past Materialize/Hash/Gather wrappers."""
    node = inner
    while node.kind not in _PROBES and node.kind not in _SCANS and len(node.children) == 1:
        node = node.children[0]
    return node


def arm_features(arm: Arm, plan: PlanCost, native: PlanCost, relations: int) -> np.ndarray:
    """The feature vector (FEATURE_NAMES) of `arm`'s plan, relative to the native plan of the same statement."""
    hints = [float(arm.hints.name == h.name) for h in hint_sets("postgres")]
    return np.array(
        [
            math.log(plan.recost / native.recost), math.log(plan.engine_cost / native.engine_cost),
            math.log(plan.recost), math.log(native.recost), plan.nested_loops, plan.hash_joins, plan.merge_joins,
            plan.max_log_nl_outer, plan.max_log_underestimate, native.max_log_underestimate, relations,
            *hints, float(arm.order == "learned"),
        ],
        dtype=np.float64,
    )  # fmt: skip

