"""The embedded DuckDB backend behind the same PostgreSQL frontend: psql and psycopg against a real DuckDB file."""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import duckdb
import psycopg
import pytest

from rlqopt.server.proxy import PlanQueryRewriter, ProxyConfig, ProxyServer, running_in_thread
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from rlqopt.server.proxy.planning.rewriter import side_connector_factory

PSQL = Path("/usr/lib/postgresql/15/bin/psql")

JOIN3 = (
    "SELECT r.r_name, count(*) AS n, sum(c.c_score) AS score FROM cust c, nation n, region r "
    "WHERE c.c_nation = n.n_id AND n.n_region = r.r_id AND c.c_score < {} GROUP BY r.r_name ORDER BY r.r_name"
)


@pytest.fixture(scope="module")
def db_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("duck") / "served.duckdb"
    conn = duckdb.connect(str(path))
    conn.execute("""
        CREATE TABLE region AS SELECT i AS r_id, 'r' || i AS r_name FROM range(1, 6) t(i);
        CREATE TABLE nation AS SELECT i AS n_id, 1 + i % 5 AS n_region, 'n' || i AS n_name FROM range(1, 26) t(i);
        CREATE TABLE cust AS SELECT i::INTEGER AS c_id, (1 + i % 25)::INTEGER AS c_nation,
            (i % 100)::INTEGER AS c_score,
            (i / 7.0)::DECIMAL(10,2) AS c_bal, DATE '2020-01-01' + (i % 30)::INTEGER AS c_day, i % 2 = 0 AS c_even
            FROM range(1, 2001) t(i);
    """)
    conn.close()
    return path


@pytest.fixture(scope="module")
def proxy(db_path: Path) -> Iterator[ProxyServer]:
    rewriter = PlanQueryRewriter(
        side_connector_factory("duckdb", stats_dsn="", duckdb_path=str(db_path)), dialect="duckdb"
    )
    config = ProxyConfig(
        backend="duckdb", duckdb_path=db_path, listen_port=0, guard=False, duck_auth=DuckAuth(trust=True)
    )  # every rewrite runs
    with running_in_thread(ProxyServer(config, rewriter=rewriter)) as server:
        yield server
    rewriter.close()


@pytest.fixture
def dsn(proxy: ProxyServer) -> str:
    return f"host=127.0.0.1 port={proxy.port} user=demo dbname=served"


def test_psql_connects_queries_and_lists_tables(dsn: str) -> None:
    if not PSQL.exists():
        pytest.skip(f"psql not found at {PSQL}")
    run = subprocess.run(
        [
            str(PSQL),
            "-X",
            "-d",
            dsn,
            "-c",
            "SELECT r_id, r_name FROM region ORDER BY r_id LIMIT 2; SELECT 3 AS x",
            "-c",
            r"\dt",
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert run.returncode == 0, run.stderr
    assert " r_id | r_name \n------+--------\n    1 | r1\n    2 | r2\n(2 rows)" in run.stdout
    assert " x \n---\n 3\n(1 row)" in run.stdout
    listed = run.stdout.split("List of relations")[1]
    assert all(f"| {name}" in listed for name in ("cust", "nation", "region"))


def test_types_and_parameters(dsn: str) -> None:
    query = "SELECT c_id, c_bal, c_day, c_even FROM cust WHERE c_nation = %s AND c_score < %s ORDER BY c_id"
    with psycopg.connect(dsn, autocommit=True) as conn:
        cur = conn.execute(query, (3, 40))
        rows = cur.fetchall()
        assert cur.description is not None
        assert [d.type_code for d in cur.description] == [23, 1700, 1082, 16]  # int4, numeric, date, bool
        again = conn.execute(query, (3, 40), prepare=True).fetchall()
    ids = [i for i in range(1, 2001) if 1 + i % 25 == 3 and i % 100 < 40]  # how the fixture built the table
    assert rows == again and [r[0] for r in rows] == ids
    assert str(rows[0][1]) == "0.29" and rows[0][2].isoformat() == "2020-01-03" and rows[0][3] is True


def test_error_rollback_and_transactions(dsn: str) -> None:
    with psycopg.connect(dsn) as conn:
        conn.execute("CREATE TABLE IF NOT EXISTS scratch (k INTEGER)")
        conn.commit()
        with pytest.raises(psycopg.errors.UndefinedTable):
            conn.execute("SELECT * FROM no_such_table")
        with pytest.raises(psycopg.errors.InFailedSqlTransaction):
            conn.execute("SELECT 1")
        conn.rollback()
        conn.execute("INSERT INTO scratch VALUES (%s), (%s)", (1, 2))
        conn.rollback()
        assert conn.execute("SELECT count(*) FROM scratch").fetchone() == (0,)
        conn.commit()  # DuckDB has no SAVEPOINT, so transaction() must open a real transaction here
        with conn.transaction():
            conn.execute("INSERT INTO scratch VALUES (%s)", (5,))
        assert conn.execute("SELECT k FROM scratch").fetchall() == [(5,)]


def test_intercepted_join_matches_the_unforced_result(dsn: str, proxy: ProxyServer) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute("SET rlqopt.enabled = off")
        plain = conn.execute(JOIN3.format(50)).fetchall()
        before = proxy.metrics.snapshot()["rewritten"]
        conn.execute("SET rlqopt.enabled = on")
        assert conn.execute(JOIN3.format(50)).fetchall() == plain
        assert conn.execute(JOIN3.format("%s"), (50,)).fetchall() == plain
        assert proxy.metrics.snapshot()["rewritten"] == before + 2
        # The forced setting is global in DuckDB, so it must not outlive the statement.
        assert conn.execute("SELECT current_setting('disabled_optimizers')").fetchone() == ("",)


def test_cancel_interrupts_the_session(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        timer = threading.Timer(0.5, conn.cancel_safe)
        timer.start()
        start = time.perf_counter()
        with pytest.raises(psycopg.errors.QueryCanceled):
            conn.execute("SELECT sum(i) FROM range(1000000000000) t(i)")
        timer.join()
        assert time.perf_counter() - start < 2.0
        assert conn.execute("SELECT 6 * 7").fetchone() == (42,)
