"""The serving guard: native first, variants by measured latency, a bounded exploration budget, banned timeouts.

The bandit is tested on its own with synthetic latencies (so every rule is exercised deterministically),
then through real proxies: on PostgreSQL a deliberately bad arm (nested loops forced on a large join,
which the test's rewriter claims is five times faster) is abandoned after one try while every client still
gets the original rows; on DuckDB the guard measures the learned order and keeps serving correct rows.
"""

from __future__ import annotations

import asyncio
import math
import os
import random
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import duckdb
import psycopg
import pytest
from psycopg.conninfo import conninfo_to_dict, make_conninfo

from rlqopt.optimizer.arms.hints import Arm, HintSet, Proposal
from rlqopt.optimizer.templates import template_id
from rlqopt.server.jobs.migrate import migrate
from rlqopt.server.proxy import ProxyConfig, ProxyServer, RewriteOutcome, running_in_thread
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from rlqopt.server.proxy.guard.policy import NATIVE, Choice, Guard, GuardConfig, Variant, template_report
from rlqopt.server.proxy.metrics import ProxyMetrics
from rlqopt.server.proxy.planning.interceptor import Decision, Interceptor
from rlqopt.server.workloads.store import WorkloadStore

FAST, SLOW = Variant("fast", None), Variant("slow", None)
Latency = Callable[[str, int], float]  # (arm, execution index) -> seconds


def _fixed(latency: dict[str, float]) -> Latency:
    return lambda arm, _: latency[arm]


def _noisy(latency: dict[str, float], sd: float, seed: int) -> Latency:
    """Each run log-normal around the arm's latency: the noise a loaded machine adds."""
    rng = random.Random(seed)
    return lambda arm, _: latency[arm] * math.exp(rng.gauss(0.0, sd))


def _run(guard: Guard, variants: list[Variant], latency: Latency, n: int, *, retry: bool = True) -> list[Choice]:
    """`n` executions of one template (a timed-out try re-runs natively, as the proxy does); the choices, in order."""
    ran = []
    for i in range(n):
        choice = guard.choose("db", "t", variants, can_retry=retry)
        seconds = latency(choice.arm, i)
        timed_out = choice.timeout_s is not None and seconds > choice.timeout_s
        guard.record("db", "t", choice.arm, None if timed_out else seconds)
        if timed_out:
            guard.record("db", "t", NATIVE, latency(NATIVE, i))
        ran.append(choice)
    return ran


def _arms(choices: list[Choice]) -> list[str]:
    return [c.arm for c in choices]


def test_native_runs_first_and_a_prediction_alone_never_serves_a_variant() -> None:
    guard = Guard(GuardConfig(explore_share=0.0))  # no budget: nothing unproven may run
    ran = _run(guard, [Variant("fast", math.log(0.2), 0.05)], _fixed({NATIVE: 1.0, "fast": 0.3}), 20)
    assert _arms(ran) == [NATIVE] * 20 and guard.explorations == 0


def test_a_prediction_the_model_cannot_bound_gives_the_prior_of_no_prediction() -> None:
    guard = Guard(GuardConfig())
    assert guard._prior(Variant("fast", math.log(0.05), math.inf)) == guard._prior(Variant("fast"))
    assert guard._prior(Variant("fast", math.log(0.5), 0.01)) == (math.log(0.5), GuardConfig().min_prior_sd)


def test_a_predicted_win_is_explored_then_served_once_measured_faster() -> None:
    guard = Guard(GuardConfig(explore_share=0.1))
    ran = _run(guard, [Variant("fast", math.log(0.2))], _fixed({NATIVE: 1.0, "fast": 0.3}), 300)
    assert ran[0].arm == NATIVE  # the baseline is measured before anything else runs
    first = next(i for i, c in enumerate(ran) if c.arm == "fast")
    assert ran[first].explore  # the first try is an exploration, paid from the budget
    served = [c for c in ran[first + 1 :] if c.arm == "fast"]
    assert served and not any(c.explore for c in served)
    late = _arms(ran[-100:])  # native is still re-measured, about a tenth of the runs, so drift would be seen
    assert late.count("fast") >= 85 and late.count(NATIVE) >= 9


