"""Join plans: a small immutable binary tree over relation indices.

Each node carries the bitmask of the relations below it, so cost models and
the rewriter never recompute it. The left input is the outer/probe side in
CM1 and the build side in CM2 (see docs/cost-models.md).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

from rlqopt.optimizer.graph import QueryGraph


@dataclass(frozen=True, slots=True)
class Leaf:
    rel: int
    mask: int = field(init=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mask", 1 << self.rel)


@dataclass(frozen=True, slots=True)
class Join:
    left: Plan
    right: Plan
    mask: int = field(init=False, compare=False)

    def __post_init__(self) -> None:
        if self.left.mask & self.right.mask:
            raise ValueError("join inputs overlap")
        object.__setattr__(self, "mask", self.left.mask | self.right.mask)


Plan = Leaf | Join


def joins(plan: Plan) -> Iterator[Join]:
    """Join nodes bottom-up (children before parents)."""
    if isinstance(plan, Join):
        yield from joins(plan.left)
        yield from joins(plan.right)
        yield plan


def leaves(plan: Plan) -> list[int]:
    if isinstance(plan, Leaf):
        return [plan.rel]
    return leaves(plan.left) + leaves(plan.right)


def is_left_deep(plan: Plan) -> bool:
    return all(isinstance(j.right, Leaf) for j in joins(plan))


def is_right_deep(plan: Plan) -> bool:
    return all(isinstance(j.left, Leaf) for j in joins(plan))


def is_zigzag(plan: Plan) -> bool:
    return all(isinstance(j.left, Leaf) or isinstance(j.right, Leaf) for j in joins(plan))


def is_bushy(plan: Plan) -> bool:
    return not is_zigzag(plan)


def left_deep(order: list[int]) -> Plan:
    plan: Plan = Leaf(order[0])
    for rel in order[1:]:
        plan = Join(plan, Leaf(rel))
    return plan


def validate(plan: Plan, graph: QueryGraph) -> None:
    """Raise ValueError unless `plan` covers every relation exactly once with no cross product."""
    rels = leaves(plan)
    if sorted(rels) != list(range(graph.n)):
        raise ValueError(f"plan covers relations {sorted(rels)}, expected 0..{graph.n - 1}")
    for j in joins(plan):
        if graph.neighbours(j.left.mask) & j.right.mask == 0:
            raise ValueError(f"cross product between {j.left.mask:#b} and {j.right.mask:#b}")


def render(plan: Plan, graph: QueryGraph, join: str = "⋈") -> str:
    """A compact text form by alias, e.g. ``((t ⋈ mc) ⋈ ct)`` (`join`: the operator's spelling)."""
    if isinstance(plan, Leaf):
        return graph.relations[plan.rel].alias
    return f"({render(plan.left, graph, join)} {join} {render(plan.right, graph, join)})"


def from_masks(best: dict[int, tuple[float, int, int]], mask: int) -> Plan:
    """Rebuild the tree a DP table describes: mask → (cost, left mask, right mask)."""
    if mask & (mask - 1) == 0:
        return Leaf(mask.bit_length() - 1)
    _, left, right = best[mask]
    return Join(from_masks(best, left), from_masks(best, right))
