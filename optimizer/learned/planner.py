"""Planning with a trained DQ model: greedy descent on predicted Q, or a beam search ranked by it.

Featurise the candidates of the current state that are new (those involving the vertex just
formed; the rest keep their Q) in one matrix, score them with one forward pass, contract the
argmin, repeat. That is n - 1 batched inferences instead of a DP over every connected subset.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel, plan_cost
from rlqopt.optimizer.enumerators import Enumerator, get_enumerator
from rlqopt.optimizer.enumerators.dpccp import dp_table, dpccp
from rlqopt.optimizer.enumerators.windows import reoptimize_windows
from rlqopt.optimizer.env import Pair, block_inputs, contract, encode, legal_pairs
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.learned.model import LearnedModel
from rlqopt.optimizer.learned.scoring import NumpyMLP, QueryScorer
from rlqopt.optimizer.plan import Join, Leaf, Plan
from rlqopt.optimizer.threads import configure_threads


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
    exact: dict[int, tuple[int, int]] = field(default_factory=dict)  # the DP finish's joins: mask -> split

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
    """Greedy descent (or a beam search) on predicted Q, with one batched scoring pass per contraction step,
    handing the last few vertices to exact DP.

    A candidate's features, and so its Q, depend only on its two input masks and the query (the state
    vector A_G is fixed per query), so a pair that survives a contraction keeps its Q, and every beam
    shares one table of them: each step scores only the pairs that involve a vertex just formed.
    Scoring runs the network's weights in numpy with the first layer split by feature block
    (`optimizer.learned.scoring`), which plans as the torch forward pass on the full vectors does.

    Two exact steps bracket the network (settings default to the model's `TrainConfig`, stored in its
    manifest). ``dp_threshold`` works as PostgreSQL's geqo_threshold: a query of fewer relations is
    planned by DPccp, which is exact and, that small, no slower than the network (0: never). A larger
    one descends on Q until ``dp_finish`` vertices remain, and DPccp over those vertices (each a fixed
    sub-plan) finishes every candidate exactly (1: no finish): the network makes the many early choices
    an exhaustive search cannot afford, the DP the last ones, which it can. The two differ because a
    finish runs once per candidate (the greedy plan and every beam) and its cost about doubles per vertex.

    ``beam_width`` > 1 keeps that many partial plans per depth and returns the cheapest finished one, or
    the finished greedy plan when that is cheaper, under the model's cost model.

    A query of at least ``greedy_threshold`` relations (0: never) descends greedily instead (width 1)
    and its finished plan is re-optimised by DP over windows of ``greedy_window`` fragments (1: no
    polish): the beam doubles the descent's work, which at that size is most of the planning time, and
    on JOB's 17-relation queries the windows lowered the cost where the beam did not (docs/rl.md, "Large
    queries"). Windows inside the DP finish are skipped: that part of the plan is optimal over its
    fragments already.

    Optionally (both off by default: on held-out JOB folds they bought little for their time, see
    docs/results/learned-planning-time.md) the learned plan is then polished by exact DP over windows of
    ``window`` fragments (`reoptimize_windows`; 1: off), which only ever lowers its cost, and the
    ``rival`` enumerator's plan (e.g. "goo"; "": none), polished the same way, is served instead when the
    cost model prices it lower: a greedy on the cost model itself costs a fraction of the descent and,
    where the network errs, often errs elsewhere.
    """

    name = "learned"

    def __init__(
        self,
        model: LearnedModel,
        beam_width: int | None = None,
        dp_threshold: int | None = None,
        dp_finish: int | None = None,
        window: int | None = None,
        rival: str | None = None,
        greedy_threshold: int | None = None,
        greedy_window: int | None = None,
    ) -> None:
        configure_threads()
        self.model = model
        config = model.config
        config = replace(  # TrainConfig checks the values
            config,
            beam_width=config.beam_width if beam_width is None else beam_width,
            dp_threshold=config.dp_threshold if dp_threshold is None else dp_threshold,
            dp_finish=config.dp_finish if dp_finish is None else dp_finish,
            window=config.window if window is None else window,
            rival=config.rival if rival is None else rival,
            greedy_threshold=config.greedy_threshold if greedy_threshold is None else greedy_threshold,
            greedy_window=config.greedy_window if greedy_window is None else greedy_window,
        )
        self.beam_width, self.dp_threshold, self.dp_finish = config.beam_width, config.dp_threshold, config.dp_finish
        self.window, self._rival = config.window, get_enumerator(config.rival) if config.rival else None
        self.greedy_threshold, self.greedy_window = config.greedy_threshold, config.greedy_window
        self._mlp = NumpyMLP.from_policy(model.policy)
        self._sign = 1.0 if model.policy.sense == "min" else -1.0  # searches minimise sign * Q

    def plan(self, ctx: PlanningContext) -> LearnedPlan:
        start_time = time.perf_counter()
        graph, featurizer, model = ctx.graph, self.model.featurizer, self.model.cost_model
        if len(graph.components()) != 1:
            raise ValueError("the join graph is disconnected; DQ plans one connected graph")
        if graph.n < self.dp_threshold:
            return LearnedPlan(dpccp(ctx, model), time.perf_counter() - start_time)
        enc = encode(featurizer, ctx)
        scorer = QueryScorer(featurizer, self._mlp, enc)
        q_of: dict[Pair, float] = {}

        def score(pairs: Iterable[Pair]) -> None:
            new = list(dict.fromkeys(pair for pair in pairs if pair not in q_of))
            if new:
                scores = scorer.score(new, *block_inputs(featurizer, ctx, model, new))
                q_of.update(zip(new, (self._sign * scores).tolist(), strict=True))

        rest = self.dp_finish  # vertices left to the DP finish
        leaves = tuple(1 << i for i in range(graph.n))
        start = _Beam(leaves, {v: Leaf(i) for i, v in enumerate(leaves)}, legal_pairs(graph, leaves), 0.0)
        large = 0 < self.greedy_threshold <= graph.n
        width, window = (1, self.greedy_window) if large else (self.beam_width, self.window)
        greedy, costed = start, width > 1
        before_last, last_q = 0.0, math.nan  # the greedy's cost before its last learned step, and that step's Q
        while len(greedy.vertices) > rest:
            score(greedy.pairs)
            left, right = min(greedy.pairs, key=q_of.__getitem__)  # first of equals: best_index's tie rule
            before_last, last_q = greedy.cost, q_of[left, right]
            greedy = greedy.child(graph, left, right, model.join(ctx, left, right) if costed else 0.0)
        tables: dict[tuple[int, ...], dict[int, tuple[float, int, int]]] = {}
        best = greedy = self._finish(ctx, greedy, tables)
        if costed and graph.n > max(rest, 2):  # a beam has choices to make
            scale = (greedy.cost - before_last) / _exp(last_q)
            beams = self._beam(ctx, start, score, q_of, scale, rest, width)
            best = min([*(self._finish(ctx, beam, tables) for beam in beams), greedy], key=_cost)
        polished = self._polished(ctx, best.plans[best.vertices[0]], window, best.exact)
        return LearnedPlan(polished, time.perf_counter() - start_time)

    def _polished(self, ctx: PlanningContext, learned: Plan, window: int, exact: dict[int, tuple[int, int]]) -> Plan:
        """The cheaper of the learned plan and the rival's, each after window re-optimisation (learned on ties).

        ``exact`` holds the learned plan's joins that an exact DP built, whose windows cannot gain.
        """
        model = self.model.cost_model
        plans = [learned] if self._rival is None else [learned, self._rival(ctx, model, 0)]
        if window > 1:
            plans = [reoptimize_windows(ctx, model, plan, window, exact if plan is learned else None)
                     for plan in plans]  # fmt: skip
        return min(plans, key=lambda plan: plan_cost(plan, model, ctx)) if len(plans) > 1 else plans[0]

    def _finish(
        self, ctx: PlanningContext, beam: _Beam, tables: dict[tuple[int, ...], dict[int, tuple[float, int, int]]]
    ) -> _Beam:
        """``beam`` completed by exact DP over its vertices, each a fixed sub-plan (itself when it is complete).

        The DP depends only on the vertex masks, not on how each was built, so partial plans that reach the
        same vertices (the greedy one and a beam, often) share one table through ``tables``.
        """
        if len(beam.vertices) == 1:
            return beam
        table = tables.get(beam.vertices)
        if table is None:
            table = tables[beam.vertices] = dp_table(ctx, self.model.cost_model, beam.vertices)

        built: dict[int, tuple[int, int]] = {}

        def build(mask: int) -> Plan:
            fixed = beam.plans.get(mask)
            if fixed is not None:
                return fixed
            _, left, right = table[mask]
            built[mask] = left, right
            return Join(build(left), build(right))

        full = sum(beam.vertices)
        return _Beam((full,), {full: build(full)}, [], beam.cost + table[full][0], built)

    def _beam(
        self, ctx: PlanningContext, start: _Beam, score: Callable[[Iterable[Pair]], None], q_of: dict[Pair, float],
        scale: float, rest: int, width: int,
    ) -> list[_Beam]:  # fmt: skip
        """The partial plans of ``rest`` vertices a beam search reaches, ranking children by cost so far + predicted
        cost-to-go.

        Q is log((J(c) + V(c(G))) / V(G_0)) for the query's start state G_0 (`q_targets`, "query"), so the
        predicted total of taking c in a beam is its cost so far plus V(G_0) * exp(Q). ``scale`` estimates
        V(G_0) from the greedy pass: what its last learned step actually cost to go (that join plus the exact
        DP finish) over exp(Q) of that step. That cost-to-go is optimal from there on, as Q's target is; the
        first step's (the whole greedy plan) also carries every later greedy mistake, and an overstated
        V(G_0) lets the predicted cost-to-go swamp the exact cost so far (docs/rl.md has a measured case).
        Two children that reach the same set of vertices have the same future: only the first ranked is kept.
        """
        graph, model = ctx.graph, self.model.cost_model
        beams = [start]
        while len(beams[0].vertices) > rest:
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
                    if len(kept) == width:
                        break
            beams = list(kept.values())
        return beams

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
