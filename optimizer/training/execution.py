"""The pipeline phases that run queries on the engine: observed cardinalities, and the arms of each query.

* `observe_cardinalities`: EXPLAIN ANALYZE of each training query's native plan; every join and scan that
  ran to completion is a true sub-join size, and `optimizer.correction` fits the estimator's correction on
  them (sim-to-real: the cost model the Q-network is pre-trained on is the corrected one).
* `measure_arms` (PostgreSQL): each training query's arms (`optimizer.arms`: the native and the learned
  order, each under every hint set) run once each, native `repeats` times, each variant under a timeout of
  `timeout_factor` x native's latency, as Balsa bounds its explorations; the measured log ratios train the
  arm model.
* `compare_served`: the held-out queries run natively and as the arm the model would choose, interleaved.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from rlqopt.connectors import Connector, QueryTimeout
from rlqopt.connectors.scaleout.replicas import Replicas
from rlqopt.optimizer.arms.features import PlanCost, arm_features
from rlqopt.optimizer.arms.hints import Proposal, proposals
from rlqopt.optimizer.arms.model import ArmModel, ArmSample
from rlqopt.optimizer.arms.predict import plan_costs, with_predictions
from rlqopt.optimizer.correction import Observation, duckdb_observations, postgres_observations
from rlqopt.optimizer.extract import ColumnsOf
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.latency import LatencyError, LatencyQuery, RunCache
from rlqopt.optimizer.learned import LearnedPlanner

Tick = Callable[[], None]
ObservedQuery = tuple[QueryGraph, list[Observation], Callable[[int], float]]


def analyze(connector: Connector, sql: str, timeout_s: float) -> Any:
    """EXPLAIN ANALYZE's raw plan, or None past the limit: the unit a replica runs for the cost-model samples."""
    try:
        return connector.explain_analyze(sql, timeout_s)
    except QueryTimeout:
        return None


def observe_cardinalities(
    connector: Connector,
    queries: Sequence[LatencyQuery],
    timeout_s: float,
    tick: Tick,
    cache: RunCache | None = None,
    deadline: float | None = None,
    replicas: Replicas | None = None,
) -> tuple[list[ObservedQuery], int]:
    """Per query, the true sizes its native plan showed; and how many queries ran past `timeout_s` (skipped).

    Past `deadline` (a `time.monotonic` value) no further query is run. With `replicas` the queries not in
    `cache` run on the replicas' actors at once (the deadline then applies before they are sent).
    """
    analyzed = cache.analyzed if cache is not None else {}
    chosen: list[tuple[LatencyQuery, str]] = []
    for query in queries:
        if deadline is not None and time.monotonic() > deadline:
            break
        chosen.append((query, query.native_sql(connector.dialect)))
    missing = [sql for _, sql in chosen if (sql, timeout_s) not in analyzed]
    if replicas is not None and missing:
        for sql, raw in zip(missing, replicas.map(analyze, [(sql, timeout_s) for sql in missing]), strict=True):
            if raw is not None:
                analyzed[(sql, timeout_s)] = raw
    out: list[ObservedQuery] = []
    timeouts = 0
    for query, sql in chosen:
        raw = analyzed.get((sql, timeout_s))
        if raw is None and replicas is None:
            raw = analyze(connector, sql, timeout_s)
            if raw is not None:
                analyzed[(sql, timeout_s)] = raw
        if raw is None:
            timeouts += 1
        else:
            graph = query.ctx.graph
            observed = postgres_observations(graph, raw) if connector.dialect == "postgres" else (
                duckdb_observations(graph, raw)
            )  # fmt: skip
            out.append((graph, observed, query.ctx.rows))
        tick()
    return out, timeouts


@dataclass(frozen=True)
class ArmRun:
    query: str
    arm: str
    seconds: float  # median for native; the limit when it timed out
    timed_out: bool


