"""The serving guard: native first, variants by measured latency, a bounded exploration budget, banned timeouts.

The bandit is tested on its own with synthetic latencies (so every rule is exercised deterministically),
then through real proxies: on PostgreSQL a deliberately bad arm (nested loops forced on a large join,
which the test's rewriter claims is five times faster) is abandoned after one try while every client still
gets the original rows; on DuckDB the guard measures the learned order and keeps serving correct rows.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import duckdb
import psycopg
import pytest
from psycopg.conninfo import conninfo_to_dict, make_conninfo

from optimizer.arms.hints import Arm, HintSet, Proposal
from server.jobs.migrate import migrate
from server.proxy import ProxyConfig, ProxyServer, RewriteOutcome, running_in_thread
from server.proxy.duck_auth import DuckAuth
from server.proxy.guard import NATIVE, Guard, GuardConfig, Variant, template_report
from server.workloads.store import WorkloadStore

FAST, SLOW = Variant("fast", None), Variant("slow", None)


def _run(guard: Guard, variants: list[Variant], latency: dict[str, float], n: int, *, retry: bool = True) -> list[str]:
    """`n` executions of one template; each arm takes its fixed latency. Returns the arms run, in order."""
    ran = []
    for _ in range(n):
        choice = guard.choose("db", "t", variants, can_retry=retry)
        seconds = latency[choice.arm]
        timed_out = choice.timeout_s is not None and seconds > choice.timeout_s
        guard.record("db", "t", choice.arm, None if timed_out else seconds)
        if timed_out:
            guard.record("db", "t", NATIVE, latency[NATIVE])
        ran.append(choice.arm)
    return ran


def test_native_runs_first_and_a_confident_prediction_is_tried_then_kept() -> None:
    guard = Guard(GuardConfig(explore_share=0.0))
    predicted = Variant("fast", math.log(0.2))
    ran = _run(guard, [predicted], {NATIVE: 1.0, "fast": 0.3}, 6)
    assert ran[0] == NATIVE  # the baseline is measured before anything else runs
    assert ran[1:] == ["fast"] * 5


def test_a_variant_measured_slower_falls_back_to_native_on_its_own() -> None:
    guard = Guard(GuardConfig(explore_share=0.0))
    wrong = Variant("slow", math.log(0.2))  # the model says 5x faster; it is 1.5x slower
    ran = _run(guard, [wrong], {NATIVE: 1.0, "slow": 1.5}, 10)
    assert ran[:2] == [NATIVE, "slow"] and set(ran[2:]) == {NATIVE}


def test_a_variant_that_times_out_is_banned_for_good() -> None:
    guard = Guard(GuardConfig(explore_share=1.0))  # exploring as much as it likes
    ran = _run(guard, [SLOW], {NATIVE: 1.0, "slow": 50.0}, 40)
    assert ran.count("slow") == 1  # tried once, under a limit of 2x native, then never again
    report = template_report(guard.rows())["t"]
    assert report.banned == 1 and report.chosen == NATIVE


def test_exploration_stays_within_its_budget_and_finds_a_faster_arm() -> None:
    guard = Guard(GuardConfig(explore_share=0.05, seed=3))
    ran = _run(guard, [FAST, SLOW], {NATIVE: 1.0, "fast": 0.4, "slow": 1.6}, 400)
    explored = guard.explorations
    assert 0 < explored <= 0.05 * 400
    assert ran[-50:].count("fast") == 50  # found without any prediction, then exploited
    assert template_report(guard.rows())["t"].chosen == "fast"


def test_without_a_retry_only_measured_or_predicted_wins_run_and_without_a_time_limit() -> None:
    guard = Guard(GuardConfig(explore_share=1.0))
    for _ in range(20):
        choice = guard.choose("db", "t", [FAST], can_retry=False)
        assert not choice.explore and choice.timeout_s is None
        guard.record("db", "t", choice.arm, 1.0)
    assert guard.explorations == 0


def test_the_state_survives_a_round_trip_through_the_store(pg_dsn: str) -> None:
    migrate(pg_dsn)
    store = WorkloadStore(pg_dsn)
    try:
        store.forget_arms("round-trip")
        guard = Guard(GuardConfig(explore_share=0.0))
        for _ in range(3):
            arm = guard.choose("round-trip", "t", [Variant("fast", math.log(0.2))], can_retry=True).arm
            guard.record("round-trip", "t", arm, 1.0 if arm == NATIVE else 0.3)
        store.save_arms(guard.take_dirty())
        restarted = Guard(GuardConfig(explore_share=0.0))
        restarted.load(store.load_arms("round-trip"))
        assert sorted(restarted.rows(), key=repr) == sorted(guard.rows(), key=repr)
        choice = restarted.choose("round-trip", "t", [Variant("fast", None)], can_retry=True)
        assert choice.arm == "fast"  # measured faster before the restart, served after it
    finally:
        store.forget_arms("round-trip")
        store.close()


# -- through the proxy -------------------------------------------------------------------------------------

NESTED_LOOPS = HintSet("test_nested_loops", (("enable_hashjoin", "off"), ("enable_mergejoin", "off")))
BIG_JOIN = "SELECT count(*) FROM guard_a a JOIN guard_b b ON a.k = b.k JOIN guard_c c ON c.k = b.k"


class _BadArmRewriter:
    """Offers one variant: nested loops forced on a join of unindexed tables, claimed five times faster."""

    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome:
        bad = Proposal(Arm("native", NESTED_LOOPS), sql, NESTED_LOOPS.settings, math.log(0.2))
        return RewriteOutcome(None, "test arms", 0.0, proposals=(Proposal(Arm("native"), sql, ()), bad))


@pytest.fixture(scope="module")
def guard_dsn(pg_dsn: str) -> str:
    with psycopg.connect(pg_dsn, autocommit=True) as conn:
        for t, n in (("guard_a", 40_000), ("guard_b", 40_000), ("guard_c", 200)):
            conn.execute(f"DROP TABLE IF EXISTS {t}")
            conn.execute(f"CREATE TABLE {t} AS SELECT g % 5000 AS k FROM generate_series(1, {n}) g")
            conn.execute(f"ANALYZE {t}")
    return pg_dsn


@pytest.fixture
def pg_guarded(guard_dsn: str) -> Iterator[tuple[ProxyServer, str]]:
    info = conninfo_to_dict(guard_dsn)
    config = ProxyConfig(listen_port=0, upstream_port=int(info.get("port") or 5432), guard_explore_share=0.0)
    with running_in_thread(ProxyServer(config, rewriter=_BadArmRewriter())) as server:
        yield server, make_conninfo(**{**info, "host": "127.0.0.1", "port": server.port})  # type: ignore[arg-type]


def test_a_bad_arm_is_abandoned_after_one_try_and_every_client_gets_the_original_rows(
    pg_guarded: tuple[ProxyServer, str], guard_dsn: str
) -> None:
    proxy, via = pg_guarded
    with psycopg.connect(guard_dsn, autocommit=True) as direct:
        expected = direct.execute(BIG_JOIN).fetchall()
    runs = 6
    with psycopg.connect(via, autocommit=True, cursor_factory=psycopg.ClientCursor) as conn:  # simple protocol
        for _ in range(runs):
            assert conn.execute(BIG_JOIN).fetchall() == expected
    assert proxy.guard is not None
    report = template_report(proxy.guard.rows())
    (entry,) = report.values()
    assert entry.chosen == NATIVE and entry.banned == 1  # abandoned: the one try ran out of time (2x native)
    snapshot = proxy.metrics.snapshot()
    assert snapshot["guard_timeouts"] == 1 and snapshot["rewritten"] == 1  # tried exactly once in `runs`
    stats = {r.arm: r for r in proxy.guard.rows()}
    assert stats[NATIVE].runs == runs  # every execution measured native's latency, the retried one too


def test_extended_protocol_clients_never_run_an_untried_arm(pg_guarded: tuple[ProxyServer, str]) -> None:
    """Without a retry (a prepared statement), a claimed win is not enough: only a measured one would run."""
    proxy, via = pg_guarded
    with psycopg.connect(via, autocommit=True) as conn:  # psycopg's default: Parse/Bind/Execute
        for _ in range(4):
            conn.execute(BIG_JOIN.replace("count(*)", "count(*) + %s"), [0]).fetchall()
    assert proxy.metrics.snapshot()["guard_timeouts"] == 0


@pytest.fixture
def duck_file(tmp_path: Path) -> Path:
    path = tmp_path / "guard.duckdb"
    with duckdb.connect(str(path)) as conn:
        conn.execute("CREATE TABLE r AS SELECT range AS k, range % 7 AS g FROM range(3000)")
        conn.execute("CREATE TABLE s AS SELECT range AS k, range % 11 AS h FROM range(3000)")
        conn.execute("CREATE TABLE t AS SELECT range AS k FROM range(3000)")
    return path


def test_duckdb_guard_measures_native_first_and_serves_correct_rows(duck_file: Path) -> None:
    from server.proxy.rewriter import PlanQueryRewriter, side_connector_factory

    rewriter = PlanQueryRewriter(side_connector_factory("duckdb", stats_dsn="", duckdb_path=str(duck_file)),
                                 dialect="duckdb")  # fmt: skip
    config = ProxyConfig(
        backend="duckdb", duckdb_path=duck_file, listen_port=0, guard_explore_share=1.0,
        duck_auth=DuckAuth(trust=True),
    )  # fmt: skip
    sql = "SELECT g, count(*) FROM r, s, t WHERE r.k = s.k AND s.k = t.k AND h < 5 GROUP BY g ORDER BY g"
    with duckdb.connect(str(duck_file), read_only=True) as direct:
        expected = direct.execute(sql).fetchall()
    with running_in_thread(ProxyServer(config, rewriter=rewriter)) as server:
        dsn = f"host=127.0.0.1 port={server.port} user=duck dbname=guard"
        with psycopg.connect(dsn, autocommit=True, cursor_factory=psycopg.ClientCursor) as conn:
            for _ in range(30):
                assert [tuple(r) for r in conn.execute(sql).fetchall()] == expected
        assert server.guard is not None
        arms = {r.arm: r for r in server.guard.rows()}
    rewriter.close()
    assert arms[NATIVE].runs >= 1 and "learned" in arms  # measured native, then tried the learned order
    assert sum(r.runs for r in arms.values()) == 30


def test_capture_records_executions_and_the_guard_state_survives_the_proxy(
    guard_dsn: str, pg_dsn: str, tmp_path: Path
) -> None:
    """Capture on (every execution sampled): the store gets the executions, a captured workload with each distinct
    statement once, and the guard's arms, which a new proxy on the same store starts from."""
    from server.proxy.build import build_proxy
    from server.proxy.recorder import CaptureConfig

    migrate(pg_dsn)
    store = WorkloadStore(pg_dsn)
    database = str(conninfo_to_dict(guard_dsn).get("dbname"))
    store.forget_arms(database)
    store.delete(f"captured-{database}")
    queries = [BIG_JOIN, BIG_JOIN.replace("count(*)", "max(a.k)")]
    try:
        for round_ in range(2):
            server = build_proxy(
                backend="postgres", upstream_dsn=guard_dsn, listen_host="127.0.0.1", listen_port=0, store=store,
                capture=CaptureConfig(enabled=True, sample=1.0, flush_interval_s=0.2),
            )  # fmt: skip
            with running_in_thread(server):
                info = conninfo_to_dict(guard_dsn)
                via = make_conninfo(**{**info, "host": "127.0.0.1", "port": server.port})  # type: ignore[arg-type]
                with psycopg.connect(via, autocommit=True, cursor_factory=psycopg.ClientCursor) as conn:
                    for sql in queries * 3:
                        conn.execute(sql).fetchall()
            assert server.guard is not None
            if round_ == 0:
                first = {(r.template, r.arm): r.runs for r in server.guard.rows() if r.runs}
        saved = {(r.template, r.arm): r.runs for r in store.load_arms(database)}
        assert saved and all(saved[k] == 2 * n for k, n in first.items())  # the second proxy went on from the first
        executions = store.executions(database)
        assert len(executions) == 2 * len(queries) * 3
        assert all(e.latency_s and e.latency_s > 0 and e.rows == 1 for e in executions)  # one aggregate row each
        captured = store.queries(f"captured-{database}")
        assert sorted(q.sql for q in captured) == sorted(queries)
    finally:
        store.forget_arms(database)
        store.delete(f"captured-{database}")
        store.close()