def test_a_served_variant_that_turns_slower_falls_back_to_native_within_a_few_runs() -> None:
    guard = Guard(GuardConfig(explore_share=0.1))
    drift = 30  # from here the variant takes 1.5x native (the data changed under its plan)
    ran = _run(guard, [FAST], lambda arm, i: 1.0 if arm == NATIVE else (0.3 if i < drift else 1.5), 80)
    assert "fast" in _arms(ran[:drift])  # found and served while it was faster
    served = [i for i, c in enumerate(ran[drift:]) if c.arm == "fast" and not c.explore]
    # off within 5 slow runs (native re-measured between), then explored
    assert len(served) <= 5 and (not served or max(served) < 8)


def test_a_variant_that_times_out_is_banned_for_good() -> None:
    guard = Guard(GuardConfig(explore_share=1.0))  # exploring as much as it likes
    ran = _run(guard, [SLOW], _fixed({NATIVE: 1.0, "slow": 50.0}), 40)
    assert _arms(ran).count("slow") == 1  # tried once, under a limit of 2x native, then never again
    report = template_report(guard.rows())["t"]
    assert report.banned == 1 and report.chosen == NATIVE


def test_exploration_never_exceeds_its_budget_and_finds_a_faster_arm() -> None:
    guard = Guard(GuardConfig(explore_share=0.05, seed=3))
    ran = _run(guard, [FAST, SLOW], _noisy({NATIVE: 1.0, "fast": 0.4, "slow": 1.6}, 0.3, seed=1), 400)
    explored = [c.explore for c in ran]
    assert all(sum(explored[: i + 1]) <= 0.05 * (i + 1) for i in range(len(ran)))  # at every point, not just the end
    assert 0 < guard.explorations == sum(explored)
    assert _arms(ran[-50:]).count("fast") >= 40  # found without any prediction, then served (native re-measured)
    assert template_report(guard.rows())["t"].chosen == "fast"


def test_under_noise_a_slightly_slower_variant_is_almost_never_served() -> None:
    """A variant 1.2x slower, on 0.4 log-sd noise, predicted 3x faster: a lucky run must not make it the default."""
    for seed in range(5):
        guard = Guard(GuardConfig(explore_share=0.05, seed=seed))
        ran = _run(guard, [Variant("slower", math.log(1 / 3), 0.1)], _noisy({NATIVE: 1.0, "slower": 1.2}, 0.4, seed),
                   600)  # fmt: skip
        served = sum(c.arm == "slower" and not c.explore for c in ran)
        assert served <= 0.02 * len(ran), seed


def test_exploration_goes_where_the_time_is() -> None:
    """Two templates, equally often run, each with a variant as fast as native (worth trying: noise hides which is
    faster): the one 100x slower gets most of the budget."""
    guard = Guard(GuardConfig(explore_share=0.05, seed=2))
    rng = random.Random(0)
    explored = {"short": 0, "long": 0}
    for i in range(2000):
        template = ("short", "long")[i % 2]
        choice = guard.choose("db", template, [Variant("same")], can_retry=True)
        explored[template] += choice.explore
        guard.record("db", template, choice.arm, (0.01 if template == "short" else 1.0) * math.exp(rng.gauss(0, 0.3)))
    assert explored["long"] > 3 * explored["short"]


def test_without_a_retry_only_measured_wins_run_and_without_a_time_limit() -> None:
    guard = Guard(GuardConfig(explore_share=1.0))
    for _ in range(20):
        choice = guard.choose("db", "t", [Variant("fast", math.log(0.2))], can_retry=False)
        assert choice.arm == NATIVE and not choice.explore and choice.timeout_s is None
        guard.record("db", "t", choice.arm, 1.0)
    assert guard.explorations == 0
    _run(guard, [FAST], _fixed({NATIVE: 1.0, "fast": 0.3}), 20)  # measured faster where a retry is possible...
    choice = guard.choose("db", "t", [FAST], can_retry=False)
    assert choice.arm == "fast" and choice.timeout_s is None  # ...then served where none is