def _run(
    connector: Connector, p: Proposal, timeout_s: float, cache: RunCache | None = None, k: int = 0
) -> tuple[float | None, int | None]:
    """Seconds and rows of the k-th run of an arm, or (None, None) past the limit."""
    from rlqopt.connectors.postgres import PostgresConnector

    if not isinstance(connector, PostgresConnector):
        raise ValueError("arms with planner settings run on PostgreSQL only")
    how = repr(p.settings)
    cached = cache.take(p.sql, how, timeout_s, k) if cache is not None else None
    if cached is not None:
        return (None, None) if cached[1] is None else cached
    try:
        run = connector.run_timed(p.sql, timeout_s, settings=dict(p.settings))
        result: tuple[float | None, int | None] = (run.seconds, run.rows)
    except QueryTimeout:
        result = (None, None)
    if cache is not None:
        cache.put(p.sql, how, timeout_s, (timeout_s if result[0] is None else result[0], result[1]))
    return result


def _limit(native_s: float, config_timeout_s: float, timeout_factor: float, min_timeout_s: float) -> float:
    return min(config_timeout_s, max(min_timeout_s, timeout_factor * native_s))


@dataclass(frozen=True)
class QueryRuns:
    """One query's executions in a training round: native `repeats` times, then each other arm once under
    `limit` (None where native itself never finished). Seconds and rows are None past a timeout."""

    native: list[tuple[float | None, int | None]]
    arms: list[tuple[float | None, int | None]] | None
    limit: float


def execute_arms(
    connector: Connector,
    name: str,
    offered: Sequence[Proposal],
    repeats: int,
    timeout_s: float,
    timeout_factor: float,
    min_timeout_s: float,
    cache: RunCache | None = None,
    tick: Tick | None = None,
) -> QueryRuns:
    """Run one query's arms on `connector`, each under its own timeout, checking every arm returns native's rows.

    Everything a round executes goes through here, on the training connector or on a replica's actor
    (`connectors.scaleout.replicas`), so the timeouts and the row-count check are the same either way."""
    native = [_run(connector, offered[0], timeout_s, cache, k) for k in range(repeats)]
    if tick is not None:
        tick()
    finished = [s for s, _ in native if s is not None]
    if not finished:  # the native plan itself ran past the limit: nothing to compare against
        return QueryRuns(native, None, timeout_s)
    rows = {r for _, r in native if r is not None}
    limit = _limit(statistics.median(finished), timeout_s, timeout_factor, min_timeout_s)
    runs = []
    for p in offered[1:]:
        seconds, got = _run(connector, p, limit, cache)
        if tick is not None:
            tick()
        if got is not None and got not in rows:
            raise LatencyError(f"query {name!r}: arm {p.label} returned {got} rows, native {sorted(rows)}")
        runs.append((seconds, got))
    return QueryRuns(native, runs, limit)


def _labelled(
    name: str, offered: Sequence[Proposal], costs: Sequence[PlanCost], ctx_n: int, executed: QueryRuns, timeout_s: float
) -> tuple[list[ArmSample], list[ArmRun]]:
    """The training tuples of one query's executions: each arm's log latency ratio to native."""
    if executed.arms is None:
        return [], [ArmRun(name, offered[0].label, timeout_s, True)]
    native_s = statistics.median([s for s, _ in executed.native if s is not None])
    samples, runs = [], [ArmRun(name, offered[0].label, native_s, False)]
    for p, c, (seconds, _) in zip(offered[1:], costs[1:], executed.arms, strict=True):
        measured = executed.limit if seconds is None else seconds
        runs.append(ArmRun(name, p.label, measured, seconds is None))
        target = math.log(max(measured, 1e-6) / max(native_s, 1e-6))
        samples.append(ArmSample(arm_features(p.arm, c, costs[0], ctx_n), target, name))
    return samples, runs


