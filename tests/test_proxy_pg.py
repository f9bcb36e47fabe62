"""The proxy in front of the real PostgreSQL: real clients (psql, psycopg 3, pgbench), real optimizer.

Every check compares what a client sees through the proxy with what the same client
sees connected directly, or with what PostgreSQL itself must answer.
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psycopg
import pytest
from psycopg.conninfo import conninfo_to_dict, make_conninfo

from rlqopt.server.api.metrics import render
from rlqopt.server.api.routers.ops import proxy_families
from rlqopt.server.proxy import PlanQueryRewriter, ProxyConfig, ProxyServer, RewriteOutcome, running_in_thread
from rlqopt.server.proxy.planning.rewriter import side_connector_factory
from rlqopt.server.proxy.postgres.session import PYTHON_STAY
from rlqopt.server.proxy.server import SWITCH_INTERVAL_S
from tests.pg_star_schema import STAR_SCHEMA

PG_BIN = Path("/usr/lib/postgresql/15/bin")

# A plpgsql IMMUTABLE function with no arguments is folded into a constant while the
# statement is planned, so selecting it reveals the join_collapse_limit the planner saw.
_SCHEMA = (
    STAR_SCHEMA
    + """CREATE FUNCTION planned_join_collapse_limit() RETURNS text LANGUAGE plpgsql IMMUTABLE
  AS $$ BEGIN RETURN current_setting('join_collapse_limit'); END $$;