def test_statistics_fade_past_their_memory() -> None:
    guard = Guard(GuardConfig(explore_share=0.0, memory=10))
    for seconds in [1.0] * 10 + [4.0] * 10:
        guard.choose("db", "t", [FAST], can_retry=True)
        guard.record("db", "t", NATIVE, seconds)
    (native,) = [r for r in guard.rows() if r.arm == NATIVE]
    assert native.runs <= 10 and math.exp(native.log_sum / native.runs) > 2.5  # the recent runs outweigh the old


def _two_texts(guard: Guard, n: int, *, with_texts: bool) -> list[tuple[str, Choice]]:
    """`n` executions alternating two texts of one template, A and B (JOB's 6a and 6c are one template): A is
    slow natively and "fast" cuts it 5x; B is 10x quicker natively, and "fast" is 1.5x slower there."""
    latency = {"A": {NATIVE: 10.0, "fast": 2.0}, "B": {NATIVE: 1.0, "fast": 1.5}}
    rng = random.Random(4)
    ran = []
    for i in range(n):
        text = "AB"[i % 2]
        given = f"SELECT ... WHERE x = '{text}'" if with_texts else None
        choice = guard.choose("db", "t", [FAST], can_retry=True, text=given)
        seconds = latency[text][choice.arm] * math.exp(rng.gauss(0.0, 0.1))
        timed_out = choice.timeout_s is not None and seconds > choice.timeout_s
        guard.record("db", "t", choice.arm, None if timed_out else seconds, text=given)
        if timed_out:
            guard.record("db", "t", NATIVE, latency[text][NATIVE], text=given)
        ran.append((text, choice))
    return ran


def test_a_variant_faster_on_one_text_is_not_served_on_another_where_it_is_slower() -> None:
    served = {}
    for with_texts in (False, True):
        guard = Guard(GuardConfig(explore_share=0.05, seed=1))
        ran = _two_texts(guard, 400, with_texts=with_texts)
        assert guard.timeouts == 0  # a timed-out arm is banned: that would be another test
        late = ran[-200:]
        served[with_texts] = {
            text: sum(c.arm == "fast" and not c.explore for t, c in late if t == text) for text in "AB"
        }  # fmt: skip
    # Pooled over the template (no texts), B's native runs make the template's native look fast and A's make the
    # variant look fast, so "fast" wins the template and is served on B, 1.5x slower there: the failure this fixes.
    assert served[False]["B"] >= 50
    # Paired by text, B runs native (but for its re-measures) and A still gets the 5x win.
    assert served[True]["B"] <= 2 and served[True]["A"] >= 80


def test_a_recurring_text_runs_native_once_so_its_variants_are_paired() -> None:
    guard = Guard(GuardConfig(explore_share=0.0))
    _run(guard, [FAST], _fixed({NATIVE: 1.0, "fast": 0.3}), 1)  # native measured on another text
    guard.record("db", "t", "fast", 0.3)
    guard.record("db", "t", "fast", 0.3)
    for _ in range(3):
        guard.record("db", "t", NATIVE, 1.0)
    first = guard.choose("db", "t", [FAST], can_retry=True, text="B")
    assert first.arm == "fast"  # the template's evidence serves a text seen for the first time
    guard.record("db", "t", "fast", 0.3, text="B")
    second = guard.choose("db", "t", [FAST], can_retry=True, text="B")
    assert (second.arm, second.reason) == (NATIVE, "native measured on this text")
    guard.record("db", "t", NATIVE, 1.0, text="B")
    assert guard.choose("db", "t", [FAST], can_retry=True, text="B").arm == "fast"  # paired, and faster here


def _proven(guard: Guard, ratio: float, runs: int = 20) -> None:
    """`runs` paired executions of "fast" at `ratio` x native, each on a text of its own (measured natively first)."""
    for i in range(runs):
        text = f"SELECT {i}"
        guard.choose("db", "t", [FAST], can_retry=True, text=text)
        guard.record("db", "t", NATIVE, 1.0 + i / 100, text=text)
        guard.record("db", "t", "fast", ratio * (1.0 + i / 100), text=text)


