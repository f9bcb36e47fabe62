"""Statistics without scans: close to the counted truth, refreshed when a table changes, and never a scan.

"Never a scan" is measured by the engines themselves: PostgreSQL's per-table scan counters
(pg_stat_user_tables, flushed on demand), and DuckDB's profiler (every statement a call sent,
taken from DuckDB's query log and run again under EXPLAIN ANALYZE, reports the rows it scanned).
Each measurement is checked against a positive control that does scan, so it can fail.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import sqlglot
from sqlglot import exp

from rlqopt.connectors import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.api import default_estimator, plan_query
from rlqopt.optimizer.cardinality import StatisticsEstimator, TextbookEstimator
from rlqopt.optimizer.catalog import Catalog
from rlqopt.optimizer.extract import extract

PG_ROWS, DUCK_ROWS = 200_000, 3_000_000
# A key, a 1000-value modulus, 77 values with 10% NULLs, 5000 strings; a child table joining on `k`.
FACTS = (
    "CREATE TABLE facts AS SELECT i AS id, i % 1000 AS k, CASE WHEN i % 10 = 0 THEN NULL ELSE i % 77 END AS n, "
    "'v' || (i % 5000) AS s FROM {series}"
)
SERIES = {"postgres": "generate_series(1, {n}) AS g(i)", "duckdb": "range(1, {n} + 1) AS g(i)"}


def _load(conn: Connector, rows: int) -> None:
    series = SERIES[conn.dialect].format(n=rows)
    conn.execute(FACTS.format(series=series))
    conn.execute("CREATE TABLE dims AS SELECT i AS k, i % 10 AS grp FROM " + SERIES[conn.dialect].format(n=1000))
    conn.execute("CREATE TABLE tags AS SELECT i AS id, i % 1000 AS k FROM " + SERIES[conn.dialect].format(n=5000))
    if conn.dialect == "postgres":
        conn.execute("ALTER TABLE facts ADD PRIMARY KEY (id)")
        conn.execute("ANALYZE")


@pytest.fixture(scope="module")
def pg_facts(pg_server_dsn: str) -> Iterator[PostgresConnector]:
    """One backend only, so `pg_stat_force_next_flush` flushes the backend that ran the statements."""
    with scratch_database(pg_server_dsn, "stats") as dsn, PostgresConnector(dsn, max_size=1) as pg:
        _load(pg, PG_ROWS)
        yield pg


@pytest.fixture(scope="module")
def duck_facts() -> Iterator[DuckDBConnector]:
    with DuckDBConnector(":memory:") as duck:
        _load(duck, DUCK_ROWS)
        yield duck


@pytest.fixture(params=["postgres", "duckdb"])
def facts(request: pytest.FixtureRequest) -> Connector:
    conn: Connector = request.getfixturevalue("pg_facts" if request.param == "postgres" else "duck_facts")
    return conn


def test_stats_match_the_counted_truth(facts: Connector) -> None:
    est, exact = facts.stats("facts"), facts.exact_stats("facts")
    assert est.rows == pytest.approx(exact.rows, rel=0.02)
    for name, truth in exact.columns.items():
        got = est.columns[name]
        assert got.ndv == pytest.approx(truth.ndv, rel=0.35), name
        assert got.null_frac == pytest.approx(truth.null_frac, abs=0.02), name
    assert exact.columns["n"].null_frac == pytest.approx(0.1)
    small = facts.stats("dims")  # a table smaller than a sample is counted exactly (DuckDB) or fully (ANALYZE)
    assert (small.rows, small.columns["grp"].ndv, small.columns["k"].ndv) == (1000, 10, 1000)


def _pg_scans(pg: PostgresConnector, table: str) -> tuple[int, int]:
    """seq_scan and seq_tup_read of `table`, after flushing the (single) pooled backend's pending counters."""
    pg.fetch("SELECT pg_stat_force_next_flush()")
    pg.fetch("SELECT 1")  # the flush happens as this transaction ends
    rows = pg.fetch("SELECT seq_scan, seq_tup_read FROM pg_stat_user_tables WHERE relname = %s", [table]).rows
    return int(rows[0][0]), int(rows[0][1])


def test_postgres_stats_and_planning_do_not_scan(pg_facts: PostgresConnector) -> None:
    before = _pg_scans(pg_facts, "facts")
    pg_facts.stats("facts")
    sql = "SELECT count(*) FROM facts f, dims d, tags t WHERE f.k = d.k AND t.k = d.k AND f.n < 5 AND d.grp = 3"
    rw = plan_query(sql, dialect="postgres", connector=pg_facts, estimator=StatisticsEstimator(pg_facts))
    assert rw.changed, rw.reason
    assert _pg_scans(pg_facts, "facts") == before
    pg_facts.exact_stats("facts")  # the control: counting does scan, and the counters show it
    after = _pg_scans(pg_facts, "facts")
    assert after[0] > before[0] and after[1] >= before[1] + PG_ROWS


