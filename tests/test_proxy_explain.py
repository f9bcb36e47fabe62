"""EXPLAIN through the proxy shows the plan of what the proxy runs, with a NOTICE saying so, on both backends.

Each proxy here plans with a fixed rewriter: one variant per statement, a join order written out (and, on
PostgreSQL, nested loops and merge joins only: hash joins off), claimed five times faster, so the guard serves
it once native is measured. The plan expected through the proxy is computed on a direct connection, with the
same settings set by hand, and must differ from the engine's own plan of the client's text (else the test could
not tell the two apart).
"""

from __future__ import annotations

import json
import math
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import duckdb
import psycopg
import pytest
from psycopg import generators, pq, waiting
from psycopg.conninfo import conninfo_to_dict, make_conninfo

from rlqopt.connectors.base import Dialect
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.optimizer.arms.hints import (
    DEFAULT_HINTS,
    DUCKDB_FORCED_OPTIMIZERS,
    POSTGRES_HINT_SETS,
    Arm,
    HintSet,
    Proposal,
)
from rlqopt.optimizer.templates import template_id
from rlqopt.server.proxy import ProxyConfig, ProxyServer, RewriteOutcome, running_in_thread
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from rlqopt.server.proxy.guard.policy import NATIVE, Guard, GuardConfig, Variant
from rlqopt.server.proxy.planning import explain
from rlqopt.server.workloads.store import ArmRow
from tests.pg_star_schema import STAR_SCHEMA

PSQL = Path("/usr/lib/postgresql/15/bin/psql")
NO_HASHJOIN = next(h for h in POSTGRES_HINT_SETS if h.name == "no_hashjoin")
WHERE = "o.o_cust = c.c_id AND c.c_nation = n.n_id AND n.n_region = r.r_id AND c.c_score < 5"
JOINS = (
    "region r JOIN nation n ON n.n_region = r.r_id JOIN cust c ON c.c_nation = n.n_id "
    "JOIN orders o ON o.o_cust = c.c_id"
)
# The client's statement, and the variant's text: the same join, in the order the test forces.
PG_JOIN = f"SELECT r.r_name, count(*) FROM orders o, cust c, nation n, region r WHERE {WHERE} GROUP BY 1 ORDER BY 1"
PG_FORCED = f"SELECT r.r_name, count(*) FROM {JOINS} WHERE c.c_score < 5 GROUP BY 1 ORDER BY 1"
PG_COUNTING = f"SELECT count(nextval('explain_seq')) FROM orders o, cust c, nation n, region r WHERE {WHERE}"
PG_COUNTING_FORCED = f"SELECT count(nextval('explain_seq')) FROM {JOINS} WHERE c.c_score < 5"
ORDER = "(((r JOIN n) JOIN c) JOIN o)"

_PG_SCHEMA = STAR_SCHEMA + "CREATE SEQUENCE explain_seq;\n"


class _FixedArms:
    """Native and one variant per known statement: its forced text under `hints`, claimed five times faster."""

    def __init__(self, dialect: Dialect, rewrites: dict[str, str], hints: HintSet, order: str) -> None:
        self._arm = Arm("learned", hints)
        self._dialect, self._rewrites, self._order = dialect, rewrites, order

    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome:
        forced = self._rewrites.get(sql)
        if forced is None:
            return RewriteOutcome(None, "not a statement of this test", 0.0)
        variant = Proposal(self._arm, forced, self._arm.settings(self._dialect), math.log(0.2))
        arms = (Proposal(Arm(NATIVE), sql, ()), variant)
        return RewriteOutcome(forced, "test", 0.0, proposals=arms, join_order=self._order)


def _measured_faster(proxy: ProxyServer, sql: str, arm: str) -> None:
    """Give the guard measured evidence that `arm` of `sql` (its native plan already measured) is faster: five runs
    of 10 us each. A claimed win alone is never served."""
    assert proxy.guard is not None
    template = template_id(sql)
    (database,) = {r.database for r in proxy.guard.rows() if r.template == template and r.arm == NATIVE}
    x = math.log(1e-5)
    proxy.guard.load([ArmRow(database, template, arm, 5, 5 * x, 5 * x * x, 0, False)])


