"""DQ, the learned join optimizer: regress Q(G, c) from features, then plan greedily on it.

Training data (`sample`): walk a query graph one contraction at a time. At each
step every legal contraction c = (L, R) is scored by its own cost J(c) plus the
best left-deep completion V_ld(c(G)) of what remains (System R's DP over the
current vertices, each vertex a fixed sub-plan). With probability 1 - epsilon
the walk takes the best contraction, otherwise a random one, so the learner
also sees states off the optimal path. Every scored candidate of every visited
state becomes a tuple; its Bellman target is

    Q(G, c) = J(c) + gamma * V_ld(c(G)),

regressed in log space relative to the query's own left-deep optimum (or,
optionally, to the best candidate of the same state), so queries whose costs
differ by orders of magnitude weigh alike.

Planning (`LearnedPlanner`): featurise the candidates of the current state that
are new (those involving the vertex just formed; the rest keep their Q) in one
matrix, score them with one forward pass, contract the argmin, repeat. That is
n - 1 batched inferences instead of a DP over every connected subset.
"""

from __future__ import annotations

import copy
import math
import time
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import sqlglot
import torch

from optimizer.context import PlanningContext
from optimizer.cost_models import CostModel, get_cost_model, plan_cost
from optimizer.enumerators import Enumerator, enumerate_plan
from optimizer.extract import ColumnsOf
from optimizer.featurize import PHYSICAL_OPS, Featurizer, QueryEncoding, Schema, max_predicates_of
from optimizer.graph import QueryGraph
from optimizer.plan import Join, Leaf, Plan, validate
from optimizer.q_scoring import NumpyMLP, QueryScorer
from optimizer.rewrite import find_blocks
from rl import (
    DQN,
    DQNConfig,
    MLPConfig,
    QNetworkSpec,
    QPolicy,
    ReplayBuffer,
    configure_blas_threads,
    configure_torch_threads,
    load_policy,
    save_policy,
    seeded,
)

Pair = tuple[int, int]  # (left vertex mask, right vertex mask)
Guide = Callable[[np.ndarray, np.ndarray], int]  # (state features, candidate matrix) -> chosen row


# ---------------------------------------------------------------- contraction states


def legal_pairs(graph: QueryGraph, vertices: Sequence[int]) -> list[Pair]:
    """Ordered pairs of distinct vertices joined by at least one edge (both orders: J is asymmetric)."""
    out: list[Pair] = []
    for a in vertices:
        reach = graph.neighbours(a)
        out.extend((a, b) for b in vertices if b != a and reach & b)
    return out


def contract(vertices: tuple[int, ...], left: int, right: int) -> tuple[int, ...]:
    return tuple(sorted([v for v in vertices if v not in (left, right)] + [left | right]))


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


# ---------------------------------------------------------------- training data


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


def _features(
    featurizer: Featurizer, enc: QueryEncoding, ctx: PlanningContext, model: CostModel, pairs: Sequence[Pair]
) -> np.ndarray:
    return featurizer.candidates(enc, pairs, *block_inputs(featurizer, ctx, model, pairs))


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
    graph = ctx.graph
    if len(graph.components()) != 1:
        raise ValueError(f"query {name!r}: the join graph is disconnected; DQ plans one connected graph")
    enc = featurizer.encode(graph, [ctx.selection_factor(i) for i in range(graph.n)])
    completion_cost = LinearCompletion(ctx, model, completion)
    start = tuple(1 << i for i in range(graph.n))
    seen: dict[tuple[int, ...], StepSample] = {}
    for _ in range(episodes):
        vertices = start
        while len(vertices) > 1:
            pairs = legal_pairs(graph, vertices)
            step = np.array([model.join(ctx, left, right) for left, right in pairs])
            rest = np.array([completion_cost.cost(contract(vertices, left, right)) for left, right in pairs])
            if vertices not in seen:
                features = _features(featurizer, enc, ctx, model, pairs)
                seen[vertices] = StepSample(vertices, enc.state, features, step, rest)
            if rng.random() < epsilon:
                k = int(rng.integers(len(pairs)))
            elif guide is not None:
                k = guide(seen[vertices].state, seen[vertices].candidates)
            else:
                k = int(np.argmin(step + rest))
            vertices = contract(vertices, *pairs[k])
    return QuerySamples(name, graph.n, completion_cost.cost(start), tuple(seen.values()))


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


