"""The exact completion of a contraction state: the best linear plan over its vertices, memoised per query.

A state is a sorted tuple of disjoint vertex masks (each vertex a fixed sub-plan); its transitions
(`legal_pairs`, `contract`) are the join-order env's, `optimizer.env`. Sampling labels every
candidate contraction by the best linear completion of the state it leads to.
"""

from __future__ import annotations

import math
from typing import Literal

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel

CompletionShape = Literal["left_deep", "zigzag"]


class LinearCompletion:
    """The best linear completion over a set of fixed vertices, memoised by the vertex set for one query.

    Left-deep (the thesis's V_ld): f({v}) = 0 (a vertex is already built); f(S) = min over Y in S
    with S - Y connected of f(S - Y) + J(union(S - Y), Y). Zig-zag also lets Y take the left side,
    + min(J(rest, Y), J(Y, rest)), which covers right-deep completions too: CM2 rewards those, and
    a left-deep-only cost-to-go misprices every CM2 state. Cost models price a join from masks
    alone, so the memo is exact across candidates and steps.
    """

    def __init__(self, ctx: PlanningContext, model: CostModel, shape: CompletionShape = "left_deep") -> None:
        if shape not in ("left_deep", "zigzag"):
            raise ValueError(f"completion shape must be 'left_deep' or 'zigzag', got {shape!r}")
        self.ctx = ctx
        self.model = model
        self.zigzag = shape == "zigzag"
        self._memo: dict[tuple[int, ...], float] = {}
        self._connected: dict[int, bool] = {}

    def _is_connected(self, mask: int) -> bool:
        hit = self._connected.get(mask)
        if hit is None:
            hit = self._connected[mask] = self.ctx.graph.connected(mask)
        return hit

    def cost(self, vertices: tuple[int, ...]) -> float:
        if len(vertices) == 1:
            return 0.0
        hit = self._memo.get(vertices)
        if hit is not None:
            return hit
        union = sum(vertices)
        best = math.inf
        for k, last in enumerate(vertices):
            rest_mask = union & ~last
            if not self._is_connected(rest_mask):
                continue
            rest = vertices[:k] + vertices[k + 1 :]
            step = self.model.join(self.ctx, rest_mask, last)
            if self.zigzag:
                step = min(step, self.model.join(self.ctx, last, rest_mask))
            best = min(best, self.cost(rest) + step)
        self._memo[vertices] = best
        return best
