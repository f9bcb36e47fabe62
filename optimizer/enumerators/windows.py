"""Local re-optimisation of a plan by exact DP over small windows of it, bottom-up.

A plan's cost is the sum of its joins' J(L, R), and J depends only on the two input masks, so the cost
of a sub-tree does not depend on the plan around it: replacing any sub-tree by a cheaper plan of the same
relations makes the whole plan cheaper by exactly the difference. A window at a join node is that node
with its sub-tree opened down to ``width`` fragments (the largest fragment opened first); DPccp over the
fragments, each a fixed sub-plan (`dp_table`), is the cheapest way to join them, the window's current
shape included. Visiting the nodes bottom-up and taking a window's DP plan only when it is cheaper, the
result is never dearer than the input, and each window costs a DP over at most ``width`` vertices: a
handful of joins, where DP over the whole query grows exponentially with its relations. A window whose
joins are all as an exact DP over fixed sub-plans chose them (``exact``: a DP finish's joins) is skipped:
its fragments are nodes of that DP's tree, which is the cheapest over them, so the window cannot gain.
"""

from __future__ import annotations

from collections.abc import Mapping

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.enumerators.dpccp import dp_table
from rlqopt.optimizer.plan import Join, Leaf, Plan


def reoptimize_windows(
    ctx: PlanningContext, model: CostModel, plan: Plan, width: int, exact: Mapping[int, tuple[int, int]] | None = None
) -> Plan:
    """``plan`` with every window of up to ``width`` fragments replaced by its DP plan where that is cheaper.

    ``exact`` maps the union mask of each join an exact DP chose (over fixed sub-plans: a DP finish) to that
    join's (left, right) masks; a window whose every join is such a join, split so, is left as it is.
    """
    if width < 2:
        raise ValueError(f"a window needs at least 2 fragments, got {width}")

    def visit(node: Plan) -> Plan:
        if isinstance(node, Leaf):
            return node
        left, right = visit(node.left), visit(node.right)
        node = node if left is node.left and right is node.right else Join(left, right)
        fragments, inner = _window(node, width)
        if exact and all(exact.get(j.mask) == (j.left.mask, j.right.mask) for j in inner):
            return node
        current = sum(model.join(ctx, j.left.mask, j.right.mask) for j in inner)
        table = dp_table(ctx, model, tuple(sorted(fragments)))
        best = table[node.mask]
        if not best[0] < current:
            return node

        def build(mask: int) -> Plan:
            fixed = fragments.get(mask)
            return fixed if fixed is not None else Join(build(table[mask][1]), build(table[mask][2]))

        return build(node.mask)

    return visit(plan)


def _window(root: Join, width: int) -> tuple[dict[int, Plan], list[Join]]:
    """The fragments of ``root``'s window (mask -> sub-plan) and the joins above them (``root`` included).

    The fragment of most relations is opened first (the first of equals in the left-to-right order), so a
    window reaches into the larger, costlier side of a plan; a leaf cannot be opened.
    """
    frontier: list[Plan] = [root]
    inner: list[Join] = []
    while len(frontier) < width:
        joins = [k for k, p in enumerate(frontier) if isinstance(p, Join)]
        if not joins:
            break
        k = max(joins, key=lambda j: frontier[j].mask.bit_count())
        opened = frontier[k]
        assert isinstance(opened, Join)
        inner.append(opened)
        frontier[k : k + 1] = [opened.left, opened.right]
    return {p.mask: p for p in frontier}, inner