def test_one_paired_run_on_a_text_is_weighed_against_the_templates_evidence() -> None:
    """A variant proven 1.6x faster over the template keeps being served on a prepared statement (no exploration
    there) after one paired run that says the same within noise; one that says it is 2x slower there stops it."""
    guard = Guard(GuardConfig(explore_share=0.0))
    _proven(guard, 1 / 1.6)
    for text, seconds in (("P", 0.7), ("Q", 2.0)):
        guard.choose("db", "t", [FAST], can_retry=True, text=text)
        guard.record("db", "t", NATIVE, 1.0, text=text)
        guard.record("db", "t", "fast", seconds, text=text)
    assert guard.choose("db", "t", [FAST], can_retry=False, text="P").arm == "fast"
    assert guard.choose("db", "t", [FAST], can_retry=False, text="Q").arm == NATIVE


def test_a_texts_timeout_is_against_its_own_native() -> None:
    guard = Guard(GuardConfig(explore_share=0.0, recheck_share=0.0, timeout_factor=2.0))
    _proven(guard, 0.5)
    guard.choose("db", "t", [FAST], can_retry=True, text="slow text")
    guard.record("db", "t", NATIVE, 10.0, text="slow text")
    choice = guard.choose("db", "t", [FAST], can_retry=True, text="slow text")
    assert choice.arm == "fast" and choice.timeout_s == pytest.approx(20.0)  # not 2x the template's ~1 s


def test_the_texts_remembered_per_template_are_bounded() -> None:
    guard = Guard(GuardConfig(max_texts=8))
    for i in range(100):
        choice = guard.choose("db", "t", [FAST], can_retry=True, text=f"SELECT {i}")
        guard.record("db", "t", choice.arm, 1.0, text=f"SELECT {i}")
    assert len(guard._templates[("db", "t")].texts) == 8


def test_the_state_survives_a_round_trip_through_the_store(pg_dsn: str) -> None:
    migrate(pg_dsn)
    store = WorkloadStore(pg_dsn)
    try:
        store.forget_arms("round-trip")
        guard = Guard(GuardConfig(explore_share=0.5))
        for _ in range(6):
            arm = guard.choose("round-trip", "t", [FAST], can_retry=True).arm
            guard.record("round-trip", "t", arm, 1.0 if arm == NATIVE else 0.3)
        store.save_arms(guard.take_dirty())
        restarted = Guard(GuardConfig(explore_share=0.0))
        restarted.load(store.load_arms("round-trip"))
        assert sorted(restarted.rows(), key=repr) == sorted(guard.rows(), key=repr)
        choice = restarted.choose("round-trip", "t", [FAST], can_retry=True)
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
    # Every execution may explore: the bad arm is tried at the first chance, so how fast it is abandoned is what counts.
    config = ProxyConfig(listen_port=0, upstream_port=int(info.get("port") or 5432), guard_explore_share=1.0)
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
    # Every execution measured native's latency, the retried one too. The proxy records an execution after the
    # client has its reply, so on a loaded machine the last records may trail the client: wait for them (bounded).
    native_runs = 0
    for _ in range(600):
        native_runs = {r.arm: r for r in proxy.guard.rows()}[NATIVE].runs
        if native_runs >= runs:
            break
        time.sleep(0.1)
    assert native_runs == runs


def test_extended_protocol_clients_never_run_an_untried_arm(pg_guarded: tuple[ProxyServer, str]) -> None:
    """Without a retry (a prepared statement), a claimed win is not enough: only a measured one would run."""
    proxy, via = pg_guarded
    with psycopg.connect(via, autocommit=True) as conn:  # psycopg's default: Parse/Bind/Execute
        for _ in range(4):
            conn.execute(BIG_JOIN.replace("count(*)", "count(*) + %s"), [0]).fetchall()
    assert proxy.metrics.snapshot()["guard_timeouts"] == 0


