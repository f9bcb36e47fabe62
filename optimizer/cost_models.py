"""Cost models CM1, CM2, CM3 and C_out: pure functions of (plan, cardinalities).

Each model prices one join J(L, R) from the sizes of its inputs and output and
from whether an input is a base relation, so the cost of a plan is the sum of
J over its joins and dynamic programming over relation sets is exact for it.
The formulas, and why each favours its plan shape, are in docs/cost-models.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.plan import Plan, joins


def _is_leaf(mask: int) -> bool:
    return mask & (mask - 1) == 0


class CostModel(Protocol):
    @property
    def name(self) -> str: ...

    def join(self, ctx: PlanningContext, left: int, right: int) -> float:
        """J(L, R): the cost of joining the sub-plans over `left` and `right` (bitmasks), inputs excluded."""
        ...


@dataclass(frozen=True)
class Cout:
    """C_out: the size of every intermediate (and the final) result."""

    name: str = "cout"

    def join(self, ctx: PlanningContext, left: int, right: int) -> float:
        return ctx.rows(left | right)


@dataclass(frozen=True)
class CM1:
    """Main memory: index nested-loop into an indexed base relation on the right, else hash join.

    INL: |L| + |L⋈R| (one lookup per outer tuple, one step per match); the
    base relation on the right is never scanned. Hash join: |L| + |R| + |L⋈R|.
    """

    name: str = "cm1"

    def join(self, ctx: PlanningContext, left: int, right: int) -> float:
        out = ctx.rows(left | right)
        if _is_leaf(right) and ctx.probe_index[right.bit_length() - 1] & left:
            return ctx.rows(left) + out
        return ctx.rows(left) + ctx.rows(right) + out


@dataclass(frozen=True)
class CM2:
    """Hash-table reuse: the left input is the build side; hash tables on base relations already exist.

    Left input a base relation: |R| + |L⋈R| (probe only). Otherwise
    |L| + |R| + |L⋈R| (build L, probe R).
    """

    name: str = "cm2"

    def join(self, ctx: PlanningContext, left: int, right: int) -> float:
        out = ctx.rows(left | right)
        if _is_leaf(left):
            return ctx.rows(right) + out
        return ctx.rows(left) + ctx.rows(right) + out


@dataclass(frozen=True)
class CM3:
    """Memory budget of `budget` tuples: intermediates that fit stay in memory and are re-read for free.

    read(X) = |X| for a join result larger than the budget (written out and read back), else 0; base
    relations are scanned exactly once in every plan, so their reads are left out as a constant.
    J = read(L) + read(R) + |L⋈R|, plus 2·(|L|+|R|) when neither input fits (a partitioned hash join).
    """

    name: str = "cm3"
    budget: float = 10_000.0

    def _read(self, ctx: PlanningContext, mask: int) -> float:
        if _is_leaf(mask):
            return 0.0
        rows = ctx.rows(mask)
        return rows if rows > self.budget else 0.0

    def join(self, ctx: PlanningContext, left: int, right: int) -> float:
        rows_l, rows_r = ctx.rows(left), ctx.rows(right)
        cost = self._read(ctx, left) + self._read(ctx, right) + ctx.rows(left | right)
        if min(rows_l, rows_r) > self.budget:
            cost += 2.0 * (rows_l + rows_r)
        return cost


COST_MODELS: dict[str, CostModel] = {m.name: m for m in (CM1(), CM2(), CM3(), Cout())}


def get_cost_model(name: str) -> CostModel:
    try:
        return COST_MODELS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown cost model {name!r}; choose one of {', '.join(COST_MODELS)}") from None


def plan_cost(plan: Plan, model: CostModel, ctx: PlanningContext) -> float:
    return sum(model.join(ctx, j.left.mask, j.right.mask) for j in joins(plan))