@dataclass(frozen=True)
class _Notice:
    severity: str | None
    severity_nonlocalized: str | None
    sqlstate: str | None
    message_primary: str
    message_detail: str | None


class _Client:
    """A psycopg session that keeps the notices it gets, on the simple protocol or the extended one (psycopg sends
    a statement without parameters as a simple Query; a prepared one goes Parse/Bind/Execute)."""

    def __init__(self, dsn: str, *, simple: bool) -> None:
        self.conn = psycopg.connect(dsn, autocommit=True)
        self.extended = not simple
        self.notices: list[_Notice] = []
        self.conn.add_notice_handler(self._keep)

    def _keep(self, d: psycopg.errors.Diagnostic) -> None:  # a Diagnostic is valid only while its handler runs
        self.notices.append(_Notice(d.severity, d.severity_nonlocalized, d.sqlstate, d.message_primary or "",
                                    d.message_detail))  # fmt: skip

    def rows(self, sql: str) -> list[tuple[Any, ...]]:
        return self.conn.execute(sql, prepare=self.extended).fetchall()

    def plan(self, sql: str) -> list[str]:
        """An EXPLAIN's text (PostgreSQL: a line a row; DuckDB: its key and plan columns)."""
        return [str(v) for r in self.rows(sql) for v in r]

    def __enter__(self) -> _Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.conn.close()


def _plan(conn: psycopg.Connection[Any], sql: str) -> list[str]:
    return [str(v) for r in conn.execute(sql).fetchall() for v in r]


# -- the statement split and the guard's preview -------------------------------------------------------------


@pytest.mark.parametrize(
    ("sql", "prefix"),
    [
        ("EXPLAIN SELECT 1", "EXPLAIN "),
        ("  explain analyze verbose\nSELECT 1", "  explain analyze verbose\n"),
        ("EXPLAIN (ANALYZE, BUFFERS, FORMAT JSON) SELECT 1", "EXPLAIN (ANALYZE, BUFFERS, FORMAT JSON) "),
        ("EXPLAIN(COSTS off)WITH x AS (SELECT 1) SELECT * FROM x", "EXPLAIN(COSTS off)"),
        ("SELECT 1", None),
        ("EXPLAINED", None),
    ],
)
def test_split_keeps_the_clients_prefix_as_written(sql: str, prefix: str | None) -> None:
    found = explain.split(sql)
    assert (found and found.prefix) == prefix
    if found is not None:
        assert found.prefix + found.statement == sql and explain.explained(sql) == found.statement
    else:
        assert explain.explained(sql) == sql


def test_a_preview_counts_nothing_explores_nothing_and_adds_no_template() -> None:
    guard = Guard(GuardConfig(explore_share=1.0))  # would explore at every chance
    variants = [Variant("fast", math.log(0.2))]
    assert guard.choose("db", "t", variants, can_retry=True, preview=True).arm == NATIVE
    assert guard.rows() == [] and guard.executions == 0  # an EXPLAIN of a template never run adds nothing
    guard.choose("db", "t", variants, can_retry=True)
    guard.record("db", "t", NATIVE, 1.0)
    assert guard.choose("db", "t", variants, can_retry=True, preview=True).arm == NATIVE  # claimed, not measured
    guard.load([ArmRow("db", "t", "fast", 3, 3 * math.log(0.2), 3 * math.log(0.2) ** 2, 0, False)])
    counted = guard.executions
    previews = {guard.choose("db", "t", variants, can_retry=True, preview=True).arm for _ in range(50)}
    assert previews == {"fast"}  # the arm it serves, every time: never an exploration, never a native re-check
    assert guard.executions == counted and guard.explorations == 0


# -- PostgreSQL ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def explain_dsn(pg_server_dsn: str) -> Iterator[str]:
    with scratch_database(pg_server_dsn, "explain") as dsn:  # its own database: other tests use these table names
        with psycopg.connect(dsn, autocommit=True) as conn:
            conn.execute(_PG_SCHEMA)
        yield dsn