"""
)

JOIN4 = (
    "SELECT r.r_name, count(*) AS n, sum(o.o_total) AS total, planned_join_collapse_limit() AS planned "
    "FROM orders o, cust c, nation n, region r "
    "WHERE o.o_cust = c.c_id AND c.c_nation = n.n_id AND n.n_region = r.r_id AND c.c_score < {} "
    "GROUP BY r.r_name ORDER BY r.r_name"
)


def _dsn_to(dsn: str, **changes: object) -> str:
    info = conninfo_to_dict(dsn)
    info.update(changes)
    return make_conninfo(**info)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def schema_dsn(pg_dsn: str) -> str:
    with psycopg.connect(pg_dsn, autocommit=True) as conn:
        conn.execute(_SCHEMA)
    return pg_dsn


@pytest.fixture(scope="module", params=[True, False], ids=["c-relay", "python-relay"])
def proxy(schema_dsn: str, request: pytest.FixtureRequest) -> Iterator[ProxyServer]:
    """The proxy twice: with quiet sessions relayed by the C thread, and with every byte through Python."""
    info = conninfo_to_dict(schema_dsn)
    config = ProxyConfig(
        listen_port=0,
        upstream_host=str(info.get("host", "127.0.0.1")),
        upstream_port=int(info.get("port", 5432)),
        c_relay=request.param,
        guard=False,  # these tests are about the rewrite machinery: every rewrite runs (the guard: test_proxy_guard)
    )
    rewriter = PlanQueryRewriter(
        side_connector_factory("postgres", stats_dsn=schema_dsn, duckdb_path=None), dialect="postgres"
    )
    with running_in_thread(ProxyServer(config, rewriter=rewriter)) as server:
        yield server
    rewriter.close()


@pytest.fixture
def via(proxy: ProxyServer, schema_dsn: str) -> str:
    """A DSN for the test database through the proxy."""
    return _dsn_to(schema_dsn, host="127.0.0.1", port=proxy.port)


def _psql(dsn: str, *args: str) -> subprocess.CompletedProcess[str]:
    if not (PG_BIN / "psql").exists():
        pytest.skip(f"psql not found in {PG_BIN}")
    return subprocess.run(
        [str(PG_BIN / "psql"), "-X", "-v", "ON_ERROR_STOP=1", "-d", dsn, *args],
        capture_output=True,
        text=True,
        timeout=30,
    )


def test_psql_c_and_dt(via: str, schema_dsn: str) -> None:
    direct = _psql(schema_dsn, "-c", "SELECT r_name FROM region ORDER BY 1; SELECT 2 AS two", "-c", r"\dt")
    proxied = _psql(via, "-c", "SELECT r_name FROM region ORDER BY 1; SELECT 2 AS two", "-c", r"\dt")
    assert proxied.returncode == 0, proxied.stderr
    assert proxied.stdout == direct.stdout
    assert "orders" in proxied.stdout and "region" in proxied.stdout


def test_psql_error_is_relayed(via: str, schema_dsn: str) -> None:
    direct = _psql(schema_dsn, "-c", "SELECT * FROM no_such_table")
    proxied = _psql(via, "-c", "SELECT * FROM no_such_table")
    assert proxied.returncode == direct.returncode != 0
    assert proxied.stderr == direct.stderr


def test_psycopg_parameterised_and_prepared(via: str, schema_dsn: str) -> None:
    query = "SELECT c_id, c_score FROM cust WHERE c_nation = %s AND c_score < %s ORDER BY c_id"
    with psycopg.connect(schema_dsn) as direct, psycopg.connect(via) as conn:
        expected = direct.execute(query, (3, 40)).fetchall()
        assert conn.execute(query, (3, 40)).fetchall() == expected
        for _ in range(7):  # past psycopg's prepare threshold and PostgreSQL's custom-plan phase
            assert conn.execute(query, (3, 40), prepare=True).fetchall() == expected
        assert conn.execute("SELECT %s::text || %s::text", ("a", None)).fetchone() == (None,)


def test_copy_in_and_out(via: str) -> None:
    rows = [(i, f"line {i}\twith tab") for i in range(500)]
    with psycopg.connect(via, autocommit=True) as conn:
        conn.execute("CREATE TEMP TABLE copied (k int, v text)")
        with conn.cursor() as cur:
            with cur.copy("COPY copied (k, v) FROM STDIN") as copy:
                for row in rows:
                    copy.write_row(row)
            assert cur.rowcount == len(rows)
            out = bytearray()
            with cur.copy("COPY (SELECT k, v FROM copied ORDER BY k) TO STDOUT") as copy:
                for chunk in copy:
                    out += chunk
        lines = bytes(out).decode().splitlines()
        assert len(lines) == len(rows) and lines[7] == "7\tline 7\\twith tab"


def test_transaction_error_and_rollback(via: str) -> None:
    with psycopg.connect(via) as conn:
        conn.execute("CREATE TEMP TABLE t (k int PRIMARY KEY)")
        conn.commit()
        conn.execute("INSERT INTO t VALUES (1)")
        with pytest.raises(psycopg.errors.UniqueViolation):
            conn.execute("INSERT INTO t VALUES (1)")
        with pytest.raises(psycopg.errors.InFailedSqlTransaction):
            conn.execute("SELECT 1")
        conn.rollback()
        assert conn.execute("SELECT count(*) FROM t").fetchone() == (0,)
        with conn.transaction():
            conn.execute("INSERT INTO t VALUES (2)")
        assert conn.execute("SELECT k FROM t").fetchall() == [(2,)]


def test_notice_is_relayed(via: str) -> None:
    notices: list[str] = []
    with psycopg.connect(via, autocommit=True) as conn:
        conn.add_notice_handler(lambda d: notices.append(d.message_primary or ""))
        conn.execute("DO $$ BEGIN RAISE NOTICE 'hello from the server'; END $$")
    assert notices == ["hello from the server"]


def _sessions_end(proxy: ProxyServer, active: int, timeout_s: float = 5.0) -> dict[str, object]:
    """The counters once at most `active` sessions are left (fails if that takes over `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    while True:
        snapshot = proxy.metrics.snapshot()
        assert isinstance(snapshot["sessions_active"], int)
        if snapshot["sessions_active"] <= active:
            return snapshot
        assert time.monotonic() < deadline, f"{snapshot['sessions_active']} sessions still open after {timeout_s}s"
        time.sleep(0.05)


def _closed_handbacks(snapshot: dict[str, object]) -> int:
    handbacks = snapshot.get("c_relay_handbacks", {})
    assert isinstance(handbacks, dict)
    return int(handbacks.get("closed", 0))


def test_a_client_gone_without_terminate_ends_its_session(via: str, proxy: ProxyServer) -> None:
    """A crashed client sends no Terminate: the relay sees EOF, and the session must end (not bounce on it)."""
    before = _sessions_end(proxy, 0)
    conn = psycopg.connect(via, autocommit=True)
    assert conn.execute("SELECT 1").fetchone() == (1,)
    time.sleep(0.1)  # quiet now: with the C relay on, the session is there
    gone = socket.socket(fileno=os.dup(conn.pgconn.socket))
    gone.shutdown(socket.SHUT_RDWR)
    gone.close()
    after = _sessions_end(proxy, 0)
    assert _closed_handbacks(after) - _closed_handbacks(before) <= 1
    conn.close()


def test_a_backend_terminated_upstream_reaches_the_client(via: str, schema_dsn: str, proxy: ProxyServer) -> None:
    before = _sessions_end(proxy, 0)
    with psycopg.connect(via, autocommit=True) as conn:
        pid = conn.execute("SELECT pg_backend_pid()").fetchone()
        time.sleep(0.1)
        with psycopg.connect(schema_dsn, autocommit=True) as admin:
            admin.execute("SELECT pg_terminate_backend(%s)", pid)
        with pytest.raises(psycopg.OperationalError, match="terminating connection"):
            conn.execute("SELECT 1")
    after = _sessions_end(proxy, 0)
    assert _closed_handbacks(after) - _closed_handbacks(before) <= 1


def test_cancel_reaches_the_right_backend(via: str, proxy: ProxyServer) -> None:
    with psycopg.connect(via, autocommit=True) as conn, psycopg.connect(via, autocommit=True) as bystander:
        timer = threading.Timer(0.5, conn.cancel_safe)
        timer.start()
        start = time.perf_counter()
        with pytest.raises(psycopg.errors.QueryCanceled):
            conn.execute("SELECT pg_sleep(10)")
        elapsed = time.perf_counter() - start
        timer.join()
        assert elapsed < 2.0, f"cancel took {elapsed:.2f}s"
        assert conn.execute("SELECT 41 + 1").fetchone() == (42,)
        assert bystander.execute("SELECT 'still here'").fetchone() == ("still here",)
    assert proxy.metrics.snapshot()["cancels"] >= 1


def test_concurrent_sessions_each_get_their_own_backend(via: str) -> None:
    pids: set[int] = set()
    errors: list[BaseException] = []

    def client() -> None:
        try:
            with psycopg.connect(via) as conn:
                pid = conn.execute("SELECT pg_backend_pid()").fetchone()
                assert pid is not None
                pids.add(pid[0])
                for i in range(20):
                    assert conn.execute("SELECT %s::int * 2", (i,)).fetchone() == (2 * i,)
                time.sleep(0.2)  # hold the session so all clients overlap
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=client) for _ in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors
    assert len(pids) == 12


# -- interception -------------------------------------------------------------------


def test_simple_query_rewritten_with_forced_order(
    via: str, schema_dsn: str, proxy: ProxyServer, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="rlqopt.proxy")
    sql = JOIN4.format(50)
    with psycopg.connect(schema_dsn, autocommit=True) as direct:
        expected = direct.execute(sql).fetchall()
    before = proxy.metrics.snapshot()["rewritten"]
    proxied = _psql(via, "-A", "-c", sql, "-c", "SHOW join_collapse_limit", "-c", "SHOW from_collapse_limit")
    assert proxied.returncode == 0, proxied.stderr
    lines = proxied.stdout.splitlines()
    assert lines[0] == "r_name|n|total|planned"
    got = [tuple(line.split("|")) for line in lines[1 : 1 + len(expected)]]
    # Same rows, but the planner saw join_collapse_limit=1 only for the rewritten statement.
    assert [row[:3] for row in got] == [(r, str(n), str(t)) for r, n, t, _ in expected]
    assert {row[3] for row in got} == {"1"} and {row[3] for row in expected} == {"8"}
    tail = [f"({len(expected)} rows)", "join_collapse_limit", "8", "(1 row)", "from_collapse_limit", "8", "(1 row)"]
    assert lines[1 + len(expected) :] == tail
    assert proxy.metrics.snapshot()["rewritten"] == before + 1
    assert any("rewrite original=" in r.getMessage() for r in caplog.records)


def test_extended_query_rewritten_with_parameters(via: str, schema_dsn: str, proxy: ProxyServer) -> None:
    sql = JOIN4.format("%s")
    with psycopg.connect(schema_dsn) as direct, psycopg.connect(via) as conn:
        conn.execute("SET join_collapse_limit = 6")  # a client setting the proxy must restore, not reset
        conn.commit()
        for score in (10, 60, 60, 60, 60, 60, 60, 90):
            expected = direct.execute(sql, (score,)).fetchall()
            got = conn.execute(sql, (score,), prepare=score == 60).fetchall()
            assert [r[:3] for r in got] == [r[:3] for r in expected]
            assert {r[3] for r in got} == {"1"}
            assert conn.execute("SHOW join_collapse_limit").fetchone() == ("6",)
        conn.rollback()
        # Inside a transaction that fails in the rewritten statement, the rollback restores everything.
        with pytest.raises(psycopg.errors.DivisionByZero):
            conn.execute(sql.replace("count(*) AS n", "count(*) / 0 AS n"), (10,))
        conn.rollback()
        assert conn.execute("SHOW join_collapse_limit").fetchone() == ("6",)


def test_session_switch_turns_interception_off(via: str, proxy: ProxyServer) -> None:
    sql = JOIN4.format(30)
    with psycopg.connect(via, autocommit=True) as conn:
        assert {r[3] for r in conn.execute(sql).fetchall()} == {"1"}
        conn.execute("SET rlqopt.enabled = off")
        before = proxy.metrics.snapshot()["rewritten"]
        assert {r[3] for r in conn.execute(sql).fetchall()} == {"8"}
        assert proxy.metrics.snapshot()["rewritten"] == before
        assert conn.execute("SHOW rlqopt.enabled").fetchone() == ("off",)
        conn.execute("RESET rlqopt.enabled")
        assert {r[3] for r in conn.execute(sql).fetchall()} == {"1"}
        conn.execute("SET RLQOPT.Enabled TO off")  # setting names ignore case, in PostgreSQL and in the proxy
        assert {r[3] for r in conn.execute(sql).fetchall()} == {"8"}


class _Failing:
    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome:
        raise RuntimeError("optimizer exploded")


class _Slow:
    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome:
        time.sleep(1.0)
        return RewriteOutcome("SELECT 'never used'", "late", 1.0)


@pytest.mark.parametrize(("rewriter", "reason"), [(_Failing(), "optimizer error"), (_Slow(), "planning over budget")])
def test_fallback_forwards_the_original(schema_dsn: str, rewriter: object, reason: str) -> None:
    info = conninfo_to_dict(schema_dsn)
    # Unguarded: with the guard on, a template's first execution runs natively and plans in the background
    # (tests/test_proxy_guard.py), so no fallback would be counted on the request path.
    config = ProxyConfig(listen_port=0, upstream_port=int(info.get("port", 5432)), planning_budget_s=0.3, guard=False)
    sql = JOIN4.format(50)
    with running_in_thread(ProxyServer(config, rewriter=rewriter)) as server:  # type: ignore[arg-type]
        with psycopg.connect(_dsn_to(schema_dsn, port=server.port), autocommit=True) as conn:
            assert {r[3] for r in conn.execute(sql).fetchall()} == {"8"}
        snap = server.metrics.snapshot()
    assert snap["fallbacks"] == 1 and snap["rewritten"] == 0
    assert reason in snap["fallback_reasons"]  # type: ignore[operator]


# -- TLS --------------------------------------------------------------------------


def test_ssl_refused_by_default_and_tls_when_configured(schema_dsn: str, via: str, tmp_path: Path) -> None:
    with pytest.raises(psycopg.OperationalError, match="does not support SSL"):
        psycopg.connect(_dsn_to(via, sslmode="require"), connect_timeout=5)
    with psycopg.connect(_dsn_to(via, sslmode="prefer")) as conn:
        assert not conn.pgconn.ssl_in_use
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed, so no certificate can be made for the TLS half")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    openssl = ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=localhost"]
    subprocess.run(
        [*openssl, "-keyout", str(key), "-out", str(cert)],
        check=True,
        capture_output=True,
    )
    info = conninfo_to_dict(schema_dsn)
    config = ProxyConfig(listen_port=0, upstream_port=int(info.get("port", 5432)), tls_cert=cert, tls_key=key)
    with running_in_thread(ProxyServer(config)) as server:
        conn = psycopg.connect(_dsn_to(schema_dsn, port=server.port, sslmode="require"))
        with conn:
            assert conn.pgconn.ssl_in_use
            assert conn.execute("SELECT count(*) FROM region").fetchone() == (5,)


def _relay_counts(proxy: ProxyServer) -> tuple[int, int]:
    """(sessions attached to the C relay, sessions it handed back because a message needed Python), so far."""
    snapshot = proxy.metrics.snapshot()
    handbacks = snapshot.get("c_relay_handbacks", {})
    attached = snapshot.get("c_relay_attached", 0)
    assert isinstance(handbacks, dict) and isinstance(attached, int)
    return attached, int(handbacks.get("python", 0))


def test_decided_statements_in_a_row_keep_the_session_off_the_c_relay(via: str, proxy: ProxyServer) -> None:
    """Each rewritten statement needs Python: a session sending them back to back is handed back by the C thread
    once, not once per statement; once it sends only plain statements, the C relay takes it again."""
    if not proxy.config.c_relay:
        pytest.skip("about the C relay")
    statements = [JOIN4.format(50 + limit) for limit in range(6)]

    def back_on_the_c_relay(conn: psycopg.Connection[Any], attached: int) -> bool:
        for _ in range(PYTHON_STAY + 2):
            assert conn.execute("SELECT 1").fetchall() == [(1,)]
        deadline = time.monotonic() + 60  # a hang guard: the C thread takes the quiet session back
        while _relay_counts(proxy)[0] == attached and time.monotonic() < deadline:
            time.sleep(0.05)
        return _relay_counts(proxy)[0] > attached

    with psycopg.connect(via, autocommit=True, cursor_factory=psycopg.ClientCursor) as conn:
        for sql in statements:  # planned now, so below every one is decided (none falls back over budget)
            assert conn.execute(sql).fetchall()
        assert back_on_the_c_relay(conn, _relay_counts(proxy)[0])
        attached, handed_back = _relay_counts(proxy)
        for sql in statements:
            assert conn.execute(sql).fetchall()
        assert _relay_counts(proxy)[1] - handed_back == 1
        assert back_on_the_c_relay(conn, attached)


def test_a_running_proxy_shortens_the_interpreter_lock_hand_over(proxy: ProxyServer) -> None:
    """Planning runs in threads of the proxy's process: the relay must not wait CPython's default 5 ms for the lock."""
    assert sys.getswitchinterval() <= SWITCH_INTERVAL_S < 0.005


# -- pgbench --------------------------------------------------------------------------


def _pgbench(dsn: str, *args: str) -> subprocess.CompletedProcess[str]:
    info = conninfo_to_dict(dsn)
    cmd = [str(PG_BIN / "pgbench"), "-h", str(info["host"]), "-p", str(info["port"]), "-U", str(info["user"])]
    return subprocess.run([*cmd, *args, str(info["dbname"])], capture_output=True, text=True, timeout=120)


def test_pgbench_through_the_proxy(via: str, proxy: ProxyServer) -> None:
    if not (PG_BIN / "pgbench").exists():
        pytest.skip(f"pgbench not found in {PG_BIN}")
    init = _pgbench(via, "-i", "-s", "1", "-q")
    assert init.returncode == 0, init.stderr
    for mode in ("simple", "extended", "prepared"):
        run = _pgbench(via, "-S", "-M", mode, "-c", "4", "-j", "2", "-T", "2")
        assert run.returncode == 0, run.stderr
        assert "number of failed transactions: 0 " in run.stdout, run.stdout
        processed = next(line for line in run.stdout.splitlines() if "transactions actually processed" in line)
        assert int(processed.split(":")[1].split("/")[0]) > 0
    snapshot = proxy.metrics.snapshot()
    assert ("c_relay_attached" in snapshot) == proxy.config.c_relay
    if proxy.config.c_relay:  # pgbench never needs Python after start-up: its sessions go to the C thread
        attached = snapshot["c_relay_attached"]
        assert isinstance(attached, int) and attached >= 3 * 4
        assert "rlqopt_proxy_c_relay_handbacks_total" in render(proxy_families(snapshot))