class _SlowRewriter:
    """Offers one variant, but its planning holds until the test lets it go; it counts its calls."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.calls = 0

    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome:
        self.calls += 1
        self.release.wait(120)
        variant = Proposal(Arm("native", NESTED_LOOPS), sql, NESTED_LOOPS.settings, math.log(0.2))
        return RewriteOutcome(None, "test arms", 0.0, proposals=(Proposal(Arm("native"), sql, ()), variant))


def test_an_execution_never_waits_for_a_cold_plan_the_guard_runs_native_measured(guard_dsn: str) -> None:
    """With a planning budget of ten minutes, executions that waited for the held plan would hang: each must run
    native at once (measured), and the text is planned once however many executions ask for it meanwhile."""
    info = conninfo_to_dict(guard_dsn)
    rewriter = _SlowRewriter()
    config = ProxyConfig(listen_port=0, upstream_port=int(info.get("port") or 5432), planning_budget_s=600.0)
    with running_in_thread(ProxyServer(config, rewriter=rewriter)) as proxy:
        via = make_conninfo(**{**info, "host": "127.0.0.1", "port": proxy.port})  # type: ignore[arg-type]
        measured = _counting(proxy.guard)
        # The client gives up long before the budget would, so a wait for the plan fails the test instead of hanging.
        with psycopg.connect(via, autocommit=True, cursor_factory=psycopg.ClientCursor,
                             options="-c statement_timeout=60000") as conn:  # fmt: skip
            runs = 4
            for _ in range(runs):
                assert conn.execute(BIG_JOIN).fetchone() is not None
            assert not rewriter.release.is_set() and rewriter.calls == 1
            assert measured == [NATIVE] * runs
            snapshot = proxy.metrics.snapshot()
            assert snapshot["guard_plans_not_ready"] == runs - 1 and snapshot["fallbacks"] == 0
            rewriter.release.set()
        assert rewriter.calls == 1


@pytest.fixture
def duck_file(tmp_path: Path) -> Path:
    path = tmp_path / "guard.duckdb"
    with duckdb.connect(str(path)) as conn:
        conn.execute("CREATE TABLE r AS SELECT range AS k, range % 7 AS g FROM range(3000)")
        conn.execute("CREATE TABLE s AS SELECT range AS k, range % 11 AS h FROM range(3000)")
        conn.execute("CREATE TABLE t AS SELECT range AS k FROM range(3000)")
    return path


def _counting(guard: Guard | None) -> list[str]:
    """The arms of the runs that reach `guard`, as they come. The guard's own run counts cannot say how many
    executions it measured: they are halved after a surprising run (a loaded machine makes some), and an
    execution that falls back (planning over budget) is not measured at all."""
    assert guard is not None
    measured: list[str] = []
    record = guard.record

    def counted(database: str, template: str, arm: str, seconds: float | None, *, text: str | None = None) -> None:
        measured.append(arm)
        record(database, template, arm, seconds, text=text)

    guard.record = counted  # type: ignore[method-assign]
    return measured


def _wait_planned(server: ProxyServer) -> None:
    """Until the background planning of the first execution has ended (a fast query's executions would otherwise
    all run native before a loaded machine finishes planning it: the guard never waits for a cold plan)."""
    interceptor = server._interceptor
    assert interceptor is not None
    for _ in range(1200):
        if interceptor._cache and not interceptor._planning:
            return
        time.sleep(0.1)
    raise AssertionError("the first execution's planning did not end within 120 s")


def test_duckdb_guard_measures_native_first_and_serves_correct_rows(duck_file: Path) -> None:
    from rlqopt.server.proxy.planning.rewriter import PlanQueryRewriter, side_connector_factory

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
        guard = server.guard
        assert guard is not None
        measured = _counting(guard)
        dsn = f"host=127.0.0.1 port={server.port} user=duck dbname=guard"
        with psycopg.connect(dsn, autocommit=True, cursor_factory=psycopg.ClientCursor) as conn:
            for i in range(30):
                assert [tuple(r) for r in conn.execute(sql).fetchall()] == expected
                if i == 0:  # the first ran native and planned in the background: later runs never wait for it
                    _wait_planned(server)
        arms = {r.arm: r for r in guard.rows()}
        unplanned = server.metrics.snapshot()["fallbacks"]  # planning over budget on a loaded machine: relayed
    rewriter.close()
    assert arms[NATIVE].runs >= 1 and "learned" in arms  # measured native, then tried the learned order
    assert measured[0] == NATIVE and len(measured) == 30 - unplanned  # every other execution measured once


def test_capture_records_executions_and_the_guard_state_survives_the_proxy(
    guard_dsn: str, pg_dsn: str, tmp_path: Path
) -> None:
    """Capture on (every execution sampled): the store gets the executions, a captured workload with each distinct
    statement once, and the guard's arms, which a new proxy on the same store starts from."""
    from rlqopt.server.proxy.build import build_proxy
    from rlqopt.server.proxy.guard.recorder import CaptureConfig

    migrate(pg_dsn)
    store = WorkloadStore(pg_dsn)
    database = str(conninfo_to_dict(guard_dsn).get("dbname"))
    store.forget_arms(database)
    store.delete(f"captured-{database}")
    queries = [BIG_JOIN, BIG_JOIN.replace("count(*)", "max(a.k)")]

    def runs(guard: object) -> dict[tuple[str, str], int]:
        assert isinstance(guard, Guard)
        return {(r.template, r.arm): r.runs for r in guard.rows() if r.runs}

    try:
        first: dict[tuple[str, str], int] = {}
        measured: list[str] = []
        for _round in range(2):
            server = build_proxy(
                backend="postgres", upstream_dsn=guard_dsn, listen_host="127.0.0.1", listen_port=0, store=store,
                capture=CaptureConfig(enabled=True, sample=1.0, flush_interval_s=0.2),
            )  # fmt: skip
            assert runs(server.guard) == first  # the second proxy starts where the first one stopped
            counted = _counting(server.guard)
            with running_in_thread(server):
                info = conninfo_to_dict(guard_dsn)
                via = make_conninfo(**{**info, "host": "127.0.0.1", "port": server.port})  # type: ignore[arg-type]
                with psycopg.connect(via, autocommit=True, cursor_factory=psycopg.ClientCursor) as conn:
                    for sql in queries * 3:
                        conn.execute(sql).fetchall()
            measured += counted
            first = runs(server.guard)
            assert counted and first
        saved = {(r.template, r.arm): r.runs for r in store.load_arms(database)}
        assert saved == first  # the guard's state as it was when the proxy stopped
        executions = store.executions(database)
        assert len(executions) == len(measured)  # one captured execution per measured run
        assert all(e.latency_s and e.latency_s > 0 and e.rows == 1 for e in executions)  # one aggregate row each
        captured = store.queries(f"captured-{database}")
        assert sorted(q.sql for q in captured) == sorted(queries)
    finally:
        store.forget_arms(database)
        store.delete(f"captured-{database}")
        store.close()


