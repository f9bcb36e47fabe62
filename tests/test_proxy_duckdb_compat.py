"""PostgreSQL-only statement forms on the embedded DuckDB backend: the translation rules, the savepoint emulation,
and SQL-level PREPARE/EXECUTE, each alone and then through the proxy."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import duckdb
import psycopg
import pytest

from rlqopt.server.proxy import ProxyConfig, ProxyServer, running_in_thread
from rlqopt.server.proxy.duckdb import pg_syntax as duck_pg_syntax
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from rlqopt.server.proxy.duckdb.errors import SQLFailure
from rlqopt.server.proxy.duckdb.savepoints import Command, Savepoints, parse

# -- the rules, one construct each ---------------------------------------------------------------


def test_drop_of_several_objects_is_one_drop_each() -> None:
    got = duck_pg_syntax.drop_each('DROP TABLE IF EXISTS a, s.b, "c, d" CASCADE;')
    assert got == (
        "DROP TABLE IF EXISTS a CASCADE",
        "DROP TABLE IF EXISTS s.b CASCADE",
        'DROP TABLE IF EXISTS "c, d" CASCADE',
    )
    assert duck_pg_syntax.drop_each("drop view v1, v2") == ("drop view v1", "drop view v2")
    assert duck_pg_syntax.drop_each("DROP TABLE a") is None  # one object: DuckDB takes it
    assert duck_pg_syntax.drop_each("DROP TABLE a b, c") is None  # not names: left for DuckDB to refuse
    assert duck_pg_syntax.drop_each("DROP FUNCTION f(int), g(int)") is None


def test_truncate_of_several_tables_is_one_truncate_each() -> None:
    assert duck_pg_syntax.truncate_each("truncate table a, b") == ("TRUNCATE TABLE a", "TRUNCATE TABLE b")
    assert duck_pg_syntax.truncate_each("TRUNCATE a, b CONTINUE IDENTITY RESTRICT") == (
        "TRUNCATE TABLE a",
        "TRUNCATE TABLE b",
    )
    assert duck_pg_syntax.truncate_each("TRUNCATE a") is None
    assert duck_pg_syntax.truncate_each("TRUNCATE a, b RESTART IDENTITY") is None  # cannot be honoured: refused


def test_storage_parameters_are_dropped() -> None:
    got = duck_pg_syntax.without_storage_parameters(
        "create table t(k int, f char(84)) with (fillfactor=100, autovacuum_enabled = false)"
    )
    assert got == ("create table t(k int, f char(84))",)
    assert duck_pg_syntax.without_storage_parameters("CREATE TABLE t (k int)") is None
    assert duck_pg_syntax.without_storage_parameters("CREATE TABLE t AS SELECT (1) WITH (x) AS y") is None


def test_copy_freeze_is_dropped() -> None:
    assert duck_pg_syntax.copy_without_freeze("copy t from stdin with (freeze on)") == ("copy t from stdin",)
    assert duck_pg_syntax.copy_without_freeze("COPY t FROM STDIN (FORMAT csv, FREEZE, HEADER)") == (
        "COPY t FROM STDIN (FORMAT csv, HEADER)",
    )
    assert duck_pg_syntax.copy_without_freeze("COPY (SELECT '(freeze)') TO STDOUT (FORMAT csv)") is None


def test_prepare_type_list_becomes_casts() -> None:
    got = duck_pg_syntax.prepare_with_types("PREPARE q (text, numeric(10, 2)) AS SELECT $1, '$2', $2, \"$1\", $3")
    # Only a parameter is cast: not one inside a string or a quoted name, nor one past the list.
    assert got == ("PREPARE q AS SELECT CAST($1 AS text), '$2', CAST($2 AS numeric(10, 2)), \"$1\", $3",)
    assert duck_pg_syntax.prepare_with_types("PREPARE q AS SELECT $1") is None


def test_split_cuts_only_at_top_level_semicolons() -> None:
    text = "SELECT ';'; SELECT $$a;b$$; SELECT \"x;y\" FROM t; -- c;d\nSELECT (1);"
    assert duck_pg_syntax.split(text) == ["SELECT ';'", "SELECT $$a;b$$", 'SELECT "x;y" FROM t', "-- c;d\nSELECT (1)"]


# -- savepoints, the model ----------------------------------------------------------------------------


def test_savepoint_commands_parse_with_postgres_name_folding() -> None:
    assert parse('SAVEPOINT "_pg3_1"') == Command("SAVEPOINT", "_pg3_1")
    assert parse("release savepoint A") == Command("RELEASE", "a")
    assert parse("ROLLBACK TO SAVEPOINT a;") == Command("ROLLBACK", "a")
    assert parse("rollback work to b") == Command("ROLLBACK", "b")
    assert parse("ROLLBACK") is None and parse("SELECT 'SAVEPOINT a'") is None


def test_savepoint_model() -> None:
    points = Savepoints()
    with pytest.raises(SQLFailure) as outside:
        points.apply(Command("SAVEPOINT", "a"), in_block=False, executed=0)
    assert outside.value.code == "25P01"
    points.apply(Command("SAVEPOINT", "a"), in_block=True, executed=3)
    points.apply(Command("SAVEPOINT", "b"), in_block=True, executed=3)
    points.apply(Command("ROLLBACK", "a"), in_block=True, executed=3)  # nothing ran since: a no-op, `a` stays
    assert points.stack == [("a", 3)]
    with pytest.raises(SQLFailure) as undo:
        points.apply(Command("ROLLBACK", "a"), in_block=True, executed=4)
    assert undo.value.code == "0A000"
    points.apply(Command("RELEASE", "a"), in_block=True, executed=4)
    with pytest.raises(SQLFailure) as gone:
        points.apply(Command("RELEASE", "a"), in_block=True, executed=4)
    assert gone.value.code == "3B001" and points.stack == []


# -- through the proxy -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dsn(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    path: Path = tmp_path_factory.mktemp("duck") / "compat.duckdb"
    duckdb.connect(str(path)).execute("CREATE TABLE t (k INTEGER)").close()
    config = ProxyConfig(backend="duckdb", duckdb_path=path, listen_port=0, guard=False, duck_auth=DuckAuth(trust=True))
    with running_in_thread(ProxyServer(config)) as server:
        yield f"host=127.0.0.1 port={server.port} user=demo dbname=compat"


def test_savepoints_through_the_proxy(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as idle, pytest.raises(psycopg.errors.NoActiveSqlTransaction):
        idle.execute("SAVEPOINT a")  # outside a transaction block, as PostgreSQL refuses it
    with psycopg.connect(dsn) as conn:
        with conn.transaction(), conn.transaction():  # the inner one is SAVEPOINT/RELEASE "_pg3_1"
            conn.execute("INSERT INTO t VALUES (1)")
        assert conn.execute("SELECT count(*) FROM t").fetchone() == (1,)
        conn.commit()
        conn.execute("SAVEPOINT s")
        conn.execute("ROLLBACK TO SAVEPOINT s")  # nothing ran since it: accepted
        conn.execute("INSERT INTO t VALUES (2)")
        with pytest.raises(psycopg.errors.FeatureNotSupported):
            conn.execute("ROLLBACK TO SAVEPOINT s")  # the insert cannot be undone: refused, the transaction aborted
        with pytest.raises(psycopg.errors.InFailedSqlTransaction):
            conn.execute("SELECT 1")
        assert conn.execute("COMMIT").statusmessage == "ROLLBACK"  # as PostgreSQL ends a failed transaction
        assert conn.execute("SELECT count(*) FROM t").fetchone() == (1,)


def test_savepoints_among_other_statements_in_one_query(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute("BEGIN; SAVEPOINT a; ROLLBACK TO a; INSERT INTO t VALUES (9); RELEASE a; COMMIT")
        assert conn.execute("SELECT count(*) FROM t WHERE k = 9").fetchone() == (1,)
        with pytest.raises(psycopg.errors.NoActiveSqlTransaction):  # an implicit transaction is no block
            conn.execute("SELECT 1; SAVEPOINT a")


def test_translated_statements_through_the_proxy(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute("CREATE TABLE a (k INTEGER) WITH (fillfactor = 90)")
        conn.execute("CREATE TABLE b (k INTEGER)")
        conn.execute("INSERT INTO a VALUES (1)")
        with pytest.raises(psycopg.errors.UndefinedTable):
            conn.execute("DROP TABLE a, no_such, b")  # one transaction: the failure leaves `a` in place
        assert conn.execute("SELECT count(*) FROM a").fetchone() == (1,)
        with conn.cursor().copy("COPY b FROM STDIN WITH (FREEZE ON)") as copy:
            copy.write_row((7,))
        conn.execute("TRUNCATE a, b")
        assert conn.execute("SELECT (SELECT count(*) FROM a) + (SELECT count(*) FROM b)").fetchone() == (0,)
        conn.execute("DROP TABLE IF EXISTS a, b")
        assert conn.execute("SELECT count(*) FROM duckdb_tables() WHERE table_name IN ('a', 'b')").fetchone() == (0,)
        assert conn.execute("SELECT to_regtype('int4') = to_regtype('integer'), to_regtype('hstore')").fetchone() == (
            True,
            None,
        )


def test_sql_prepare_and_execute_through_the_proxy(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute("CREATE TABLE p (k INTEGER, d DATE)")
        conn.execute("PREPARE ins (integer, date) AS INSERT INTO p VALUES ($1, $2)")
        assert conn.execute("EXECUTE ins (3, '2020-01-02')").statusmessage == "INSERT 0 1"
        conn.execute("PREPARE sel (date) AS SELECT k, d FROM p WHERE d >= $1")
        cur = conn.execute("EXECUTE sel ('2020-01-01')")
        assert cur.statusmessage == "SELECT 1" and [c.name for c in cur.description or []] == ["k", "d"]
        assert [(k, d.isoformat()) for k, d in cur.fetchall()] == [(3, "2020-01-02")]
