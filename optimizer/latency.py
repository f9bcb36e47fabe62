"""Fine-tuning a cost-model DQ model on measured execution latency, and measuring what it bought.

A cost model is cheap to query but only an estimate; executing a plan tells the truth but costs
real time. So, as DQ does, the Q-network is first trained on a cost model (`optimizer.learned`) and
then corrected on a small number of executions:

1. For every training query, take the current model's plan (what `LearnedPlanner` returns, beam
   search included), a few epsilon-greedy walks of its policy, and the cost model's own DPccp
   optimum. Each distinct plan is rendered into the query (`apply_plans`) and run with the engine's
   join reordering off (`Connector.run_with_join_order`), ``repeats`` times under a per-execution
   timeout; the median counts, and a timed-out run counts as the timeout.
2. Every (state, contraction) on an executed plan is labelled with the cost model's Q for it
   multiplied by ``best latency of an executed plan through it / latency of the reference plan``
   (the cost-model-only model's plan). The reference's own choices keep their cost-model
   targets; choices on faster plans are pulled down, those on slower ones pushed up, in the same
   units as every other training tuple, so the unlabelled candidates still anchor the network.
3. The Q-network continues training (`fit(init=...)`) on the cost-model tuples with those
   labels applied.

`compare` measures held-out queries the same way: the engine's own plan (native), the
cost-model-only model's plan and the fine-tuned model's plan, interleaved per repeat so drift in
the machine's load hits all three alike. A forced-order run also pays for the connector switching
join reordering off and back (two SET statements); results are checked to have the native row count.
"""

from __future__ import annotations

import json
import math
import statistics
import time
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import sqlglot
from sqlglot import exp

from rlqopt.connectors.base import Connector, QueryTimeout
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.extract import Block, ColumnsOf
from rlqopt.optimizer.learned import (
    LearnedModel,
    LearnedPlanner,
    QuerySamples,
    contract,
    fit,
    geometric_mean,
    legal_pairs,
    policy_guide,
    sample,
)
from rlqopt.optimizer.plan import Join, Leaf, Plan, validate
from rlqopt.optimizer.rewrite import apply_plans, find_blocks

Pair = tuple[int, int]
Tick = Callable[[], None]


class LatencyError(ValueError):
    """A query cannot be measured: no reorderable block, or a forced plan returned a different row count."""


@dataclass(frozen=True)
class LatencyConfig:
    """How much executing the fine-tuning and the held-out comparison may do."""

    rounds: int = 1  # execute -> fine-tune rounds
    plans_per_query: int = 3  # plans per training query and round: the model's own, then epsilon-greedy walks
    explore_epsilon: float = 0.3  # chance of a random contraction at each step of the non-greedy walks
    repeats: int = 3  # executions per plan while learning; the median counts
    heldout_repeats: int = 3  # executions per plan of the held-out comparisons, interleaved
    timeout_s: float = 10.0  # per execution; a timed-out run counts as this many seconds
    updates: int = 500  # gradient steps per fine-tuning round
    seed: int = 0
    correct_cardinalities: bool = True  # fit a correction of the estimator from EXPLAIN ANALYZE of the native plans
    arms: bool = True  # PostgreSQL: measure every query's hint-set arms and train the arm model on them
    arm_timeout_factor: float = 2.0  # an arm is cancelled after this many times its query's native latency
    arm_margin: float = 0.1  # the arm model's choice replaces native only when predicted this share faster
    arm_risk: float = 0.1  # ... after adding the out-of-bag bound that only this share of unseen arms ran past
    compare_orders: bool = True  # measure the held-out queries' join orders alone (native vs cost-only vs tuned)
    time_budget_s: float | None = None  # seconds for the phases that execute queries, in equal shares of what is left

    def __post_init__(self) -> None:
        if min(self.rounds, self.plans_per_query, self.repeats, self.heldout_repeats, self.updates) < 1:
            raise ValueError("latency rounds, plans_per_query, repeats, heldout_repeats and updates must be >= 1")
        if self.arm_timeout_factor <= 1.0 or not 0.0 <= self.arm_margin < 1.0 or not 0.0 < self.arm_risk < 1.0:
            raise ValueError("arm_timeout_factor must be > 1, arm_margin in [0, 1) and arm_risk in (0, 1)")
        if self.time_budget_s is not None and self.time_budget_s <= 0:
            raise ValueError(f"time_budget_s must be > 0, got {self.time_budget_s}")
        if not 0.0 <= self.explore_epsilon <= 1.0:
            raise ValueError(f"explore_epsilon must lie in [0, 1], got {self.explore_epsilon}")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s}")