@pytest.fixture
def pg_proxy(explain_dsn: str) -> Iterator[tuple[ProxyServer, str]]:
    info = conninfo_to_dict(explain_dsn)
    config = ProxyConfig(listen_port=0, upstream_port=int(info.get("port") or 5432), guard_explore_share=0.0)
    rewriter = _FixedArms("postgres", {PG_JOIN: PG_FORCED, PG_COUNTING: PG_COUNTING_FORCED}, NO_HASHJOIN, ORDER)
    with running_in_thread(ProxyServer(config, rewriter=rewriter)) as server:
        yield server, make_conninfo(**{**info, "host": "127.0.0.1", "port": server.port})  # type: ignore[arg-type]


def _pg_forced(dsn: str, sql: str) -> list[str]:
    """`sql` on a direct connection, under the variant's settings (forced order, no hash joins), set by hand."""
    with psycopg.connect(dsn) as conn:
        for name, value in Arm("learned", NO_HASHJOIN).settings("postgres"):
            conn.execute("SELECT set_config(%s, %s, true)", [name, value])
        return _plan(conn, sql)


def test_postgres_explain_shows_the_served_arm_under_its_settings(
    pg_proxy: tuple[ProxyServer, str], explain_dsn: str
) -> None:
    proxy, via = pg_proxy
    shown = "EXPLAIN (COSTS OFF, SETTINGS) "
    with psycopg.connect(explain_dsn, autocommit=True) as direct:
        native = _plan(direct, shown + PG_JOIN)
    forced = _pg_forced(explain_dsn, shown + PG_FORCED)
    assert forced != native and "Hash Join" not in "\n".join(forced)
    assert any("join_collapse_limit = '1'" in line and "enable_hashjoin = 'off'" in line for line in forced)
    # Native measured, the variant only claimed faster: it is not served, on either protocol, and its EXPLAIN
    # shows the native plan, as its execution would run, and says so.
    for simple in (True, False):
        with _Client(via, simple=simple) as conn:
            conn.rows(PG_JOIN)
            assert conn.plan(shown + PG_JOIN) == native
            (notice,) = conn.notices
        assert notice.message_primary.startswith("rlqopt did not rewrite the explained statement")
    assert proxy.guard is not None
    runs = {r.arm: r.runs for r in proxy.guard.rows() if r.runs}
    assert runs == {NATIVE: 2} and proxy.metrics.snapshot()["rewritten"] == 0  # the EXPLAINs were no executions
    # Once the variant is measured faster, its EXPLAIN shows it; a prepared one too: its settings hold at its
    # Execute, where PostgreSQL plans an EXPLAIN's statement (a SELECT's are at its Bind).
    _measured_faster(proxy, PG_JOIN, "learned+no_hashjoin")
    detail = f"join order {ORDER}, kept by join_collapse_limit=1, from_collapse_limit=1; with enable_hashjoin=off"
    with _Client(via, simple=True) as conn:
        assert conn.plan(shown + PG_JOIN) == forced
        (notice,) = conn.notices
    assert (notice.severity, notice.severity_nonlocalized, notice.sqlstate) == ("NOTICE", "NOTICE", "00000")
    assert "rlqopt rewrote the explained statement" in notice.message_primary
    assert "arm learned+no_hashjoin" in notice.message_primary
    assert notice.message_detail == detail
    with _Client(via, simple=False) as conn:
        assert conn.plan(shown + PG_JOIN) == forced
        analyzed = "EXPLAIN (ANALYZE, COSTS OFF, TIMING OFF, SUMMARY OFF, SETTINGS) "
        assert conn.plan(analyzed + PG_JOIN) == _pg_forced(explain_dsn, analyzed + PG_FORCED)
        assert [n.message_detail for n in conn.notices] == [detail] * 2