def test_planning_threads_run_below_the_sessions_cpu_priority() -> None:
    """Linux sets nice per thread: the planning pool's threads go PLANNING_NICE above the process, the rest stay."""
    from rlqopt.server.proxy.planning import interceptor

    before = os.getpriority(os.PRIO_PROCESS, 0)
    if before >= 19:  # nothing can run below nice 19: a no-op would pass
        pytest.skip("the test process already runs at nice 19")
    planning = interceptor.Interceptor(_SlowRewriter(), ProxyMetrics(), budget_s=1.0)
    try:  # the pool's own threads, as the proxy starts them
        seen = planning._pool.submit(lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id())).result()
    finally:
        planning._pool.shutdown(wait=True)
    assert seen == min(19, before + interceptor.PLANNING_NICE) > before
    assert os.getpriority(os.PRIO_PROCESS, 0) == before


def _interceptor(rewriter: _SlowRewriter, guard: Guard) -> Interceptor:
    return Interceptor(rewriter, ProxyMetrics(), budget_s=600.0, workers=1, guard=guard)


def _measured(guard: Guard, sql: str, native_s: float) -> str:
    """`sql`'s template, with native measured once at `native_s`."""
    template = template_id(sql)
    guard.choose("db", template, (), can_retry=True)
    guard.record("db", template, NATIVE, native_s)
    return template


