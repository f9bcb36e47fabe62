"""The embedded DuckDB backend answers the catalog queries real clients send: psql's \\d commands, SQLAlchemy's
inspector, the settings drivers and GUI clients set and read at start-up.

Where the answer has the same shape on PostgreSQL, the same schema is built on both and the two are compared.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import duckdb
import psycopg
import pytest
import sqlalchemy as sa

from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.server.proxy import ProxyConfig, ProxyServer, running_in_thread
from rlqopt.server.proxy.duckdb import catalog as duck_catalog
from rlqopt.server.proxy.duckdb.auth import DuckAuth

PSQL = Path("/usr/lib/postgresql/15/bin/psql")

# One schema both engines take as written: keys, a foreign key, a unique constraint, an index, a view, defaults.
SCHEMA = """
CREATE TABLE region (r_id INTEGER PRIMARY KEY, r_name TEXT NOT NULL UNIQUE);
CREATE TABLE nation (n_id INTEGER PRIMARY KEY, n_region INTEGER NOT NULL REFERENCES region (r_id),
                     n_name TEXT, n_bal NUMERIC(10,2) DEFAULT 0);
CREATE TABLE pair (a INTEGER, b INTEGER, note TEXT, PRIMARY KEY (a, b));
CREATE INDEX nation_name ON nation (n_name);
CREATE VIEW region_names AS SELECT r_name FROM region;
"""


@pytest.fixture(scope="module")
def proxy(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ProxyServer]:
    path = tmp_path_factory.mktemp("duckcat") / "served.duckdb"
    with duckdb.connect(str(path)) as conn:
        conn.execute(SCHEMA)
    config = ProxyConfig(backend="duckdb", duckdb_path=path, listen_port=0, duck_auth=DuckAuth(trust=True))
    with running_in_thread(ProxyServer(config)) as server:
        yield server


@pytest.fixture
def dsn(proxy: ProxyServer) -> str:
    return f"host=127.0.0.1 port={proxy.port} user=demo dbname=shop"


def _psql(dsn: str, *commands: str) -> str:
    if not PSQL.exists():
        pytest.fail(f"psql not found at {PSQL}")
    args = [str(PSQL), "-X", "-v", "ON_ERROR_STOP=1", "-d", dsn]
    for command in commands:
        args += ["-c", command]
    run = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert "ERROR" not in run.stderr, run.stderr
    return run.stdout


def test_psql_lists_databases_tables_indexes_views_schemas_functions(dsn: str) -> None:
    out = _psql(dsn, r"\l", r"\dt", r"\di", r"\dv", r"\dn", r"\df")
    databases, rest = out.split("List of relations", 1)
    assert " shop | demo  | UTF8 " in databases  # the database the client named, owned by its user
    tables, indexes, views = rest.split("List of relations")
    assert [line.split("|")[1].strip() for line in tables.splitlines() if "| table |" in line] == [
        "nation", "pair", "region",
    ]  # fmt: skip
    index_rows = {line.split("|")[1].strip(): line.split("|")[4].strip() for line in indexes.splitlines()
                  if "| index |" in line}  # fmt: skip
    assert index_rows == {
        "nation_name": "nation", "nation_pkey": "nation", "pair_pkey": "pair", "region_pkey": "region",
        "region_r_name_key": "region",
    }  # fmt: skip
    assert "region_names | view" in views
    assert " main | demo" in views.split("List of schemas")[1]
    assert "(0 rows)" in out.split("List of functions")[1]  # the emulation's own functions are not the user's


def test_psql_describes_a_table_as_postgresql_does(dsn: str) -> None:
    out = _psql(dsn, r"\d nation", r"\d region")
    assert 'Table "main.nation"' in out
    assert " n_id     | integer       |           | not null | " in out
    assert " n_bal    | numeric(10,2) |           |          | 0" in out
    assert '"nation_pkey" PRIMARY KEY, btree (n_id)' in out
    assert '"nation_name" btree (n_name)' in out
    assert '"nation_n_region_fkey" FOREIGN KEY (n_region) REFERENCES region(r_id)' in out
    assert '"region_r_name_key" UNIQUE CONSTRAINT, btree (r_name)' in out
    assert 'TABLE "nation" CONSTRAINT "nation_n_region_fkey" FOREIGN KEY (n_region) REFERENCES region(r_id)' in out


def _inspected(url: sa.engine.URL) -> dict[str, Any]:
    engine = sa.create_engine(url)
    try:
        inspector = sa.inspect(engine)
        tables = sorted(inspector.get_table_names())
        shape: dict[str, Any] = {"tables": tables, "views": sorted(inspector.get_view_names())}
        for table in tables:
            shape[table] = {
                "columns": [
                    (c["name"], str(c["type"]), c["nullable"], c["default"]) for c in inspector.get_columns(table)
                ],
                "pk": inspector.get_pk_constraint(table),
                "fk": inspector.get_foreign_keys(table),
                "indexes": inspector.get_indexes(table),
                "unique": inspector.get_unique_constraints(table),
            }
        return shape
    finally:
        engine.dispose()


def test_sqlalchemy_inspects_the_same_schema_as_on_postgresql(proxy: ProxyServer, pg_server_dsn: str) -> None:
    with scratch_database(pg_server_dsn, "duckcat") as pg_dsn:  # its own database: other tests use these names
        with psycopg.connect(pg_dsn, autocommit=True) as conn:
            conn.execute(SCHEMA)
        pg = {k: str(v) for k, v in psycopg.conninfo.conninfo_to_dict(pg_dsn).items() if v is not None}
        on_pg = _inspected(
            sa.engine.URL.create(
                "postgresql+psycopg2", username=pg.get("user", "postgres"), password=pg.get("password"),
                host=pg.get("host", "127.0.0.1"), port=int(pg.get("port", 5432)), database=pg["dbname"],
            )
        )  # fmt: skip
    on_duck = _inspected(sa.engine.URL.create("postgresql+psycopg2", username="demo", host="127.0.0.1",
                                              port=proxy.port, database="shop"))  # fmt: skip
    assert on_duck["tables"] == ["nation", "pair", "region"]
    assert on_duck == on_pg


def test_start_up_queries_and_settings(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True, application_name="probe") as conn:
        version = conn.execute("SELECT pg_catalog.version()").fetchone()
        assert version is not None and version[0].startswith("PostgreSQL 15.0 ")
        assert conn.info.parameter_status("server_version") == "15.0 (rlqopt embedded DuckDB)"
        assert conn.execute("SELECT current_database(), current_user").fetchone() == ("shop", "demo")
        assert conn.execute("SHOW server_version_num").fetchone() == ("150000",)
        assert conn.execute("SHOW application_name").fetchone() == ("probe",)  # from the start-up packet
        conn.execute("SET extra_float_digits = 3")
        conn.execute("SET application_name TO 'it''s me'")
        conn.execute("SET DateStyle = ISO, MDY")
        conn.execute("SET client_encoding = 'UTF8'")
        row = conn.execute(
            "SELECT current_setting('extra_float_digits'), current_setting('application_name'), "
            "current_setting('DateStyle'), current_setting('threads') IS NOT NULL"
        ).fetchone()
        assert row == ("3", "it's me", "ISO, MDY", True)  # DuckDB's own settings still answer
        conn.execute("RESET extra_float_digits")
        assert conn.execute("SHOW extra_float_digits").fetchone() == ("1",)
        with pytest.raises(psycopg.errors.FeatureNotSupported):
            conn.execute("SET DateStyle = German")  # values are printed in ISO only: refused, not pretended
        with pytest.raises(psycopg.errors.FeatureNotSupported):
            conn.execute("SET client_encoding = 'LATIN1'")
        with pytest.raises(psycopg.errors.CantChangeRuntimeParam):
            conn.execute("SET server_version = '16'")
        conn.execute("SET search_path = public, main")  # PostgreSQL's own names are dropped, as missing ones are
        assert conn.execute("SELECT count(*) FROM nation").fetchone() == (0,)
        conn.execute("SET statement_timeout = '5s'")
        assert conn.execute("SHOW statement_timeout").fetchone() == ("5s",)


def test_each_session_sees_its_own_database_name(proxy: ProxyServer) -> None:
    with (
        psycopg.connect(f"host=127.0.0.1 port={proxy.port} user=ann dbname=one", autocommit=True) as one,
        psycopg.connect(f"host=127.0.0.1 port={proxy.port} user=bob", autocommit=True) as other,
    ):
        assert one.execute("SELECT current_database(), current_user").fetchone() == ("one", "ann")
        assert other.execute("SELECT current_database(), session_user").fetchone() == ("bob", "bob")
        assert one.execute("SELECT datname FROM pg_catalog.pg_database").fetchall() == [("one",)]


@pytest.mark.parametrize(
    ("sql", "expected"),
    [
        ("SELECT 1", None),  # nothing of the catalog: untouched, no parse
        ("SELECT c.relname FROM pg_catalog.pg_class c WHERE c.relname OPERATOR(pg_catalog.~) '^(x)$' COLLATE "
         "pg_catalog.default", "FROM rlqopt_catalog.main.pg_class AS c WHERE REGEXP_MATCHES(c.relname, '^(x)$')"),
        ("SELECT conrelid::pg_catalog.regclass AS t FROM pg_catalog.pg_constraint WHERE conrelid = '5'::regclass",
         "__RLQOPT_RELNAME(conrelid) AS t FROM rlqopt_catalog.main.pg_constraint WHERE conrelid = "
         "RLQOPT_CATALOG.MAIN.__RLQOPT_RELATION_OID('5')"),
        ("SELECT pg_catalog.version()", 'RLQOPT_CATALOG.MAIN.VERSION() AS "version"'),
    ],
)  # fmt: skip
def test_rewrite(sql: str, expected: str | None) -> None:
    rewritten = duck_catalog.rewrite(sql)
    if expected is None:
        assert rewritten is None
    else:
        assert rewritten is not None and expected in rewritten
        assert duck_catalog.rewrite(rewritten) is None  # a rewritten text is final


def test_the_catalog_is_never_written_to_the_database_file(proxy: ProxyServer, dsn: str) -> None:
    _psql(dsn, r"\d nation")
    rows = proxy_rows(dsn, "SELECT database_name, count(*) FROM duckdb_functions() WHERE NOT internal GROUP BY 1")
    assert "served" not in {r[0] for r in rows}  # every emulated macro lives in the attached in-memory catalog


def proxy_rows(dsn: str, sql: str) -> list[tuple[Any, ...]]:
    with psycopg.connect(dsn, autocommit=True) as conn:
        return conn.execute(sql).fetchall()


@pytest.mark.parametrize("simple", [True, False], ids=["simple", "extended"])
def test_clients_cannot_write_to_the_catalog_database(dsn: str, simple: bool) -> None:
    refused = [
        "CREATE TABLE rlqopt_catalog.main.mine (a INTEGER)",
        "CREATE TABLE rlqopt_catalog.mine (a INTEGER)",
        "INSERT INTO rlqopt_catalog.main.pg_class DEFAULT VALUES",
        "DROP VIEW rlqopt_catalog.main.pg_class",
        'ALTER VIEW "RLQOPT_CATALOG".main.pg_type RENAME TO mine',
        "CREATE OR REPLACE MACRO rlqopt_catalog.main.version() AS 'mine'",
        "EXPLAIN ANALYZE CREATE TABLE rlqopt_catalog.main.mine AS SELECT 1",
        "SET search_path = 'rlqopt_catalog.main'",  # an unqualified CREATE would land there
        "SET schema = 'rlqopt_catalog.main'",
        "USE rlqopt_catalog",
        "ATTACH OR REPLACE ':memory:' AS rlqopt_catalog",
        "DETACH rlqopt_catalog",
    ]
    with psycopg.connect(dsn, autocommit=True) as conn:  # psycopg: simple Query without parameters, else prepared
        for sql in refused + (["SELECT 1; DROP VIEW rlqopt_catalog.main.pg_namespace"] if simple else []):
            with pytest.raises(psycopg.errors.InsufficientPrivilege, match="permission denied for database rlqopt_cat"):
                conn.execute(sql, prepare=not simple)
        for target in ("pg_class", "pg_catalog.pg_namespace"):  # PostgreSQL's names: DuckDB's own views refuse it
            with pytest.raises(psycopg.errors.UndefinedTable):
                conn.execute(f"DROP VIEW {target}", prepare=not simple)
        # Reads of it are the client's, a write that reads it too; every view is still there.
        conn.execute("CREATE TEMP TABLE seen AS SELECT current_user AS who, (SELECT count(*) FROM pg_class) AS n",
                     prepare=not simple)  # fmt: skip
        assert conn.execute("SELECT who, n > 0 FROM seen").fetchone() == ("demo", True)
        conn.execute("DROP TABLE seen")
        listed = conn.execute("SELECT count(*) FROM rlqopt_catalog.main.pg_class WHERE relname = 'nation'").fetchone()
        assert listed == (1,)
    assert "nation" in _psql(dsn, r"\dt")  # another session's catalog is whole


@pytest.mark.parametrize(
    "sql",
    [
        "SET schema = concat('rlqopt', '_catalog.main')",  # spells the catalog without naming it
        "SET search_path = 'rlqopt_' || 'catalog'",
        "SET SESSION schema = getvariable('target')",
    ],
)
def test_a_computed_schema_is_refused(dsn: str, sql: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute("SET VARIABLE target = 'rlqopt_' || 'catalog.main'")
        with pytest.raises(psycopg.errors.InsufficientPrivilege, match="take names, not expressions"):
            conn.execute(sql)
        assert conn.execute("SELECT current_database() <> 'rlqopt_catalog'").fetchone() == (True,)
        conn.execute("SET schema = 'main'")  # names are still taken
        conn.execute("BEGIN")
        with pytest.raises(psycopg.errors.InsufficientPrivilege):  # a cursor's query is checked too
            conn.execute("DECLARE c CURSOR FOR EXPLAIN ANALYZE CREATE TABLE rlqopt_catalog.main.x AS SELECT 1")
        conn.execute("ROLLBACK")
        assert conn.execute("SELECT count(*) FROM rlqopt_catalog.main.pg_class WHERE relname = 'x'").fetchone() == (0,)


def test_the_user_keywords_are_the_sessions_user(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        cur = conn.execute("SELECT current_user, session_user, user, current_role, "
                           "pg_catalog.current_user(), pg_catalog.session_user()")  # fmt: skip
        assert cur.fetchone() == ("demo",) * 6  # DuckDB's own user and current_role say "duckdb"
        assert cur.description is not None
        assert [d.name for d in cur.description] == [
            "current_user", "session_user", "user", "current_role", "current_user", "session_user",
        ]  # fmt: skip
        assert conn.execute("SELECT 1 WHERE user = 'demo' AND current_role = current_user").fetchone() == (1,)
        with pytest.raises(psycopg.errors.UndefinedTable):  # PostgreSQL: missing FROM-clause entry for "pg_catalog"
            conn.execute("SELECT pg_catalog.current_user")