def test_psql_prints_the_notice(pg_proxy: tuple[ProxyServer, str]) -> None:
    if not PSQL.exists():
        pytest.fail(f"psql not found at {PSQL}")
    proxy, via = pg_proxy
    with _Client(via, simple=True) as conn:
        conn.rows(PG_JOIN)  # native measured
    _measured_faster(proxy, PG_JOIN, "learned+no_hashjoin")
    run = subprocess.run([str(PSQL), "-X", "-d", via, "-c", "EXPLAIN (COSTS OFF) " + PG_JOIN],
                         capture_output=True, text=True, timeout=30)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "NOTICE:  rlqopt rewrote the explained statement: the plan shown is that of arm learned+no_hashjoin" in (
        run.stderr
    )
    assert f"DETAIL:  join order {ORDER}, kept by join_collapse_limit=1" in run.stderr
    assert "Hash Join" not in run.stdout and "Seq Scan on region r" in run.stdout


@pytest.mark.parametrize("simple", [True, False], ids=["simple", "extended"])
def test_postgres_explain_analyze_runs_the_served_arm_once(
    pg_proxy: tuple[ProxyServer, str], explain_dsn: str, simple: bool
) -> None:
    """Each joined row takes one value of a sequence, so the sequence tells how often the statement ran."""
    proxy, via = pg_proxy
    assert proxy.guard is not None
    with _Client(via, simple=simple) as conn:
        (rows,) = conn.rows(PG_COUNTING)[0]  # measured natively (and counted by the sequence)
        _measured_faster(proxy, PG_COUNTING, "learned+no_hashjoin")
        measured = {r.arm: r.runs for r in proxy.guard.rows()}
        before = conn.rows("SELECT last_value FROM explain_seq")[0]
        (doc,) = conn.rows("EXPLAIN (ANALYZE, BUFFERS, FORMAT JSON) " + PG_COUNTING)[0]
        after = conn.rows("SELECT last_value FROM explain_seq")[0]
        notices = conn.notices
    assert rows > 0 and before is not None and after is not None
    assert after[0] - before[0] == rows  # the statement ran exactly once
    plan = doc[0]["Plan"] if isinstance(doc, list) else json.loads(doc)[0]["Plan"]

    def nodes(node: dict[str, Any]) -> list[str]:
        return [node["Node Type"], *(n for child in node.get("Plans", ()) for n in nodes(child))]

    assert "Shared Hit Blocks" in plan and "Actual Rows" in plan  # the client's options held
    assert {r.arm: r.runs for r in proxy.guard.rows()} == measured  # EXPLAIN ANALYZE is no latency sample
    assert len(notices) == 1  # the served variant ran: no hash join anywhere in the plan it reports
    assert "Hash Join" not in nodes(plan) and "arm learned+no_hashjoin" in notices[0].message_primary


def test_postgres_explain_of_anything_else_passes_through_untouched(
    pg_proxy: tuple[ProxyServer, str], explain_dsn: str
) -> None:
    unplanned = PG_JOIN.replace("c_score < 5", "c_score < 6")  # a multi-join the rewriter has nothing for
    statements = ["EXPLAIN SELECT r_name FROM region WHERE r_id = 1", "EXPLAIN (COSTS OFF) SELECT 1",
                  "EXPLAIN (FORMAT YAML) " + unplanned]  # fmt: skip
    _, via = pg_proxy
    with psycopg.connect(explain_dsn, autocommit=True) as direct:
        expected = [_plan(direct, sql) for sql in [*statements, "EXPLAIN " + PG_JOIN]]
    for simple in (True, False):
        with _Client(via, simple=simple) as conn:
            conn.rows(PG_JOIN)
            assert [conn.plan(sql) for sql in statements] == expected[:-1]
            conn.conn.execute("SET rlqopt.enabled = off")  # the session's switch holds for EXPLAIN too
            assert conn.plan("EXPLAIN " + PG_JOIN) == expected[-1]
            assert conn.notices == []


# -- DuckDB -------------------------------------------------------------------------------------------------------

