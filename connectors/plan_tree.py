"""Read the join tree out of an engine's JSON EXPLAIN.

A join tree is a relation name (str) for a scan, or a 2-tuple for a join.
Operators that only wrap one input (Hash, Sort, Materialize, Filter,
Projection, Gather) are looked through, so the tree shows join order only.
"""

from __future__ import annotations

from typing import Any

JoinTree = str | tuple[Any, Any]


def _join_tree(children: list[JoinTree], scan: str | None) -> JoinTree | None:
    if scan is not None:
        return scan
    if len(children) == 1:
        return children[0]
    if len(children) == 2:
        return (children[0], children[1])
    if not children:
        return None
    # A node with more inputs (e.g. Append) is not a join; keep its inputs in order.
    tree: JoinTree = children[0]
    for child in children[1:]:
        tree = (tree, child)
    return tree


def postgres_join_tree(plan: dict[str, Any]) -> JoinTree | None:
    children = [
        t
        for p in plan.get("Plans", [])
        if p.get("Parent Relationship") not in ("InitPlan", "SubPlan") and (t := postgres_join_tree(p)) is not None
    ]
    return _join_tree(children, plan.get("Relation Name"))


def duckdb_join_tree(node: dict[str, Any]) -> JoinTree | None:
    children = [t for c in node.get("children", []) if (t := duckdb_join_tree(c)) is not None]
    table = node.get("extra_info", {}).get("Table")
    return _join_tree(children, table.split(".")[-1] if isinstance(table, str) else None)


def duckdb_estimates(node: dict[str, Any]) -> tuple[float, float]:
    """(estimated rows of the topmost estimated operator, sum of all estimated cardinalities)."""
    own = node.get("extra_info", {}).get("Estimated Cardinality")
    sub = [duckdb_estimates(c) for c in node.get("children", [])]
    total = sum(s[1] for s in sub) + (float(own) if own is not None else 0.0)
    if own is not None:
        return float(own), total
    return (sub[0][0] if sub else 0.0), total


def canonical(tree: JoinTree | None) -> Any:
    """The tree with each join's two inputs unordered, for shape comparisons.

    Engines may still swap build and probe sides under a forced order, which
    does not change the join order.
    """
    if tree is None or isinstance(tree, str):
        return tree
    return tuple(sorted((canonical(tree[0]), canonical(tree[1])), key=repr))


def is_bushy(tree: JoinTree | None) -> bool:
    if tree is None or isinstance(tree, str):
        return False
    left, right = tree
    return (isinstance(left, tuple) and isinstance(right, tuple)) or is_bushy(left) or is_bushy(right)
