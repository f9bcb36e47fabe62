"""Every connector call runs under a statement timeout: it raises QueryTimeout, the statement is gone, and the
connector stays usable.

PostgreSQL sleeps with pg_sleep; DuckDB counts a cross join far too large to finish. Limits are short so the
tests are quick; nothing asserts on how long anything took.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator

import pytest

from rlqopt.connectors import Connector, QueryError, QueryTimeout, Settings, connect
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector

SLOW_DUCK = "SELECT count(*) FROM range(100000000) a(i), range(100000) b(j) WHERE i * j = 7"
LIMIT_S = 0.3


@pytest.fixture(scope="module")
def pg_dsn_timeouts(pg_server_dsn: str) -> Iterator[str]:
    with scratch_database(pg_server_dsn, "timeouts") as dsn:
        yield dsn


def _active(observer: PostgresConnector, marker: str) -> int:
    """Statements other than the observer's own that are running with `marker` in their text."""
    return int(
        observer.fetch(
            "SELECT count(*) FROM pg_stat_activity WHERE state = 'active' AND pid <> pg_backend_pid() "
            "AND query LIKE %s",
            [f"%{marker}%"],
        ).rows[0][0]
    )


KINDS = ("fetch", "fetch_df", "execute", "execute_atomic", "run_with_join_order")


def _call(conn: Connector, kind: str, slow: str) -> None:
    """Run `slow` through one kind of connector call, none of which is given a limit of its own."""
    if kind == "execute_atomic":
        conn.execute_atomic([slow])
    else:
        getattr(conn, kind)(slow)


def test_postgres_calls_time_out_and_the_server_query_is_gone(pg_dsn_timeouts: str) -> None:
    with (
        PostgresConnector(pg_dsn_timeouts, max_size=2, statement_timeout_s=LIMIT_S) as conn,
        PostgresConnector(pg_dsn_timeouts, max_size=1) as observer,
    ):
        for kind in KINDS:
            marker = uuid.uuid4().hex
            with pytest.raises(QueryTimeout) as info:
                _call(conn, kind, f"SELECT pg_sleep(30) /* {marker} */")
            assert info.value.timeout_s == LIMIT_S, kind
            assert _active(observer, marker) == 0, kind  # cancelled on the server, not only abandoned
            assert conn.fetch("SELECT 1 AS one").rows == [(1,)], kind
        with pytest.raises(QueryTimeout):  # a call's own limit overrides the connector's
            observer.run_timed("SELECT pg_sleep(30)", timeout_s=LIMIT_S)
        assert observer.run_timed("SELECT pg_sleep(0.01)", timeout_s=30).rows == 1


def test_the_activity_check_sees_a_running_statement(pg_dsn_timeouts: str) -> None:
    """The control for the check above: while a statement runs, pg_stat_activity shows it.

    Cancelled by hand long before its limit, the statement fails as a `QueryError`, not a timeout.
    """
    marker = uuid.uuid4().hex
    raised: list[Exception] = []

    def sleep() -> None:
        try:
            conn.fetch(f"SELECT pg_sleep(30) /* {marker} */")
        except Exception as exc:
            raised.append(exc)

    with (
        PostgresConnector(pg_dsn_timeouts, max_size=1) as conn,
        PostgresConnector(pg_dsn_timeouts, max_size=1) as observer,
    ):
        runner = threading.Thread(target=sleep, daemon=True)
        runner.start()
        seen = False
        for _ in range(200):  # polls until the statement shows; the bound only stops a broken check
            seen = _active(observer, marker) == 1
            if seen:
                break
            time.sleep(0.05)
        observer.fetch(
            "SELECT pg_cancel_backend(pid) FROM pg_stat_activity WHERE pid <> pg_backend_pid() AND query LIKE %s",
            [f"%{marker}%"],
        )
        runner.join()
        assert conn.fetch("SELECT 1 AS one").rows == [(1,)]
    assert seen
    assert [type(e) for e in raised] == [QueryError]


def test_duckdb_calls_time_out_and_leave_the_connection_usable() -> None:
    with DuckDBConnector(":memory:", statement_timeout_s=LIMIT_S) as duck:
        duck.execute("CREATE TABLE t AS SELECT 1 AS x")
        for kind in KINDS:
            with pytest.raises(QueryTimeout) as info:
                _call(duck, kind, SLOW_DUCK)
            assert info.value.timeout_s == LIMIT_S, kind
            assert duck.fetch("SELECT x FROM t").rows == [(1,)], kind
        with DuckDBConnector(":memory:") as patient, pytest.raises(QueryTimeout):
            patient.run_timed(SLOW_DUCK, timeout_s=LIMIT_S)  # a call's own limit overrides the connector's


def test_the_limit_comes_from_the_settings(pg_dsn_timeouts: str) -> None:
    duck = connect(Settings(backend="duckdb", duckdb_path=":memory:", statement_timeout_s=7))  # type: ignore[arg-type]
    pg = connect(Settings(backend="postgres", pg_dsn=pg_dsn_timeouts, statement_timeout_s=7))
    try:
        assert isinstance(duck, DuckDBConnector) and duck.statement_timeout_s == 7
        assert pg.fetch("SELECT current_setting('statement_timeout')").rows == [("7s",)]
    finally:
        duck.close()
        pg.close()