@dataclass(frozen=True)
class Measurement:
    seconds: float  # median over the repeats; a timed-out run counts as the timeout
    timeouts: int
    rows: int | None  # None when every run timed out


@dataclass(frozen=True)
class LatencyQuery:
    """A workload query prepared for execution: its SQL, the native text for the engine, and its planning context.

    ``ctx`` plans the query's largest reorderable block, the one the DQ model is trained on.
    """

    name: str
    sql: str
    dialect: str  # of ``sql``
    ctx: PlanningContext

    def native_sql(self, engine_dialect: str) -> str:
        return sqlglot.parse_one(self.sql, read=self.dialect).sql(engine_dialect)

    def render(self, plan: Plan, columns_of: ColumnsOf, engine_dialect: str) -> str:
        """The query with its block's joins in ``plan``'s order (parsed afresh: apply_plans mutates the tree)."""
        statement = sqlglot.parse_one(self.sql, read=self.dialect)
        block = largest_block(statement, columns_of)
        if block.graph.n != self.ctx.graph.n:
            raise LatencyError(f"query {self.name!r}: its block no longer has {self.ctx.graph.n} relations")
        return apply_plans(statement, [(block, plan)], engine_dialect)


def largest_block(statement: exp.Expr, columns_of: ColumnsOf) -> Block:
    """The block `optimizer.learned.query_graph` trains on: the reorderable SELECT with the most relations."""
    blocks = [f.block for f in find_blocks(statement, columns_of) if f.block is not None]
    if not blocks:
        raise LatencyError("no reorderable SELECT block")
    return max(blocks, key=lambda b: b.graph.n)


Run = tuple[float, int | None]  # wall seconds (the limit when it ran out) and rows (None when it ran out)
_MIN_EXPLORE_S = 0.05  # an exploratory plan of a query that takes microseconds still gets this long


class RunCache:
    """Measured runs of a statement, by (SQL text, how it was run, time limit), reused across training runs.

    Training several models on one database (the folds of a cross-validation) executes the same statements
    under the same settings again and again: the native plans, the arms of the native order, every plan two
    folds' models agree on. A run measured once is a measurement; the cache hands it back instead of
    running it again. Keyed by the limit too, so a run cut short at one limit never answers for a longer one.
    """

    def __init__(self) -> None:
        self._runs: dict[tuple[str, str, float], list[Run]] = {}
        self.analyzed: dict[tuple[str, float], Any] = {}  # EXPLAIN ANALYZE output by (SQL text, limit)
        self.hits = 0

    def take(self, sql: str, how: str, limit: float, k: int) -> Run | None:
        """The k-th cached run of this statement (0-based), if that many were measured."""
        runs = self._runs.get((sql, how, limit), [])
        if k < len(runs):
            self.hits += 1
            return runs[k]
        return None

    def put(self, sql: str, how: str, limit: float, run: Run) -> None:
        self._runs.setdefault((sql, how, limit), []).append(run)

    def save(self, path: Path) -> None:
        """Write the measurements to `path` (JSON), so a later run on the same data can reuse them."""
        payload = {
            "runs": [[sql, how, limit, [list(r) for r in runs]] for (sql, how, limit), runs in self._runs.items()],
            "analyzed": [[sql, limit, plan] for (sql, limit), plan in self.analyzed.items()],
        }
        path.write_text(json.dumps(payload))

    @classmethod
    def load(cls, path: Path) -> RunCache:
        """The measurements saved at `path`, or an empty cache when there is none yet."""
        cache = cls()
        if not path.is_file():
            return cache
        data = json.loads(path.read_text())
        for sql, how, limit, runs in data["runs"]:
            cache._runs[(sql, how, float(limit))] = [(float(s), None if r is None else int(r)) for s, r in runs]
        for sql, limit, plan in data["analyzed"]:
            cache.analyzed[(sql, float(limit))] = plan
        return cache