DUCK_WHERE = "c.c_nation = n.n_id AND n.n_region = r.r_id AND c.c_score < 5"
DUCK_JOINS = "region r JOIN nation n ON n.n_region = r.r_id JOIN cust c ON c.c_nation = n.n_id"
DUCK_JOIN = f"SELECT r.r_name, count(*) AS n FROM cust c, nation n, region r WHERE {DUCK_WHERE} GROUP BY 1 ORDER BY 1"
DUCK_FORCED = f"SELECT r.r_name, count(*) AS n FROM {DUCK_JOINS} WHERE c.c_score < 5 GROUP BY 1 ORDER BY 1"
DUCK_COUNTING = f"SELECT count(nextval('explain_seq')) AS n FROM cust c, nation n, region r WHERE {DUCK_WHERE}"
DUCK_COUNTING_FORCED = f"SELECT count(nextval('explain_seq')) AS n FROM {DUCK_JOINS} WHERE c.c_score < 5"
DUCK_ORDER = "((r JOIN n) JOIN c)"


@pytest.fixture(scope="module")
def duck_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("explain") / "served.duckdb"
    with duckdb.connect(str(path)) as conn:
        conn.execute("""
            CREATE TABLE region AS SELECT i AS r_id, 'r' || i AS r_name FROM range(1, 6) t(i);
            CREATE TABLE nation AS SELECT i AS n_id, 1 + i % 5 AS n_region FROM range(1, 26) t(i);
            CREATE TABLE cust AS SELECT i AS c_id, 1 + i % 25 AS c_nation, i % 100 AS c_score FROM range(1, 20001) t(i);
            CREATE SEQUENCE explain_seq;
        """)
    return path


def _duck_rows(rows: list[tuple[Any, ...]]) -> list[str]:
    return [str(v) for r in rows for v in r]


@pytest.fixture(scope="module")
def duck_plans(duck_file: Path) -> dict[str, list[str]]:
    """Plans on a direct connection, made before any proxy opens the file (DuckDB allows one configuration)."""
    unplanned = DUCK_JOIN.replace("c_score < 5", "c_score < 6")  # a multi-join the rewriter has nothing for
    plans = {}
    with duckdb.connect(str(duck_file), read_only=True) as conn:
        for sql in ("EXPLAIN " + DUCK_JOIN, "EXPLAIN SELECT r_name FROM region WHERE r_id = 1", "EXPLAIN SELECT 1",
                    "EXPLAIN " + unplanned):  # fmt: skip
            plans[sql] = _duck_rows(conn.execute(sql).fetchall())
        conn.execute(f"SET disabled_optimizers = '{','.join(DUCKDB_FORCED_OPTIMIZERS)}'")  # as the proxy forces
        plans["forced"] = _duck_rows(conn.execute("EXPLAIN " + DUCK_FORCED).fetchall())
    return plans


@pytest.fixture
def duck_proxy(
    duck_file: Path, duck_plans: dict[str, list[str]], request: pytest.FixtureRequest
) -> Iterator[tuple[ProxyServer, str]]:
    rewrites = {DUCK_JOIN: DUCK_FORCED, DUCK_COUNTING: DUCK_COUNTING_FORCED}
    rewriter = _FixedArms("duckdb", rewrites, DEFAULT_HINTS, DUCK_ORDER)
    config = ProxyConfig(backend="duckdb", duckdb_path=duck_file, listen_port=0, guard=getattr(request, "param", True),
                         guard_explore_share=0.0, duck_auth=DuckAuth(trust=True))  # fmt: skip
    with running_in_thread(ProxyServer(config, rewriter=rewriter)) as server:
        yield server, f"host=127.0.0.1 port={server.port} user=demo dbname=served"


