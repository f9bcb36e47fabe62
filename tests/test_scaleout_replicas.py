"""A latency-training round over two replica databases, one Ray actor each, measures what the serial round
measures: the same arms of the same queries, the same features, and the same clear verdicts (timeouts);
an actor killed mid-round is restarted and its call re-run."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.connectors.scaleout import ray_available
from rlqopt.optimizer.api import default_estimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import get_cost_model
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.latency import LatencyQuery
from rlqopt.optimizer.learned import LearnedPlan, query_graph
from rlqopt.optimizer.training.execution import measure_arms, observe_cardinalities

pytestmark = pytest.mark.skipif(not ray_available(), reason="ray is not installed (the `distributed` extra)")

SCHEMA = (
    "CREATE TABLE rep_a AS SELECT g AS k, g % 100 AS v FROM generate_series(1, 20000) AS t(g)",
    # at most 30000 rows each, all of which ANALYZE reads: both replicas get the same statistics, so the same plans
    "CREATE TABLE rep_b AS SELECT g % 20000 AS k FROM generate_series(1, 30000) AS t(g)",
    "ANALYZE rep_a",
    "ANALYZE rep_b",
)
QUERIES = [
    "SELECT count(*) FROM rep_a a, rep_b b WHERE a.k = b.k AND a.v < 50 AND b.k > 0",
    "SELECT count(*) FROM rep_a a, rep_b b WHERE a.k = b.k AND a.v < 10 AND b.k > 100",
    "SELECT count(*) FROM rep_a a, rep_b b WHERE a.k = b.k AND a.v > 90 AND b.k > 5000",
]


class _DPccpPlanner:
    def plan(self, ctx: PlanningContext) -> LearnedPlan:
        return LearnedPlan(enumerate_plan("dpccp", ctx, get_cost_model("cm1")).plan, 0.0)


@pytest.fixture(scope="module")
def replicas(pg_server_dsn: str) -> Iterator[list[PostgresConnector]]:
    with ExitStack() as stack:
        conns = []
        for i in range(2):
            conn = PostgresConnector(stack.enter_context(scratch_database(pg_server_dsn, f"ray_rep{i}")))
            stack.callback(conn.close)
            for statement in SCHEMA:
                conn.execute(statement)
            conns.append(conn)
        yield conns


@pytest.fixture(scope="module")
def ray_local() -> Iterator[None]:
    import ray

    from rlqopt.connectors.scaleout.runtime import start

    start(2)
    yield
    ray.shutdown()


def test_a_round_over_two_replicas_measures_what_the_serial_round_does(
    replicas: list[PostgresConnector], ray_local: None
) -> None:
    from rlqopt.connectors.scaleout.replicas import RayReplicas

    primary = replicas[0]
    estimator = default_estimator(primary)
    queries = [
        LatencyQuery(f"q{i}", sql, "postgres", PlanningContext(query_graph(sql, "postgres", estimator.catalog.columns),
                                                              estimator))
        for i, sql in enumerate(QUERIES)
    ]  # fmt: skip
    kwargs = {"repeats": 2, "timeout_s": 30.0, "timeout_factor": 2.0, "min_timeout_s": 0.05}
    ticks: list[int] = []
    serial = measure_arms(primary, queries, _DPccpPlanner(), estimator.catalog.columns, tick=lambda: ticks.append(0),
                          **kwargs)  # type: ignore[arg-type]  # fmt: skip
    serial_ticks = len(ticks)
    pool = RayReplicas([c.dsn for c in replicas])
    parallel = measure_arms(primary, queries, _DPccpPlanner(), estimator.catalog.columns,  # type: ignore[arg-type]
                            tick=lambda: ticks.append(1), replicas=pool, **kwargs)  # type: ignore[arg-type]  # fmt: skip
    pool.close()
    assert len(ticks) == 2 * serial_ticks
    (s_samples, s_runs), (p_samples, p_runs) = serial, parallel
    assert [(r.query, r.arm) for r in p_runs] == [(r.query, r.arm) for r in s_runs] and len(s_runs) == 36
    assert len(p_samples) == len(s_samples) == 33
    for a, b in zip(s_samples, p_samples, strict=True):
        assert np.array_equal(a.features, b.features)  # planned on the primary both times: the same plans
    # A clear verdict is an arm that ran out of its time (2x native, measured on the same database): a rescanning
    # plan does whatever the load, and on the replicas most of those do too. Labels are capped at that limit, so
    # how far past it an arm is cannot be compared, and a loaded machine can turn a single timing around.
    slow = [(s, r) for s, r in zip(s_runs, p_runs, strict=True) if s.timed_out]
    assert slow, "no arm ran out of time serially, so the replicas' verdicts were not compared at all"
    assert sum(r.timed_out for _, r in slow) * 2 >= len(slow), slow


def test_cardinality_samples_from_replicas_equal_the_serial_ones(
    replicas: list[PostgresConnector], ray_local: None
) -> None:
    from rlqopt.connectors.scaleout.replicas import RayReplicas

    estimator = default_estimator(replicas[0])
    queries = [
        LatencyQuery(f"q{i}", sql, "postgres", PlanningContext(query_graph(sql, "postgres", estimator.catalog.columns),
                                                              estimator))
        for i, sql in enumerate(QUERIES)
    ]  # fmt: skip
    serial, serial_timeouts = observe_cardinalities(replicas[0], queries, 30.0, lambda: None)
    pool = RayReplicas([c.dsn for c in replicas])
    parallel, parallel_timeouts = observe_cardinalities(replicas[0], queries, 30.0, lambda: None, replicas=pool)
    pool.close()
    assert serial_timeouts == parallel_timeouts == 0 and len(serial) == len(QUERIES)
    assert [obs for _, obs, _ in parallel] == [obs for _, obs, _ in serial]  # true sizes: the same on every replica


def _dies_once(connector: PostgresConnector, marker: str, value: int) -> int:
    """SQL on the actor's connector; the first call anywhere kills the actor's process before answering."""
    if not Path(marker).exists():
        Path(marker).write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return int(connector.fetch("SELECT %s::int + 1", (value,)).rows[0][0])


def test_a_killed_replica_actor_is_restarted_and_its_call_rerun(
    replicas: list[PostgresConnector], ray_local: None, tmp_path: Path
) -> None:
    from rlqopt.connectors.scaleout.replicas import RayReplicas

    pool = RayReplicas([c.dsn for c in replicas])
    before = pool.pids()
    marker = tmp_path / "killed"
    assert pool.map(_dies_once, [(str(marker), v) for v in range(6)]) == [v + 1 for v in range(6)]
    assert int(marker.read_text()) in before
    assert pool.pids() != before  # one actor runs in a new process
    pool.close()


def test_replicas_of_another_schema_are_not_used(
    replicas: list[PostgresConnector], pg_server_dsn: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from rlqopt.connectors.scaleout import replicas as replicas_module
    from rlqopt.connectors.settings import get_settings

    with scratch_database(pg_server_dsn, "ray_other") as other_dsn, PostgresConnector(other_dsn) as other:
        other.execute("CREATE TABLE rep_a (k int)")  # the name of a training table, another layout
        for dsns, expect_parallel in (([c.dsn for c in replicas], True), ([replicas[0].dsn, other_dsn], False)):
            monkeypatch.setenv("RLQOPT_REPLICA_DSNS", ",".join(dsns))
            get_settings.cache_clear()
            replicas_module.replicas_from_settings.cache_clear()
            monkeypatch.setattr(replicas_module, "RayReplicas", lambda dsns, restarts=3: ("pool", tuple(dsns)))
            got = replicas_module.replicas_for(replicas[1])
            assert (got == ("pool", tuple(dsns))) if expect_parallel else got is None
    get_settings.cache_clear()
    replicas_module.replicas_from_settings.cache_clear()