class Executor:
    """Runs SQL on a connector under the config's timeout and repeats; counts what it ran."""

    def __init__(
        self, connector: Connector, config: LatencyConfig, on_execution: Tick | None = None,
        cache: RunCache | None = None,
    ) -> None:  # fmt: skip
        self.connector = connector
        self.config = config
        self.on_execution = on_execution
        self.cache = cache
        self.executions = 0
        self.timeouts = 0

    def run_once(self, sql: str, forced: bool, k: int = 0, timeout_s: float | None = None) -> Run:
        """Wall seconds (the limit when it ran out) and the row count (None on timeout); the k-th such run.

        `timeout_s` (default the config's) bounds this run: an exploratory plan gets a multiple of a known one.
        """
        timeout = self.config.timeout_s if timeout_s is None else min(timeout_s, self.config.timeout_s)
        how = "forced" if forced else "native"
        cached = self.cache.take(sql, how, timeout, k) if self.cache is not None else None
        if cached is not None:
            return cached
        start = time.perf_counter()
        rows: int | None
        try:
            if forced:
                rows = len(self.connector.run_with_join_order(sql, timeout).rows)
            else:
                rows = self.connector.run_timed(sql, timeout).rows
            seconds = time.perf_counter() - start
        except QueryTimeout:
            seconds, rows = timeout, None
            self.timeouts += 1
        self.executions += 1
        if self.cache is not None:
            self.cache.put(sql, how, timeout, (seconds, rows))
        if self.on_execution is not None:
            self.on_execution()
        return seconds, rows

    def measure(self, sql: str, forced: bool, timeout_s: float | None = None) -> Measurement:
        runs = [self.run_once(sql, forced, k, timeout_s) for k in range(self.config.repeats)]
        return summarise(runs)


def summarise(runs: Sequence[Run]) -> Measurement:
    rows = {r for _, r in runs if r is not None}
    if len(rows) > 1:
        raise LatencyError(f"one statement returned different row counts: {sorted(rows)}")
    return Measurement(statistics.median(s for s, _ in runs), sum(r is None for _, r in runs), next(iter(rows), None))


def _same_rows(query: LatencyQuery, measured: Iterable[Measurement]) -> None:
    """Every join order of one query returns the same rows; a differing count means a broken rewrite."""
    counts = {m.rows for m in measured if m.rows is not None}
    if len(counts) > 1:
        raise LatencyError(f"query {query.name!r}: its plans returned different row counts {sorted(counts)}")


# ---------------------------------------------------------------- walks


@dataclass(frozen=True)
class Walk:
    """One contraction sequence over a query, the plan it builds, and the visited states' training tuples.

    ``choices[i]`` is the index of ``pairs[i]`` in `legal_pairs` of the state ``samples.steps[i]`` (one per
    step: a single walk never revisits a state), so a (state, candidate) label needs no re-enumeration.
    """

    pairs: tuple[Pair, ...]
    choices: tuple[int, ...]
    plan: Plan
    samples: QuerySamples


Chooser = Callable[[tuple[int, ...], list[Pair], np.ndarray, np.ndarray], int]


def walk(query: LatencyQuery, learned: LearnedModel, choose: Chooser) -> Walk:
    """Walk ``query`` with `optimizer.learned.sample`, letting ``choose`` pick each contraction.

    `sample` offers a guide the state and the candidate matrix, whose rows follow `legal_pairs` of the
    current vertices; the guide here tracks those vertices so it can record the pair it took.
    """
    graph = query.ctx.graph
    vertices = tuple(1 << i for i in range(graph.n))
    taken: list[Pair] = []
    choices: list[int] = []
    visited: list[tuple[int, ...]] = []

    def guide(state: np.ndarray, candidates: np.ndarray) -> int:
        nonlocal vertices
        pairs = legal_pairs(graph, vertices)
        if candidates.shape[0] != len(pairs):
            raise LatencyError(f"query {query.name!r}: {candidates.shape[0]} candidate rows for {len(pairs)} pairs")
        k = choose(vertices, pairs, state, candidates)
        visited.append(vertices)
        taken.append(pairs[k])
        choices.append(k)
        vertices = contract(vertices, *pairs[k])
        return k

    config = learned.config
    rng = np.random.default_rng(0)  # unused: epsilon 0 leaves every choice to the guide
    samples = sample(
        query.name, query.ctx, learned.cost_model, learned.featurizer, 0.0, rng, 1, guide, completion=config.completion
    )
    if [step.vertices for step in samples.steps] != visited:  # the rows were not in legal_pairs order
        raise LatencyError(f"query {query.name!r}: the walk's states differ from the ones sample visited")
    plan = plan_of(taken, graph.n)
    validate(plan, graph)
    return Walk(tuple(taken), tuple(choices), plan, samples)