def test_a_burst_of_new_texts_of_a_measured_template_queues_one_planning_job() -> None:
    """Executions of a measured template that do not wait for their cold plan must not each leave a planning job
    behind: with new literals every time, the queue would grow with the request rate, each job a plan no later
    execution asks for, and every other template's planning would wait behind them on the shared pool."""
    rewriter, guard = _SlowRewriter(), Guard()
    interceptor = _interceptor(rewriter, guard)
    texts = [f"{BIG_JOIN} WHERE a.k = {i}" for i in range(8)]
    _measured(guard, texts[0], 1e-3)

    async def burst() -> list[bool]:
        decisions = [await interceptor.decide(sql, database="db", allow_params=False, can_retry=True)
                     for sql in texts]  # fmt: skip
        return [d is not None and d.untouched for d in decisions]

    try:
        assert asyncio.run(burst()) == [True] * len(texts)  # each ran native at once
    finally:
        rewriter.release.set()
        interceptor._pool.shutdown(wait=True)
    assert rewriter.calls == 1


def test_a_plan_an_execution_stopped_waiting_for_is_still_made_and_cached() -> None:
    """The wait is shielded: an execution that gives up on a queued plan (the one worker busy with another template's)
    must not cancel it, or the next execution of the text would find nothing cached and give up again."""
    rewriter, guard = _SlowRewriter(), Guard()
    interceptor = _interceptor(rewriter, guard)
    other = "SELECT count(*) FROM guard_c c JOIN guard_b b ON c.k = b.k JOIN guard_a a ON a.k = b.k"
    _measured(guard, BIG_JOIN, 1e-3)

    async def run() -> tuple[bool, bool]:
        first = await interceptor.decide(other, database="db", allow_params=False, can_retry=True)  # unmeasured
        queued = await interceptor.decide(BIG_JOIN, database="db", allow_params=False, can_retry=True)
        return first is not None and first.untouched, queued is not None and queued.untouched

    try:
        assert asyncio.run(run()) == (True, True)
    finally:
        rewriter.release.set()
        interceptor._pool.shutdown(wait=True)
    assert rewriter.calls == 2 and ("db", BIG_JOIN) in interceptor._cache


def test_a_text_whose_plan_ended_after_the_cache_was_read_is_not_planned_again() -> None:
    """`_outcome` reads the cache, then asks `_job` for the planning: a job that ended in between (on its worker
    thread) is cached and out of the in-flight table, and must not be started again."""
    rewriter, guard = _SlowRewriter(), Guard()
    rewriter.release.set()
    interceptor = _interceptor(rewriter, guard)
    key, template = ("db", BIG_JOIN), template_id(BIG_JOIN)
    try:
        first = interceptor._job(key, template)
        assert first is not None and first.result(60).proposals
        for _ in range(60_000):  # its done-callbacks run on the worker after result() returns here
            if key not in interceptor._planning:
                break
            time.sleep(0.001)
        assert key in interceptor._cache and key not in interceptor._planning
        again = interceptor._job(key, template)  # as a caller that read the cache just before `first` ended
        assert again is not None and again.result(60) == first.result()
    finally:
        interceptor._pool.shutdown(wait=True)
    assert rewriter.calls == 1


def test_without_the_guard_a_plan_over_budget_that_has_not_started_is_dropped() -> None:
    """Guard off, every execution waits for its plan within the budget and then runs the client's text: a job still
    queued when its time runs out is cancelled, so a planner slower than the budget cannot pile up a queue."""
    rewriter = _SlowRewriter()
    metrics = ProxyMetrics()
    interceptor = Interceptor(rewriter, metrics, budget_s=0.05, workers=1)
    texts = [f"{BIG_JOIN} WHERE a.k = {i}" for i in range(5)]

    async def run() -> list[Decision | None]:
        return [await interceptor.decide(sql, database="db", allow_params=False, can_retry=True) for sql in texts]

    try:
        assert asyncio.run(run()) == [None] * len(texts)  # each fell back to the client's text
    finally:
        rewriter.release.set()
        interceptor._pool.shutdown(wait=True)
    assert rewriter.calls == 1  # the first, already running; the queued four were cancelled
    assert metrics.snapshot()["fallback_reasons"] == {"planning over budget": len(texts)}