@pytest.mark.parametrize("duck_proxy", [False], indirect=True, ids=["every-rewrite-runs"])
def test_duckdb_explain_shows_the_forced_order(
    duck_proxy: tuple[ProxyServer, str], duck_plans: dict[str, list[str]]
) -> None:
    proxy, via = duck_proxy
    assert duck_plans["forced"] != duck_plans["EXPLAIN " + DUCK_JOIN]
    for simple in (True, False):
        with _Client(via, simple=simple) as conn:
            assert conn.plan("EXPLAIN " + DUCK_JOIN) == duck_plans["forced"]
            (notice,) = conn.notices
        assert (notice.severity, notice.sqlstate) == ("NOTICE", "00000")
        assert notice.message_primary.startswith("rlqopt rewrote the explained statement")
        assert notice.message_detail == (
            f"join order {DUCK_ORDER}, kept by DuckDB's disabled_optimizers=join_order,build_side_probe_side"
        )
    assert proxy.metrics.snapshot()["rewritten"] == 0


@pytest.mark.parametrize("simple", [True, False], ids=["simple", "extended"])
def test_duckdb_explain_analyze_runs_the_served_arm_once(duck_proxy: tuple[ProxyServer, str], simple: bool) -> None:
    """Each joined row takes one value of a sequence, so the sequence tells how often the statement ran."""
    proxy, via = duck_proxy
    assert proxy.guard is not None
    with _Client(via, simple=simple) as conn:
        (rows,) = conn.rows(DUCK_COUNTING)[0]  # native first (the guard is on here)
        _measured_faster(proxy, DUCK_COUNTING, "learned")
        (before,) = conn.rows("SELECT currval('explain_seq')")[0]
        runs = {r.arm: r.runs for r in proxy.guard.rows() if r.runs}
        analyzed = conn.rows("EXPLAIN ANALYZE " + DUCK_COUNTING)
        (after,) = conn.rows("SELECT currval('explain_seq')")[0]
        (notice,) = conn.notices
    assert rows > 0 and after - before == rows  # the statement ran exactly once
    assert analyzed[0][0] == "analyzed_plan"
    assert "arm learned" in notice.message_primary  # native measured, the variant measured faster: it is served
    assert runs[NATIVE] == 1
    assert {r.arm: r.runs for r in proxy.guard.rows() if r.runs} == runs  # EXPLAIN ANALYZE is no latency sample


def test_duckdb_explain_of_anything_else_passes_through_untouched(
    duck_proxy: tuple[ProxyServer, str], duck_plans: dict[str, list[str]]
) -> None:
    statements = [s for s in duck_plans if s.startswith("EXPLAIN") and DUCK_JOIN not in s]
    _, via = duck_proxy
    for simple in (True, False):
        with _Client(via, simple=simple) as conn:
            conn.conn.execute("SET rlqopt.enabled = off")
            off = conn.plan("EXPLAIN " + DUCK_JOIN)  # the session's switch holds for EXPLAIN
            conn.conn.execute("SET rlqopt.enabled = on")
            assert [conn.plan(s) for s in statements] == [duck_plans[s] for s in statements]
            assert off == duck_plans["EXPLAIN " + DUCK_JOIN]
            assert conn.notices == []


def test_duckdb_describes_a_prepared_explain(duck_proxy: tuple[ProxyServer, str]) -> None:
    """libpq's PQsendPrepare + PQsendDescribePrepared (pgjdbc describes its statements too): Describe of a statement.

    Sent without blocking, as psycopg sends its own (a blocking libpq call would hold up the proxy's thread)."""
    _, via = duck_proxy
    with psycopg.connect(via, autocommit=True) as conn:
        pgconn = conn.pgconn
        pgconn.send_prepare(b"shown", ("EXPLAIN ANALYZE " + DUCK_JOIN).encode())
        (prepared,) = waiting.wait(generators.execute(pgconn), pgconn.socket)
        assert prepared.status == pq.ExecStatus.COMMAND_OK, prepared.error_message
        pgconn.send_describe_prepared(b"shown")
        (described,) = waiting.wait(generators.execute(pgconn), pgconn.socket)
        assert described.status == pq.ExecStatus.COMMAND_OK, described.error_message
        assert [described.fname(i) for i in range(described.nfields)] == [b"explain_key", b"explain_value"]
        assert [described.ftype(i) for i in range(described.nfields)] == [25, 25]
