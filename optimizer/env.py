"""Join ordering as a Gymnasium environment: the state is a query graph's current contraction, an action
one contraction of two connected sub-plans, the reward minus that join's cost under the cost model.

An episode contracts the query graph G one pair at a time until one vertex (the plan) is left, so its
return is minus the plan's cost (divided by ``reward_scale``): V(G) = min_c J(c) + V(c(G)) with the
signs turned. Legal contractions differ per state, so the observation carries them as candidate
feature vectors (`rl.env`'s candidate observations): ``obs["state"]`` is the query's A_G, row k of
``obs["candidates"]`` the features of contraction k, exactly as the learned planner featurises them
(`block_inputs`, `Featurizer.candidates`), and action k takes it. ``info`` names the query, the current
vertices (disjoint relation masks), the legal pairs in row order, the cost so far and, at the end, the plan.

The state transition lives here (`legal_pairs`, `contract`), so every walk over contractions,
`optimizer.learned.sampling`'s DP-labelled walks (and through it latency fine-tuning's) and
`rl.DQN.learn`'s online episodes, is a walk of this env.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.featurize import PHYSICAL_OPS, Featurizer, QueryEncoding
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.plan import Join, Leaf, Plan

Pair = tuple[int, int]  # (left vertex mask, right vertex mask)


def legal_pairs(graph: QueryGraph, vertices: Sequence[int]) -> list[Pair]:
    """Ordered pairs of distinct vertices joined by at least one edge (both orders: J is asymmetric)."""
    out: list[Pair] = []
    for a in vertices:
        reach = graph.neighbours(a)
        out.extend((a, b) for b in vertices if b != a and reach & b)
    return out


def contract(vertices: tuple[int, ...], left: int, right: int) -> tuple[int, ...]:
    return tuple(sorted([v for v in vertices if v not in (left, right)] + [left | right]))


def physical_labels(ctx: PlanningContext, model: CostModel, pairs: Sequence[Pair]) -> list[int]:
    """The operator the cost model's formula implies: index-NL where CM1 would probe an index, else hash."""
    labels = []
    for left, right in pairs:
        inl = model.name == "cm1" and right & (right - 1) == 0 and ctx.probe_index[right.bit_length() - 1] & left
        labels.append(PHYSICAL_OPS.index("index_nl") if inl else PHYSICAL_OPS.index("hash"))
    return labels


def block_inputs(
    featurizer: Featurizer, ctx: PlanningContext, model: CostModel, pairs: Sequence[Pair]
) -> tuple[list[int] | None, list[tuple[float, float, float]] | None]:
    """The physical labels and cardinalities `Featurizer.candidates` needs for ``pairs`` (None for a block off)."""
    labels = physical_labels(ctx, model, pairs) if featurizer.physical_block else None
    rows = (
        [(ctx.rows(lm), ctx.rows(rm), ctx.rows(lm | rm)) for lm, rm in pairs] if featurizer.cardinality_block else None
    )
    return labels, rows


def encode(featurizer: Featurizer, ctx: PlanningContext) -> QueryEncoding:
    """The featurizer's per-query encoding, with each relation's selection reduction factor."""
    return featurizer.encode(ctx.graph, [ctx.selection_factor(i) for i in range(ctx.graph.n)])