# ---------------------------------------------------------------- the model


@dataclass(frozen=True)
class TrainConfig:
    gamma: float = 1.0
    normalization: Normalization = "query"
    completion: CompletionShape = "zigzag"
    epsilon: float = 0.1
    episodes: int = 3
    hidden: tuple[int, ...] = (128, 64)
    learning_rate: float = 1e-3
    batch_size: int = 128
    updates: int = 2000
    refine_rounds: int = 1
    seed: int = 0
    beam_width: int = 4  # used at plan time, not in training: the planner's beams (1 = greedy)

    def __post_init__(self) -> None:
        if self.completion not in ("left_deep", "zigzag"):
            raise ValueError(f"completion must be 'left_deep' or 'zigzag', got {self.completion!r}")
        if self.normalization not in ("state", "query"):
            raise ValueError(f"normalization must be 'state' or 'query', got {self.normalization!r}")
        if not 0.0 <= self.epsilon <= 1.0 or not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"epsilon and gamma must lie in [0, 1], got {self.epsilon} and {self.gamma}")
        if self.episodes < 1 or self.updates < 1 or self.refine_rounds < 0 or not self.hidden or self.beam_width < 1:
            raise ValueError("episodes, updates and beam_width must be >= 1, refine_rounds >= 0, hidden non-empty")

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["hidden"] = list(self.hidden)
        return data


@dataclass
class LearnedModel:
    """A trained Q-network with the featurizer and cost model it was trained for."""

    policy: QPolicy
    featurizer: Featurizer
    cost_model: CostModel
    config: TrainConfig
    metrics: dict[str, Any] = field(default_factory=dict)

    def save(self, directory: Path) -> Path:
        return save_policy(
            directory,
            self.policy,
            self.featurizer.describe(),
            extra={"cost_model": self.cost_model.name, "train": self.config.to_dict(), "metrics": self.metrics},
        )

    @classmethod
    def load(cls, directory: Path, featurizer: Featurizer) -> LearnedModel:
        """Load a saved model; raises rl.SchemaMismatchError if ``featurizer`` differs from the training one."""
        loaded = load_policy(directory, featurizer.describe())
        train = dict(loaded.manifest["train"])
        train["hidden"] = tuple(train["hidden"])
        return cls(
            loaded.policy,
            featurizer,
            get_cost_model(loaded.manifest["cost_model"]),
            TrainConfig(**train),
            loaded.manifest.get("metrics", {}),
        )


def featurizer_config(manifest_featurizer: dict[str, Any]) -> dict[str, Any]:
    """The Featurizer constructor arguments a manifest implies (the schema itself comes from the caller)."""
    return {
        "max_predicates": int(manifest_featurizer["max_predicates"]),
        "physical_block": bool(manifest_featurizer["physical_block"]),
        "index_block": bool(manifest_featurizer["index_block"]),
        "cardinality_block": bool(manifest_featurizer.get("cardinality_block", False)),
    }