def _sent(duck: DuckDBConnector, call: Callable[[], Any]) -> list[str]:
    """The statements `call` sent, from DuckDB's query log."""
    duck.execute("CALL enable_logging('QueryLog')")
    duck.execute("CALL truncate_duckdb_logs()")
    call()
    sent = [r[0] for r in duck.fetch("SELECT message FROM duckdb_logs() WHERE type = 'QueryLog'").rows]
    duck.execute("CALL disable_logging()")
    return sent


def _rows_scanned(duck: DuckDBConnector, call: Callable[[], Any], table: str) -> int:
    """Rows of `table` scanned by the statements `call` sent, each run again under EXPLAIN ANALYZE.

    Statements with bound parameters are catalog lookups (duckdb_tables() and the like), which read no table.
    """
    total = 0
    for statement in _sent(duck, call):
        if "?" in statement:
            assert "duckdb_" in statement, statement
            continue
        profile = json.loads(duck.fetch("EXPLAIN (ANALYZE, FORMAT JSON) " + statement).rows[0][1])
        nodes = list(profile["operator"])
        while nodes:
            node = nodes.pop()
            if str(node["extra_info"].get("Table", "")).split(".")[-1] == table:
                total += int(node["rows_scanned"])
            nodes += node.get("children", [])
    return total


def test_duckdb_stats_and_planning_do_not_scan(duck_facts: DuckDBConnector) -> None:
    assert _rows_scanned(duck_facts, lambda: duck_facts.stats("facts"), "facts") < 0.05 * DUCK_ROWS
    sql = "SELECT count(*) FROM facts f, dims d, tags t WHERE f.k = d.k AND t.k = d.k AND f.n < 5 AND d.grp = 3"
    est = StatisticsEstimator(duck_facts)
    est.catalog.warm(["facts", "dims", "tags"]).join()
    plan = lambda: plan_query(sql, dialect="duckdb", connector=duck_facts, estimator=est)  # noqa: E731
    assert _rows_scanned(duck_facts, plan, "facts") == 0  # the predicates are counted on the samples only
    assert _rows_scanned(duck_facts, lambda: duck_facts.exact_stats("facts"), "facts") >= DUCK_ROWS  # the control


def test_serving_estimates_filtered_rows_close_to_the_counts(facts: Connector) -> None:
    sql = "SELECT 1 FROM facts f, dims d WHERE f.k = d.k AND f.n < 20 AND f.s LIKE 'v1%' AND d.grp IN (1, 2)"
    tree = sqlglot.parse_one(sql, read=facts.dialect)
    assert isinstance(tree, exp.Select)
    exact, est = TextbookEstimator(facts), default_estimator(facts)
    assert isinstance(est, StatisticsEstimator)
    graph = extract(tree, est.catalog.columns).graph
    for i in range(graph.n):
        assert est.filtered_rows(graph, i) == pytest.approx(exact.filtered_rows(graph, i), rel=0.5)


def _analyze(conn: Connector, table: str) -> None:
    if conn.dialect == "postgres":
        conn.execute(f"ANALYZE {table}")


def test_a_changed_table_is_noticed_and_refreshed(facts: Connector) -> None:
    facts.execute("DROP TABLE IF EXISTS churn")
    facts.execute("CREATE TABLE churn AS SELECT * FROM tags")
    _analyze(facts, "churn")
    eager, lazy = Catalog(facts, refresh_s=0), Catalog(facts, refresh_s=3600)
    first, lazy_first = eager.stats("churn"), lazy.stats("churn")
    assert eager.stats("churn") is first  # unchanged: the version matched, nothing was read again
    facts.execute("INSERT INTO churn SELECT id + 5000, k + 1000 FROM tags")
    _analyze(facts, "churn")
    assert lazy.stats("churn") is lazy_first  # within its interval a catalog asks nothing
    fresh = eager.stats("churn")
    assert fresh.version != first.version
    assert (first.rows, fresh.rows) == (5000, pytest.approx(10000, rel=0.02))
    assert first.columns["k"].ndv == 1000
    assert fresh.columns["k"].ndv == pytest.approx(2000, rel=0.35)
    if first.sample is not None and fresh.sample is not None:  # DuckDB's sample was taken again
        assert fresh.sample.rows > first.sample.rows
    facts.execute("DROP TABLE churn")


def test_an_unknown_table_is_found_once_created(facts: Connector) -> None:
    catalog = Catalog(facts, refresh_s=0)
    facts.execute("DROP TABLE IF EXISTS later")
    assert catalog.columns("later") is None
    facts.execute("CREATE TABLE later (x integer)")
    assert catalog.columns("later") == ["x"]
    facts.execute("DROP TABLE later")


def test_warm_reads_every_table_in_the_background(duck_facts: DuckDBConnector) -> None:
    catalog = Catalog(duck_facts, refresh_s=3600)
    tables = duck_facts.tables()
    catalog.warm().join()
    assert _sent(duck_facts, lambda: [(catalog.columns(t), catalog.stats(t)) for t in tables]) == []
    cold = Catalog(duck_facts, refresh_s=3600)  # the control: without warm-up, the same asks do send statements
    assert _sent(duck_facts, lambda: [(cold.columns(t), cold.stats(t)) for t in tables])