class JoinOrderEnv(gym.Env[dict[str, np.ndarray], np.int64]):
    """The contractions of one query at a time, drawn from ``contexts`` (by name).

    ``reset(options={"query": name})`` picks the query; without it the env's seeded generator draws one.
    ``reward_scale[name]`` divides that query's rewards (1 when absent): queries whose costs differ by
    orders of magnitude can then train one network, e.g. with each query's optimum as its scale.
    A row's features depend only on its pair and the query, so they are kept while the query stays.
    """

    def __init__(
        self,
        contexts: Mapping[str, PlanningContext],
        cost_model: CostModel,
        featurizer: Featurizer,
        reward_scale: Mapping[str, float] | None = None,
    ) -> None:
        if not contexts:
            raise ValueError("JoinOrderEnv needs at least one query")
        for name, ctx in contexts.items():
            if len(ctx.graph.components()) != 1:
                raise ValueError(f"query {name!r}: the join graph is disconnected; DQ plans one connected graph")
        self.contexts, self.cost_model, self.featurizer = dict(contexts), cost_model, featurizer
        self.reward_scale = dict(reward_scale or {})
        n_max = max(ctx.graph.n for ctx in self.contexts.values())
        row = spaces.Box(-np.inf, np.inf, (featurizer.action_dim,), np.float32)
        self.observation_space: spaces.Dict = spaces.Dict(  # type: ignore[assignment]
            {
                "state": spaces.Box(-np.inf, np.inf, (featurizer.state_dim,), np.float32),
                "candidates": spaces.Sequence(row, stack=True),
            }
        )
        self.max_candidates = max(1, n_max * (n_max - 1))  # the most legal pairs any state has
        self.action_space = spaces.Discrete(self.max_candidates)
        self.query = ""
        self.vertices: tuple[int, ...] = ()
        self.pairs: list[Pair] = []
        self.plans: dict[int, Plan] = {}
        self.cost = 0.0
        self._encoding: QueryEncoding | None = None
        self._rows: dict[Pair, np.ndarray] = {}

    @property
    def ctx(self) -> PlanningContext:
        return self.contexts[self.query]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        names = list(self.contexts)
        query = (options or {}).get("query") or names[int(self.np_random.integers(len(names)))]
        if query not in self.contexts:
            raise KeyError(f"JoinOrderEnv has no query {query!r}")
        if query != self.query or self._encoding is None:
            self.query, self._rows = query, {}
            self._encoding = encode(self.featurizer, self.ctx)
        self.vertices = tuple(1 << i for i in range(self.ctx.graph.n))
        self.plans = {v: Leaf(i) for i, v in enumerate(self.vertices)}
        self.pairs = legal_pairs(self.ctx.graph, self.vertices)
        self.cost = 0.0
        return self._observation(), self._info()

    def step(self, action: np.int64 | int) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if not 0 <= int(action) < len(self.pairs):
            raise ValueError(f"action {action} is not one of the {len(self.pairs)} legal contractions of this state")
        left, right = self.pairs[int(action)]
        join_cost = self.cost_model.join(self.ctx, left, right)
        self.cost += join_cost
        self.plans[left | right] = Join(self.plans.pop(left), self.plans.pop(right))
        self.vertices = contract(self.vertices, left, right)
        self.pairs = legal_pairs(self.ctx.graph, self.vertices)
        terminated = len(self.vertices) == 1
        reward = -join_cost / self.reward_scale.get(self.query, 1.0)
        return self._observation(), reward, terminated, False, self._info()

    def _observation(self) -> dict[str, np.ndarray]:
        assert self._encoding is not None
        missing = [pair for pair in self.pairs if pair not in self._rows]
        if missing:
            labels, rows = block_inputs(self.featurizer, self.ctx, self.cost_model, missing)
            rows_of = self.featurizer.candidates(self._encoding, missing, labels, rows)
            self._rows.update(zip(missing, rows_of, strict=True))
        candidates = np.zeros((len(self.pairs), self.featurizer.action_dim), np.float32)
        for k, pair in enumerate(self.pairs):
            candidates[k] = self._rows[pair]
        return {"state": self._encoding.state.copy(), "candidates": candidates}

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {
            "query": self.query,
            "vertices": self.vertices,
            "pairs": list(self.pairs),
            "action_mask": np.arange(self.max_candidates) < len(self.pairs),
            "cost": self.cost,
        }
        if len(self.vertices) == 1:
            info["plan"] = self.plans[self.vertices[0]]
        return info