def plan_of(pairs: Iterable[Pair], n: int) -> Plan:
    plans: dict[int, Plan] = {1 << i: Leaf(i) for i in range(n)}
    for left, right in pairs:
        plans[left | right] = Join(plans.pop(left), plans.pop(right))
    if len(plans) != 1:
        raise LatencyError(f"{len(plans)} sub-plans left after the walk")
    return next(iter(plans.values()))


def pairs_of(plan: Plan) -> list[Pair]:
    """A contraction sequence building ``plan`` (post-order: both inputs before their join)."""
    out: list[Pair] = []

    def visit(node: Plan) -> int:
        if isinstance(node, Leaf):
            return 1 << node.rel
        left, right = visit(node.left), visit(node.right)
        out.append((left, right))
        return left | right

    visit(plan)
    return out


def explore(learned: LearnedModel, epsilon: float, rng: np.random.Generator) -> Chooser:
    """The policy's greedy choice, or with probability ``epsilon`` a random contraction."""
    guide = policy_guide(learned.policy)

    def choose(_vertices: tuple[int, ...], pairs: list[Pair], state: np.ndarray, candidates: np.ndarray) -> int:
        return int(rng.integers(len(pairs))) if rng.random() < epsilon else guide(state, candidates)

    return choose


def replay(plan: Plan) -> Chooser:
    remaining = pairs_of(plan)

    def choose(_vertices: tuple[int, ...], pairs: list[Pair], _state: np.ndarray, _candidates: np.ndarray) -> int:
        return pairs.index(remaining.pop(0))

    return choose


# ---------------------------------------------------------------- fine-tuning


@dataclass
class FineTuneStats:
    plans_executed: int = 0
    executions: int = 0
    timeouts: int = 0
    labelled_tuples: int = 0


def relabel(
    base: QuerySamples, extra: Iterable[QuerySamples], ratios: dict[tuple[tuple[int, ...], int], float]
) -> QuerySamples:
    """``base`` plus the states of ``extra`` it lacks, with the labelled candidates' Q scaled by their ratio."""
    steps = {s.vertices: s for s in base.steps}
    for more in extra:
        for s in more.steps:
            steps.setdefault(s.vertices, s)
    out = []
    for vertices, s in steps.items():
        scale = np.array([ratios.get((vertices, k), 1.0) for k in range(len(s.step_costs))])
        out.append(replace(s, step_costs=s.step_costs * scale, rest_costs=s.rest_costs * scale))
    return replace(base, steps=tuple(out))


def fine_tune(
    learned: LearnedModel,
    queries: Sequence[LatencyQuery],
    base_samples: dict[str, QuerySamples],
    connector: Connector,
    columns_of: ColumnsOf,
    config: LatencyConfig,
    on_execution: Tick | None = None,
    on_update: Callable[[int, float], None] | None = None,
    cache: RunCache | None = None,
    deadline: float | None = None,
) -> tuple[LearnedModel, FineTuneStats]:
    """``config.rounds`` rounds of executing plans of every training query and continuing training on them.

    ``base_samples`` are the cost-model tuples the model was trained on (by query name); queries without
    base samples are sampled afresh from the walks. Returns the fine-tuned model and what was executed.
    Past ``deadline`` (a `time.monotonic` value) no further query is executed; those executed still count.
    """
    executor = Executor(connector, config, on_execution, cache)
    stats = FineTuneStats()
    reference: dict[str, Measurement] = {}
    best: dict[str, dict[tuple[tuple[int, ...], int], float]] = {q.name: {} for q in queries}
    walks: dict[str, list[QuerySamples]] = {q.name: [] for q in queries}
    current = learned
    for round_ in range(config.rounds):
        planner = LearnedPlanner(current)  # one per round: it copies the network's weights
        for query in queries:
            if deadline is not None and time.monotonic() > deadline:
                break
            rng = np.random.default_rng([config.seed, round_, zlib.crc32(query.name.encode())])
            # The plan the current model would run (its planner's, beam search included) comes first.
            chosen = [walk(query, current, replay(planner.plan(query.ctx).plan))]
            chosen += [walk(query, current, explore(current, config.explore_epsilon, rng))
                       for _ in range(config.plans_per_query - 1)]  # fmt: skip
            if round_ == 0:  # the cost model's optimum: the plan a cost-only optimizer would run
                dp = enumerate_plan("dpccp", query.ctx, learned.cost_model).plan
                chosen.append(walk(query, current, replay(dp)))
            measured: dict[Plan, Measurement] = {}
            limit: float | None = None  # the model's own plan first, then the others within a multiple of it
            for w in chosen:
                if w.plan not in measured:
                    sql = query.render(w.plan, columns_of, connector.dialect)
                    measured[w.plan] = executor.measure(sql, True, limit)
                    if limit is None:
                        limit = max(_MIN_EXPLORE_S, config.arm_timeout_factor * measured[w.plan].seconds)
            _same_rows(query, measured.values())
            stats.plans_executed += len(measured)
            ref = reference.setdefault(query.name, measured[chosen[0].plan])
            for w in chosen:
                ratio = measured[w.plan].seconds / max(ref.seconds, 1e-9)
                for step, k in zip(w.samples.steps, w.choices, strict=True):
                    key = (step.vertices, k)
                    best[query.name][key] = min(best[query.name].get(key, math.inf), ratio)
                walks[query.name].append(w.samples)
        merged = []
        for query in queries:
            if not walks[query.name]:  # not reached before the deadline
                continue
            base = base_samples.get(query.name) or walks[query.name][0]
            merged.append(relabel(base, walks[query.name], best[query.name]))
        others = [s for name, s in base_samples.items() if not walks.get(name)]  # not executed (or past the deadline)
        current = fit(
            [*merged, *others], current.featurizer, current.cost_model, current.config, on_update,
            init=current.policy, updates=config.updates,
        )  # fmt: skip
    stats.executions, stats.timeouts = executor.executions, executor.timeouts
    stats.labelled_tuples = sum(len(v) for v in best.values())
    current.metrics = {**learned.metrics, "latency_final_loss": current.metrics["final_loss"]}
    return current, stats


