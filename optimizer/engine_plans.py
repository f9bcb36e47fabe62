"""An engine's plan (PostgreSQL's EXPLAIN JSON) as a tree whose nodes know which relations of the query they cover.

Two things read plans: the cardinality correction, which compares what a sub-join actually produced with
what the estimator said (EXPLAIN ANALYZE), and the arm features, which re-cost the engine's chosen
operators with the optimizer's own cardinalities (EXPLAIN). Both need each node's relations as a bitmask of
the query graph; PostgreSQL names a scan's relation by its alias, which is the graph's name for it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rlqopt.optimizer.graph import QueryGraph

PG_JOINS = frozenset({"Hash Join", "Merge Join", "Nested Loop"})


@dataclass(frozen=True)
class PlanNode:
    kind: str  # PostgreSQL's "Node Type"
    mask: int | None  # the graph's relations below this node; None when one of them is not a vertex (a subquery's)
    alias: str | None  # a scan's relation, as the plan names it
    plan_rows: float  # the engine's estimate, per loop
    total_cost: float
    actual_rows: float | None  # per loop, with ANALYZE
    loops: float | None
    relationship: str | None  # to the parent: Outer, Inner, Member, ...
    workers: int  # a Gather's launched (or, without ANALYZE, planned) workers
    children: tuple[PlanNode, ...]

    @property
    def is_join(self) -> bool:
        return self.kind in PG_JOINS

    def walk(self) -> list[PlanNode]:
        """This node and every node below it, parents first."""
        out = [self]
        for child in self.children:
            out.extend(child.walk())
        return out


def postgres_plan(graph: QueryGraph, plan: dict[str, Any]) -> PlanNode:
    """The tree of one ``EXPLAIN (FORMAT JSON)`` plan (the "Plan" object), InitPlans and SubPlans left out."""
    owner = {alias.lower(): i for i, rel in enumerate(graph.relations) for alias in rel.aliases}

    def build(node: dict[str, Any]) -> PlanNode:
        children = tuple(
            build(child)
            for child in node.get("Plans", [])
            if child.get("Parent Relationship") not in ("InitPlan", "SubPlan")
        )
        alias = node.get("Alias")
        mask: int | None = None
        if alias is not None:
            i = owner.get(str(alias).lower())
            mask = None if i is None else 1 << i
        elif children and all(c.mask is not None for c in children):
            mask = 0
            for c in children:
                mask |= c.mask or 0
        return PlanNode(
            kind=str(node.get("Node Type", "")),
            mask=mask or None,
            alias=None if alias is None else str(alias),
            plan_rows=float(node.get("Plan Rows") or 0.0),
            total_cost=float(node.get("Total Cost") or 0.0),
            actual_rows=None if node.get("Actual Rows") is None else float(node["Actual Rows"]),
            loops=None if node.get("Actual Loops") is None else float(node["Actual Loops"]),
            relationship=node.get("Parent Relationship"),
            workers=int(node.get("Workers Launched", node.get("Workers Planned", 0)) or 0),
            children=children,
        )

    return build(plan)