def fit(
    samples: Iterable[QuerySamples],
    featurizer: Featurizer,
    cost_model: CostModel,
    config: TrainConfig,
    on_update: Callable[[int, float], None] | None = None,
    init: QPolicy | None = None,
    updates: int | None = None,
) -> LearnedModel:
    """Regress Q on the tuples of ``samples`` (Huber loss on terminal targets through the rl core).

    With ``init``, training continues from a copy of that policy's weights (a refinement round)
    for ``updates`` steps (default ``config.updates``); ``init`` itself is left as it was.
    """
    configure_torch_threads()
    data = list(samples)
    n_tuples = sum(s.n_tuples for s in data)
    if n_tuples == 0:
        raise ValueError("no training tuples: every training query has a single relation")
    spec = QNetworkSpec(featurizer.state_dim, featurizer.action_dim, MLPConfig(hidden=config.hidden))
    rng = seeded(config.seed)
    policy = copy.deepcopy(init) if init is not None else QPolicy(spec, sense="min", seed=config.seed)
    buffer = ReplayBuffer(capacity=n_tuples, feature_dim=spec.input_dim)
    for query in data:
        targets = iter(q_targets(query, config.gamma, config.normalization))
        for step in query.steps:
            for row in step.candidates:
                buffer.add(np.concatenate([step.state, row]), float(next(targets)), done=True)
    # Terminal transitions: the DP label is the whole target, so gamma enters through q_targets, not the TD step.
    algo = DQN(policy, DQNConfig(gamma=0.0, learning_rate=config.learning_rate, batch_size=config.batch_size))
    losses = algo.train(buffer, config.updates if updates is None else updates, rng, on_update)
    tail = losses[-max(1, len(losses) // 20) :]
    metrics = {"train_queries": len(data), "train_tuples": n_tuples, "final_loss": float(np.mean(tail))}
    return LearnedModel(policy, featurizer, cost_model, config, metrics)


def policy_guide(policy: QPolicy) -> Guide:
    """The greedy choice of ``policy`` as a `sample` guide."""

    def guide(state: np.ndarray, candidates: np.ndarray) -> int:
        return policy.best_index(policy.q_values(torch.from_numpy(state), torch.from_numpy(candidates)))

    return guide


def refine(
    learned: LearnedModel,
    samples: dict[str, QuerySamples],
    contexts: dict[str, PlanningContext],
    on_query: Callable[[str], None] | None = None,
    on_update: Callable[[int, float], None] | None = None,
) -> tuple[LearnedModel, dict[str, QuerySamples]]:
    """``config.refine_rounds`` rounds of: plan every training query with the current model, label each
    state it reaches that sampling never visited (J + V_ld for all candidates), continue training on the union.

    DP-guided walks only show states near the optimal path; a learned planner's first mistake takes it
    elsewhere, where it had no data. These rounds (DAgger-style) put its own states into the training set.
    """
    config = learned.config
    for round_ in range(config.refine_rounds):
        guide = policy_guide(learned.policy)
        merged = {}
        for name, ctx in contexts.items():
            rng = np.random.default_rng([config.seed, round_ + 1, zlib.crc32(name.encode())])
            extra = sample(
                name, ctx, learned.cost_model, learned.featurizer, 0.0, rng, 1, guide, completion=config.completion
            )
            known = {step.vertices for step in samples[name].steps}
            new_steps = tuple(step for step in extra.steps if step.vertices not in known)
            merged[name] = replace(samples[name], steps=samples[name].steps + new_steps)
            if on_query is not None:
                on_query(name)
        samples = {**samples, **merged}
        learned = fit(
            [samples[n] for n in contexts], learned.featurizer, learned.cost_model, config, on_update,
            init=learned.policy, updates=config.updates // 2,
        )  # fmt: skip
        learned.metrics["refine_rounds"] = round_ + 1
    return learned, samples


# ---------------------------------------------------------------- planning


@dataclass(frozen=True)
class LearnedPlan:
    plan: Plan
    planning_s: float


@dataclass(frozen=True)
class _Beam:
    """A partial plan: its vertices, their sub-plans, the legal pairs between them, and the cost of the joins done."""

    vertices: tuple[int, ...]
    plans: dict[int, Plan]
    pairs: list[Pair]
    cost: float

    def child(
        self, graph: QueryGraph, left: int, right: int, join_cost: float, vertices: tuple[int, ...] | None = None
    ) -> _Beam:
        """The partial plan after contracting (left, right); its legal pairs are updated, not re-enumerated.

        ``vertices`` is `contract` of this beam's vertices by the pair, when the caller has it already.
        """
        joined = left | right
        plans = dict(self.plans)
        plans[joined] = Join(plans.pop(left), plans.pop(right))
        reach = graph.neighbours(joined)
        near = [v for v in self.vertices if v & reach and v != left and v != right]
        pairs = [p for p in self.pairs if not (p[0] & joined or p[1] & joined)]
        pairs += [(joined, v) for v in near] + [(v, joined) for v in near]
        if vertices is None:
            vertices = contract(self.vertices, left, right)
        return _Beam(vertices, plans, pairs, self.cost + join_cost)


class LearnedPlanner:
    """Greedy descent (or a beam search) on predicted Q, with one batched scoring pass per contraction step.

    A candidate's features, and so its Q, depend only on its two input masks and the query (the state
    vector A_G is fixed per query), so a pair that survives a contraction keeps its Q, and every beam
    shares one table of them: each step scores only the pairs that involve a vertex just formed.
    Scoring runs the network's weights in numpy with the first layer split by feature block
    (`optimizer.q_scoring`), which plans as the torch forward pass on the full vectors does.

    ``beam_width`` (default: the model's ``config.beam_width``, stored in its manifest) > 1 keeps that
    many partial plans per depth and returns the cheapest complete one, or the greedy plan when that is
    cheaper, under the model's cost model.
    """

    name = "learned"

    def __init__(self, model: LearnedModel, beam_width: int | None = None) -> None:
        configure_torch_threads()
        configure_blas_threads()
        self.model = model
        self.beam_width = model.config.beam_width if beam_width is None else beam_width
        if self.beam_width < 1:
            raise ValueError(f"beam_width must be >= 1, got {self.beam_width}")
        self._mlp = NumpyMLP.from_policy(model.policy)
        self._sign = 1.0 if model.policy.sense == "min" else -1.0  # searches minimise sign * Q

    def plan(self, ctx: PlanningContext) -> LearnedPlan:
        start_time = time.perf_counter()
        graph, featurizer, model = ctx.graph, self.model.featurizer, self.model.cost_model
        if len(graph.components()) != 1:
            raise ValueError("the join graph is disconnected; DQ plans one connected graph")
        enc = featurizer.encode(graph, [ctx.selection_factor(i) for i in range(graph.n)])
        scorer = QueryScorer(featurizer, self._mlp, enc)
        q_of: dict[Pair, float] = {}

        def score(pairs: Iterable[Pair]) -> None:
            new = list(dict.fromkeys(pair for pair in pairs if pair not in q_of))
            if new:
                scores = scorer.score(new, *block_inputs(featurizer, ctx, model, new))
                q_of.update(zip(new, (self._sign * scores).tolist(), strict=True))

        leaves = tuple(1 << i for i in range(graph.n))
        start = _Beam(leaves, {v: Leaf(i) for i, v in enumerate(leaves)}, legal_pairs(graph, leaves), 0.0)
        greedy, first_q, costed = start, math.nan, self.beam_width > 1
        while len(greedy.vertices) > 1:
            score(greedy.pairs)
            left, right = min(greedy.pairs, key=q_of.__getitem__)  # first of equals: best_index's tie rule
            first_q = q_of[left, right] if greedy is start else first_q
            greedy = greedy.child(graph, left, right, model.join(ctx, left, right) if costed else 0.0)
        best = greedy
        if costed and graph.n > 2:
            best = min(self._beam(ctx, start, score, q_of, greedy.cost / _exp(first_q)), greedy, key=_cost)
        return LearnedPlan(best.plans[best.vertices[0]], time.perf_counter() - start_time)

    def _beam(
        self, ctx: PlanningContext, start: _Beam, score: Callable[[Iterable[Pair]], None], q_of: dict[Pair, float],
        scale: float,
    ) -> _Beam:  # fmt: skip
        """The cheapest complete plan of a beam search ranking children by cost so far + predicted cost-to-go.

        Q is log((J(c) + V(c(G))) / V(G_0)) for the query's start state G_0 (`q_targets`, "query"), so the
        predicted total of taking c in a beam is its cost so far plus V(G_0) * exp(Q). V(G_0) is estimated
        from the greedy plan (its cost over exp(Q) of its first step), which keeps the ranking in cost units.
        Two children that reach the same set of vertices have the same future: only the first ranked is kept.
        """
        graph, model = ctx.graph, self.model.cost_model
        beams = [start]
        while len(beams[0].vertices) > 1:
            pairs = [pair for beam in beams for pair in beam.pairs]
            score(pairs)
            owner = [k for k, beam in enumerate(beams) for _ in beam.pairs]
            q = np.clip(np.fromiter((q_of[p] for p in pairs), dtype=np.float64, count=len(pairs)), -700.0, 700.0)
            keys = np.array([beam.cost for beam in beams])[owner] + scale * np.exp(q)
            kept: dict[tuple[int, ...], _Beam] = {}
            for k in np.argsort(keys, kind="stable").tolist():
                (left, right), parent = pairs[k], beams[owner[k]]
                vertices = contract(parent.vertices, left, right)
                if vertices not in kept:
                    kept[vertices] = parent.child(graph, left, right, model.join(ctx, left, right), vertices)
                    if len(kept) == self.beam_width:
                        break
            beams = list(kept.values())
        return min(beams, key=_cost)

    def enumerator(self) -> Enumerator:
        """This planner in the classical enumerators' calling convention (ctx, cost model, seed) -> Plan."""

        def search(ctx: PlanningContext, model: CostModel, seed: int = 0) -> Plan:
            if model.name != self.model.cost_model.name:
                raise ValueError(
                    f"this model was trained for cost model {self.model.cost_model.name!r}, not {model.name!r}"
                )
            return self.plan(ctx).plan

        return search


def _cost(beam: _Beam) -> float:
    return beam.cost


def _exp(q: float) -> float:
    """exp of a predicted log-cost, clipped so an untrained network's outputs cannot overflow."""
    return math.exp(min(max(q, -700.0), 700.0))


def featurizer_for(
    schema: Schema, graphs: Iterable[QueryGraph], index_block: bool = True, cardinality_block: bool = False
) -> Featurizer:
    """The featurizer for a schema and workload: N is the most join predicates of any workload query."""
    return Featurizer(schema, max_predicates_of(graphs), index_block=index_block, cardinality_block=cardinality_block)


def query_graph(sql: str, dialect: str, columns_of: ColumnsOf) -> QueryGraph:
    """The largest reorderable SELECT block of a workload query (JOB and TPC-H queries train on that one)."""
    found = find_blocks(sqlglot.parse_one(sql, read=dialect), columns_of)
    blocks = [f.block for f in found if f.block is not None]
    if not blocks:
        reasons = "; ".join(f.reason or "" for f in found)
        raise ValueError(f"no reorderable SELECT block: {reasons or 'no SELECT'}")
    return max(blocks, key=lambda b: b.graph.n).graph


def relative_costs(
    planner: LearnedPlanner, contexts: dict[str, PlanningContext], reference: str = "dpccp"
) -> dict[str, float]:
    """cost(learned plan) / cost(reference enumerator's plan) per query, both priced by the model's cost model."""
    model = planner.model.cost_model
    out = {}
    for name, ctx in contexts.items():
        plan = planner.plan(ctx).plan
        validate(plan, ctx.graph)
        ref = enumerate_plan(reference, ctx, model).cost
        out[name] = plan_cost(plan, model, ctx) / max(ref, 1e-12)
    return out


def geometric_mean(values: Iterable[float]) -> float:
    arr = np.asarray(list(values), dtype=np.float64)
    return float(np.exp(np.log(arr).mean())) if arr.size else float("nan")