# ---------------------------------------------------------------- held-out comparison


@dataclass(frozen=True)
class QueryLatency:
    name: str
    native: Measurement
    planners: dict[str, Measurement]


def compare(
    planners: dict[str, LearnedPlanner],
    queries: Sequence[LatencyQuery],
    connector: Connector,
    columns_of: ColumnsOf,
    config: LatencyConfig,
    on_query: Tick | None = None,
) -> list[QueryLatency]:
    """Per query: the engine's own plan and each planner's forced plan, run in turn ``repeats`` times."""
    executor = Executor(connector, config)
    out = []
    for query in queries:
        texts = {"native": query.native_sql(connector.dialect)}
        for label, planner in planners.items():
            texts[label] = query.render(planner.plan(query.ctx).plan, columns_of, connector.dialect)
        runs: dict[str, list[tuple[float, int | None]]] = {label: [] for label in texts}
        for k in range(config.heldout_repeats):
            for label, sql in texts.items():
                runs[label].append(executor.run_once(sql, label != "native", k))
        native = summarise(runs.pop("native"))
        measured = {label: summarise(r) for label, r in runs.items()}
        _same_rows(query, [native, *measured.values()])
        out.append(QueryLatency(query.name, native, measured))
        if on_query is not None:
            on_query()
    return out


def latency_metrics(results: Sequence[QueryLatency], tuned: str, baseline: str) -> dict[str, Any]:
    """Geometric means of the held-out latency ratios, and the totals they come from."""
    if not results:
        return {}
    native = [r.native.seconds for r in results]
    tuned_s = [r.planners[tuned].seconds for r in results]
    base_s = [r.planners[baseline].seconds for r in results]
    return {
        "latency_test_queries": len(results),
        "heldout_latency_geomean_vs_native": geometric_mean(
            t / max(n, 1e-9) for t, n in zip(tuned_s, native, strict=True)
        ),
        f"heldout_latency_geomean_{baseline}_vs_native": geometric_mean(
            b / max(n, 1e-9) for b, n in zip(base_s, native, strict=True)
        ),
        f"heldout_latency_geomean_vs_{baseline}": geometric_mean(
            t / max(b, 1e-9) for t, b in zip(tuned_s, base_s, strict=True)
        ),
        "heldout_latency_total_s": sum(tuned_s),
        f"heldout_latency_total_s_{baseline}": sum(base_s),
        "heldout_latency_total_s_native": sum(native),
        "heldout_latency_timeouts": sum(
            r.native.timeouts + sum(m.timeouts for m in r.planners.values()) for r in results
        ),
    }
