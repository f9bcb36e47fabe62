"""DECLARE / FETCH / MOVE / CLOSE on the embedded DuckDB backend.

The cursor model is checked against PostgreSQL itself (the same generated sequences of
FETCH and MOVE on a SCROLL cursor give the same rows and counts), then through the proxy
with psycopg2's named cursors and psycopg 3's server-side cursors.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator
from decimal import Decimal

import duckdb
import psycopg
import psycopg2
import psycopg2.errors
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlqopt.server.proxy import ProxyConfig, ProxyServer, running_in_thread
from rlqopt.server.proxy.duckdb import cursors as duck_cursors
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from rlqopt.server.proxy.duckdb.errors import SQLFailure

_COUNT = st.integers(-4, 4).map(str)
COMMANDS = st.one_of(
    st.sampled_from(
        ["NEXT", "PRIOR", "FIRST", "LAST", "ALL", "FORWARD", "BACKWARD", "FORWARD ALL", "BACKWARD ALL", ""]
    ),
    st.builds(lambda w, n: f"{w} {n}", st.sampled_from(["ABSOLUTE", "RELATIVE", "FORWARD", "BACKWARD"]), _COUNT),
    _COUNT,
)


@pytest.fixture(scope="module")
def pg(pg_server_dsn: str) -> Iterator[psycopg.Connection[tuple[object, ...]]]:
    with psycopg.connect(pg_server_dsn) as conn:
        yield conn


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 6), st.lists(st.tuples(st.booleans(), COMMANDS), min_size=1, max_size=12))
def test_fetch_and_move_as_postgresql(
    pg: psycopg.Connection[tuple[object, ...]], rows: int, commands: list[tuple[bool, str]]
) -> None:
    declare = duck_cursors.parse("DECLARE c SCROLL CURSOR FOR SELECT x")
    assert isinstance(declare, duck_cursors.Declare)
    cursor = duck_cursors.Cursor(declare, [("x", "INTEGER")], [(i,) for i in range(1, rows + 1)], committed=False)
    with pg.transaction(force_rollback=True):
        pg.execute(f"DECLARE c SCROLL CURSOR FOR SELECT generate_series(1, {rows})")
        for move, words in commands:
            sql = f"{'MOVE' if move else 'FETCH'} {words} FROM c"
            command = duck_cursors.parse(sql)
            assert isinstance(command, duck_cursors.Fetch), sql
            got = cursor.fetch(command)
            cur = pg.execute(sql)
            assert (cur.rowcount if move else cur.fetchall()) == (len(got) if move else got), sql


def test_commands_as_clients_send_them() -> None:
    assert duck_cursors.parse('DECLARE "c 1" CURSOR WITHOUT HOLD FOR SELECT 1') == duck_cursors.Declare(
        "c 1", "SELECT 1", binary=False, scroll=True, hold=False
    )
    assert duck_cursors.parse("declare Cur binary no scroll cursor with hold for\n select $1;") == (
        duck_cursors.Declare("cur", "select $1", binary=True, scroll=False, hold=True)
    )
    assert duck_cursors.parse('FETCH FORWARD 2000 FROM "c 1"') == duck_cursors.Fetch("c 1", "forward", 2000, False)
    assert duck_cursors.parse("MOVE ABSOLUTE -1 IN c") == duck_cursors.Fetch("c", "absolute", -1, True)
    assert duck_cursors.parse("FETCH c") == duck_cursors.Fetch("c", "forward", 1, False)
    assert duck_cursors.parse('CLOSE "c 1"') == duck_cursors.Close("c 1")
    assert duck_cursors.parse("CLOSE ALL") == duck_cursors.Close(None)
    assert duck_cursors.parse("SELECT 1") is None and duck_cursors.parse("FETCH") is None


def test_no_scroll_refuses_backward_and_hold_rules() -> None:
    declare = duck_cursors.parse("DECLARE c NO SCROLL CURSOR FOR SELECT x")
    assert isinstance(declare, duck_cursors.Declare)
    cursor = duck_cursors.Cursor(declare, [("x", "INTEGER")], [(1,), (2,)], committed=False)
    assert cursor.fetch(duck_cursors.Fetch("c", "forward", 1, False)) == [(1,)]
    with pytest.raises(SQLFailure, match="only scan forward"):
        cursor.fetch(duck_cursors.Fetch("c", "backward", 1, False))
    cursors = duck_cursors.Cursors()
    with pytest.raises(SQLFailure, match="transaction blocks"):
        cursors.check(declare, in_block=False)
    held = duck_cursors.Declare("h", "SELECT 1", binary=False, scroll=True, hold=True)
    cursors.declare(held, [], [], in_block=True)
    cursors.declare(declare, [], [], in_block=True)
    cursors.transaction_ended(committed=True)
    assert list(cursors.open) == ["h"]  # WITHOUT HOLD goes at commit, WITH HOLD stays
    cursors.transaction_ended(committed=False)
    assert list(cursors.open) == ["h"]  # a committed WITH HOLD cursor outlives a later rollback
    with pytest.raises(SQLFailure, match="already exists"):
        cursors.declare(held, [], [], in_block=True)


@pytest.fixture(scope="module")
def dsn(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    path = tmp_path_factory.mktemp("duckcursor") / "served.duckdb"
    conn = duckdb.connect(str(path))
    conn.execute(
        "CREATE TABLE cust AS SELECT i::INTEGER AS c_id, (i / 7.0)::DECIMAL(10,2) AS c_bal, "
        "DATE '2020-01-01' + (i % 30)::INTEGER AS c_day FROM range(1, 101) t(i)"
    )
    conn.close()
    config = ProxyConfig(backend="duckdb", duckdb_path=path, listen_port=0, guard=False, duck_auth=DuckAuth(trust=True))
    with running_in_thread(ProxyServer(config)) as server:
        yield f"host=127.0.0.1 port={server.port} user=demo dbname=served"


def test_psycopg2_named_cursors(dsn: str) -> None:
    conn = psycopg2.connect(dsn)
    try:
        cur = conn.cursor("page")
        cur.itersize = 7
        cur.execute("SELECT c_id, c_day FROM cust WHERE c_id < %s ORDER BY c_id", (20,))
        assert cur.fetchone() == (1, dt.date(2020, 1, 2))
        assert [r[0] for r in cur.fetchmany(3)] == [2, 3, 4]
        assert [r[0] for r in cur] == list(range(5, 20))  # iterated in FETCH FORWARD 7 pages
        cur.close()
        scroll = conn.cursor("back", scrollable=True)
        scroll.execute("SELECT c_id FROM cust ORDER BY c_id")
        scroll.scroll(10, mode="absolute")
        assert scroll.fetchone() == (11,)
        scroll.scroll(-3)
        assert scroll.fetchone() == (9,)
        conn.commit()
        held = conn.cursor("held", withhold=True)
        held.execute("SELECT c_bal FROM cust WHERE c_id = %s", (7,))
        conn.commit()  # a WITH HOLD cursor outlives its transaction
        assert held.fetchall() == [(Decimal("1.00"),)]
        held.close()
        gone = conn.cursor("gone")
        gone.execute("SELECT 1")
        conn.rollback()  # ends the cursor with its transaction
        probe = conn.cursor()
        with pytest.raises(psycopg2.errors.InvalidCursorName):
            probe.execute('FETCH 1 FROM "gone"')
        conn.rollback()
    finally:
        conn.close()


def test_declare_outside_a_transaction_is_refused(dsn: str) -> None:
    conn = psycopg2.connect(dsn)
    conn.autocommit = True
    try:
        with pytest.raises(psycopg2.errors.NoActiveSqlTransaction):  # psycopg2 refuses a named one itself
            conn.cursor().execute("DECLARE outside CURSOR FOR SELECT 1")
        cur = conn.cursor()  # WITH HOLD needs no transaction
        cur.execute("DECLARE kept CURSOR WITH HOLD FOR SELECT c_id FROM cust ORDER BY c_id LIMIT 3")
        cur.execute("FETCH ALL FROM kept")
        assert cur.fetchall() == [(1,), (2,), (3,)]
        cur.execute("CLOSE kept")
        with pytest.raises(psycopg2.errors.InvalidCursorName):
            cur.execute("CLOSE kept")
    finally:
        conn.close()


@pytest.mark.parametrize("binary", [False, True])
def test_psycopg_server_side_cursors(dsn: str, binary: bool) -> None:
    with psycopg.connect(dsn) as conn:
        with conn.cursor(name="server", binary=binary) as cur:
            cur.execute("SELECT c_id, c_bal, c_day FROM cust WHERE c_id <= %s ORDER BY c_id", (12,))
            assert cur.description is not None and [d.name for d in cur.description] == ["c_id", "c_bal", "c_day"]
            assert cur.fetchone() == (1, Decimal("0.14"), dt.date(2020, 1, 2))
            assert [r[0] for r in cur.fetchmany(4)] == [2, 3, 4, 5]
            assert [r[0] for r in cur.fetchall()] == list(range(6, 13))
        with conn.cursor(name="scroller", scrollable=True) as cur:
            cur.execute("SELECT c_id FROM cust ORDER BY c_id")
            cur.scroll(50, mode="absolute")
            assert cur.fetchone() == (51,)
            cur.scroll(-11)
            assert cur.fetchone() == (41,)
        with conn.cursor(name="forward", scrollable=False) as cur:
            cur.execute("SELECT c_id FROM cust ORDER BY c_id")
            cur.fetchmany(5)
            with pytest.raises(psycopg.errors.ObjectNotInPrerequisiteState):
                cur.scroll(-2)
