"""Training tuples for DQ: epsilon-greedy walks of the join-order env (`optimizer.env`), each candidate labelled.

At each step every legal contraction c = (L, R) is scored by its own cost J(c) plus the best
linear completion V_ld(c(G)) of what remains (`LinearCompletion`). With probability 1 - epsilon
the walk takes the best contraction, otherwise a random one, so the learner also sees states off
the optimal path. Every scored candidate of every visited state becomes a tuple; its Bellman target is

    Q(G, c) = J(c) + gamma * V_ld(c(G)),

regressed in log space relative to the query's own left-deep optimum (or, optionally, to the best
candidate of the same state), so queries whose costs differ by orders of magnitude weigh alike.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.env import JoinOrderEnv, contract
from rlqopt.optimizer.featurize import Featurizer
from rlqopt.optimizer.learned.states import CompletionShape, LinearCompletion
from rlqopt.rl import Choice, episode

Guide = Callable[[np.ndarray, np.ndarray], int]  # (state features, candidate matrix) -> chosen row


@dataclass(frozen=True)
class StepSample:
    """One visited state: its features and, for each candidate, J(c) and V_ld(c(G))."""

    vertices: tuple[int, ...]
    state: np.ndarray  # [state_dim]
    candidates: np.ndarray  # [K, action_dim]
    step_costs: np.ndarray  # [K]
    rest_costs: np.ndarray  # [K]


@dataclass(frozen=True)
class QuerySamples:
    name: str
    n_relations: int
    scale: float  # V_ld of the whole query: targets are relative to it
    steps: tuple[StepSample, ...]

    @property
    def n_tuples(self) -> int:
        return sum(s.candidates.shape[0] for s in self.steps)


def sample(
    name: str,
    ctx: PlanningContext,
    model: CostModel,
    featurizer: Featurizer,
    epsilon: float,
    rng: np.random.Generator,
    episodes: int = 1,
    guide: Guide | None = None,
    completion: CompletionShape = "left_deep",
) -> QuerySamples:
    """``episodes`` epsilon-greedy walks over one query; each distinct visited state is kept once.

    The walk's greedy choice is the DP's best contraction, or, with ``guide``, the choice of a
    learned policy: labelling the states a trained planner actually reaches is how `train`'s
    refinement rounds teach it to recover from its own mistakes.
    """
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
    env = JoinOrderEnv({name: ctx}, model, featurizer)  # refuses a disconnected graph
    completion_cost = LinearCompletion(ctx, model, completion)
    seen: dict[tuple[int, ...], StepSample] = {}

    def choose(c: Choice) -> int:
        vertices, pairs = c.info["vertices"], c.info["pairs"]
        step = np.array([model.join(ctx, left, right) for left, right in pairs])
        rest = np.array([completion_cost.cost(contract(vertices, left, right)) for left, right in pairs])
        if vertices not in seen:
            seen[vertices] = StepSample(vertices, c.state, c.candidates, step, rest)
        if rng.random() < epsilon:
            return int(rng.integers(len(pairs)))
        if guide is not None:
            return guide(c.state, c.candidates)
        return int(np.argmin(step + rest))

    for _ in range(episodes):
        episode(env, choose, options={"query": name})
    start = tuple(1 << i for i in range(ctx.graph.n))
    return QuerySamples(name, ctx.graph.n, completion_cost.cost(start), tuple(seen.values()))


def sample_workload(
    contexts: dict[str, PlanningContext],
    model: CostModel,
    featurizer: Featurizer,
    epsilon: float,
    episodes: int,
    seed: int,
    on_query: Callable[[str], None] | None = None,
    completion: CompletionShape = "left_deep",
) -> dict[str, QuerySamples]:
    """`sample` for every query, each from its own generator seeded by (seed, query name).

    Per-query seeds make a query's tuples independent of which other queries are
    sampled with it, so learning curves and CV folds can share one sampling pass.
    """
    out = {}
    for name, ctx in contexts.items():
        rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
        out[name] = sample(name, ctx, model, featurizer, epsilon, rng, episodes, completion=completion)
        if on_query is not None:
            on_query(name)
    return out


Normalization = Literal["state", "query"]


def q_targets(samples: QuerySamples, gamma: float, normalization: Normalization = "query") -> np.ndarray:
    """log Q(G, c) with Q = J + gamma * V_ld(c(G)), for every tuple of a query in step order, relative to

    * ``"state"``: the best candidate of the same state (a log-advantage, 0 for the best). The featurisation
      does not describe which vertices are still unjoined, so the level of V(G) is noise to the network;
      dividing it out leaves only the differences greedy planning acts on.
    * ``"query"``: the query's own left-deep optimum (so only the scale of each query is removed).
    """
    if normalization not in ("state", "query"):
        raise ValueError(f"normalization must be 'state' or 'query', got {normalization!r}")
    out = []
    for step in samples.steps:
        values = np.maximum(step.step_costs + gamma * step.rest_costs, 1e-9)
        base = values.min() if normalization == "state" else max(samples.scale, 1e-9)
        out.append(np.log(values / base))
    return np.concatenate(out).astype(np.float32)