def measure_arms(
    connector: Connector,
    queries: Sequence[LatencyQuery],
    planner: LearnedPlanner,
    columns_of: ColumnsOf,
    *,
    repeats: int,
    timeout_s: float,
    timeout_factor: float,
    min_timeout_s: float,
    tick: Tick,
    cache: RunCache | None = None,
    deadline: float | None = None,
    replicas: Replicas | None = None,
) -> tuple[list[ArmSample], list[ArmRun]]:
    """Run every arm of every query (see the module docstring); the training tuples and what was measured.

    Past `deadline` (a `time.monotonic` value) no further query is run. With `replicas`, the round is
    planned here and its queries executed concurrently, one replica database each at a time, as Balsa
    does; the labels come back in query order (`cache` is then not consulted: each replica measures).
    """
    samples: list[ArmSample] = []
    runs: list[ArmRun] = []
    dialect = connector.dialect
    planned: list[tuple[LatencyQuery, list[Proposal], list[PlanCost]]] = []
    for query in queries:
        if deadline is not None and time.monotonic() > deadline:
            break
        learned_sql = query.render(planner.plan(query.ctx).plan, columns_of, dialect)
        offered = proposals(dialect, query.native_sql(dialect), learned_sql)
        costs = plan_costs(connector, offered, query.ctx)
        if replicas is None:
            executed = execute_arms(connector, query.name, offered, repeats, timeout_s, timeout_factor, min_timeout_s,
                                    cache, tick)  # fmt: skip
            got, ran = _labelled(query.name, offered, costs, query.ctx.graph.n, executed, timeout_s)
            samples += got
            runs += ran
        else:
            planned.append((query, offered, costs))
    if planned and replicas is not None:
        work = [(q.name, offered, repeats, timeout_s, timeout_factor, min_timeout_s) for q, offered, _ in planned]
        for (query, offered, costs), executed in zip(planned, replicas.map(execute_arms, work), strict=True):
            got, ran = _labelled(query.name, offered, costs, query.ctx.graph.n, executed, timeout_s)
            samples += got
            runs += ran
            for _ in range(len(offered) if executed.arms is not None else 1):  # as many ticks as serially
                tick()
    return samples, runs


def choose(offered: Sequence[Proposal], margin: float) -> Proposal:
    """The arm predicted fastest, if even a pessimistic prediction (plus its uncertainty) is more than `margin`
    (a share) faster than native; else native."""

    def pessimistic(p: Proposal) -> float:
        return (p.predicted or 0.0) + (p.uncertainty or 0.0) if p.predicted is not None else 0.0

    best = min(offered, key=pessimistic)
    return best if pessimistic(best) < math.log(1.0 - margin) else offered[0]


@dataclass(frozen=True)
class ServedLatency:
    query: str
    arm: str
    native_s: float
    served_s: float


def compare_served(
    connector: Connector,
    queries: Sequence[LatencyQuery],
    planner: LearnedPlanner,
    model: ArmModel,
    columns_of: ColumnsOf,
    *,
    repeats: int,
    timeout_s: float,
    margin: float,
    tick: Tick,
) -> list[ServedLatency]:
    """Per held-out query: native and the model's chosen arm, run in turn `repeats` times (medians)."""
    out = []
    dialect = connector.dialect
    for query in queries:
        learned_sql = query.render(planner.plan(query.ctx).plan, columns_of, dialect)
        offered = with_predictions(connector, proposals(dialect, query.native_sql(dialect), learned_sql),
                                   query.ctx, model)  # fmt: skip
        chosen = choose(offered, margin)
        native_runs, served_runs = [], []
        for _ in range(repeats):
            native_runs.append(_run(connector, offered[0], timeout_s)[0] or timeout_s)
            served_runs.append(
                native_runs[-1] if chosen is offered[0] else (_run(connector, chosen, timeout_s)[0] or timeout_s)
            )
        out.append(ServedLatency(query.name, chosen.label, statistics.median(native_runs),
                                 statistics.median(served_runs)))  # fmt: skip
        tick()
    return out
