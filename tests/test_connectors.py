"""Every Connector method, on both real engines."""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rlqopt.connectors import (
    ConfigError,
    Connector,
    QueryError,
    QueryTimeout,
    Settings,
    UnknownTableError,
    connect,
    quote_ident,
    quote_literal,
)
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.plan_tree import canonical, is_bushy
from rlqopt.connectors.postgres import PostgresConnector


@pytest.fixture(params=["postgres", "duckdb"])
def conn(request: pytest.FixtureRequest) -> Iterator[Connector]:
    """A connector per engine with a fresh `items` table."""
    c: Connector = request.getfixturevalue("pg" if request.param == "postgres" else "duck")
    c.execute("DROP TABLE IF EXISTS items")
    c.execute("CREATE TABLE items (id integer PRIMARY KEY, name text, price double precision)")
    yield c
    c.execute("DROP TABLE IF EXISTS items")


ROWS = [(1, "apple", 1.5), (2, "pear", None), (3, "o'range", 2.0)]


def test_execute_fetch_and_params(conn: Connector) -> None:
    conn.copy_in("items", ["id", "name", "price"], ROWS)
    result = conn.fetch("SELECT id, name FROM items WHERE price > %s ORDER BY id", [1.0])
    assert result.columns == ["id", "name"]
    assert result.rows == [(1, "apple"), (3, "o'range")]
    df = conn.fetch_df("SELECT * FROM items ORDER BY id")
    assert list(df.columns) == ["id", "name", "price"]
    assert df["name"].tolist() == ["apple", "pear", "o'range"]
    assert pd.isna(df["price"][1])


def test_execute_atomic_is_all_or_nothing(conn: Connector) -> None:
    conn.execute_atomic(["INSERT INTO items VALUES (1, 'a', 1.0)", "UPDATE items SET price = 2.0 WHERE id = 1"])
    assert conn.fetch("SELECT price FROM items").rows == [(2.0,)]
    with pytest.raises(QueryError):
        conn.execute_atomic(["UPDATE items SET price = 9.0", "INSERT INTO items VALUES (1, 'dup', 0.0)"])
    assert conn.fetch("SELECT price FROM items").rows == [(2.0,)]


def test_load_csv_parquet_and_dataframe(conn: Connector, tmp_path: Path) -> None:
    path = tmp_path / "items.csv"
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh, delimiter=";")
        writer.writerow(["id", "name", "price"])
        writer.writerows([(1, "a;b", 1.0), (2, "c", "")])
    assert conn.load_csv("items", path, delimiter=";") == 2
    parquet = tmp_path / "items.parquet"
    # string_view is what tpchgen-cli writes.
    names = pa.array(["x", "y"], type=pa.string_view())
    pq.write_table(pa.table({"id": [10, 11], "name": names, "price": [3.5, 4.5]}), parquet)
    assert conn.load_parquet("items", parquet) == 2
    assert conn.fetch("SELECT name FROM items WHERE id = 1").rows == [("a;b",)]
    assert conn.fetch("SELECT count(*) FROM items").rows == [(4,)]
    conn.execute("DROP TABLE IF EXISTS frame")
    assert conn.load_df("frame", pd.DataFrame({"a": [1, 2, 3], "b": ["x", "y", None]})) == 3
    assert conn.fetch("SELECT sum(a), count(b) FROM frame").rows == [(6, 2)]
    conn.execute("DROP TABLE frame")


def test_explain_returns_numbers(conn: Connector) -> None:
    conn.copy_in("items", ["id", "name", "price"], ROWS)
    est = conn.explain("SELECT * FROM items a JOIN items b ON a.id = b.id")
    assert est.rows > 0
    assert est.cost > 0
    assert canonical(est.join_tree) == canonical(("items", "items"))


def test_stats(conn: Connector) -> None:
    conn.copy_in("items", ["id", "name", "price"], [*ROWS, (4, "apple", None)])
    stats = conn.stats("items")
    assert stats.rows == 4
    assert stats.columns["id"].ndv == 4
    assert stats.columns["name"].ndv == 3
    assert stats.columns["price"].null_frac == pytest.approx(0.5)
    assert "id" in stats.indexed_columns
    assert "name" not in stats.indexed_columns


def test_run_timed_and_timeout_leaves_connection_usable(conn: Connector) -> None:
    conn.copy_in("items", ["id", "name", "price"], ROWS)
    run = conn.run_timed("SELECT * FROM items", timeout_s=10)
    assert run.rows == 3
    assert run.seconds >= 0
    slow = (
        "SELECT pg_sleep(5)"
        if conn.dialect == "postgres"
        else "SELECT count(*) FROM range(100000000) a(i), range(1000) b(j) WHERE i * j = 7"
    )
    with pytest.raises(QueryTimeout) as info:
        conn.run_timed(slow, timeout_s=0.3)
    assert info.value.timeout_s == 0.3
    assert conn.fetch("SELECT count(*) FROM items").rows == [(3,)]


def test_query_errors_are_typed(conn: Connector) -> None:
    with pytest.raises(QueryError, match="no_such_table"):
        conn.fetch("SELECT * FROM no_such_table")
    with pytest.raises(UnknownTableError, match="no_such_table"):
        conn.stats("no_such_table")
    with pytest.raises(UnknownTableError):
        conn.copy_in("no_such_table", ["a"], [(1,)])
    assert conn.fetch("SELECT 1 AS one").rows == [(1,)]


def test_quoting_keeps_hostile_names_inert(conn: Connector) -> None:
    hostile = 'weird"; DROP TABLE items; --'
    conn.execute(f"CREATE TABLE {quote_ident(hostile)} (v text)")
    conn.execute(f"INSERT INTO {quote_ident(hostile)} VALUES ({quote_literal(hostile)})")
    assert conn.fetch(f"SELECT v FROM {quote_ident(hostile)}").rows == [(hostile,)]
    assert "items" in conn.tables()
    assert conn.columns(hostile) == [("v", "text" if conn.dialect == "postgres" else "VARCHAR")]
    conn.execute(f"DROP TABLE {quote_ident(hostile)}")


# -- forced join order ------------------------------------------------------

# ja ⋈ jc on a non-key attribute is a 20000x200 blow-up, so no engine would pick it on its own.
BUSHY = (
    "SELECT count(*) FROM (ja JOIN jc ON ja.k = jc.k) JOIN (jb JOIN jd ON jb.id = jd.id) "
    "ON ja.id = jb.id AND jc.id = jd.id"
)


@pytest.fixture(params=["postgres", "duckdb"])
def four_tables(request: pytest.FixtureRequest) -> Iterator[Connector]:
    c: Connector = request.getfixturevalue("pg" if request.param == "postgres" else "duck")
    numbers = "generate_series(0, 19999) t(i)" if c.dialect == "postgres" else "range(20000) t(i)"
    for t in ("ja", "jb", "jc", "jd"):
        c.execute(f"DROP TABLE IF EXISTS {t}")
        c.execute(f"CREATE TABLE {t} (id integer PRIMARY KEY, k integer)")
        c.execute(f"INSERT INTO {t} SELECT i, i % 100 FROM {numbers}")
    if c.dialect == "postgres":
        c.execute("ANALYZE")
    yield c
    for t in ("ja", "jb", "jc", "jd"):
        c.execute(f"DROP TABLE IF EXISTS {t}")


def test_forced_bushy_join_order_is_obeyed(four_tables: Connector) -> None:
    forced = four_tables.explain_with_join_order(BUSHY).join_tree
    assert is_bushy(forced)
    assert canonical(forced) == canonical((("ja", "jc"), ("jb", "jd")))
    native = four_tables.explain(BUSHY).join_tree
    assert canonical(native) != canonical(forced)
    assert four_tables.run_with_join_order(BUSHY).rows == four_tables.fetch(BUSHY).rows == [(20000,)]


def test_forced_order_does_not_leak_into_pooled_session(pg_dsn: str) -> None:
    with PostgresConnector(pg_dsn, max_size=1, statement_timeout_s=42) as single:
        single.run_with_join_order("SELECT 1")
        single.run_timed("SELECT 1", timeout_s=1)
        settings = single.fetch(
            "SELECT current_setting('join_collapse_limit'), current_setting('from_collapse_limit'), "
            "current_setting('statement_timeout')"
        ).rows
        # The session's own value once no call's SET LOCAL applies: nothing leaked into it.
        with single._pool.connection() as raw:
            session = raw.execute("SELECT current_setting('statement_timeout')").fetchall()
    assert settings == [("8", "8", "42s")]  # each call runs under the connector's own limit
    assert session == [("0",)]


def test_duckdb_disabled_optimizers_restored(duck: DuckDBConnector) -> None:
    duck.execute("SET disabled_optimizers = 'filter_pullup'")
    duck.run_with_join_order("SELECT 1")
    assert duck.fetch("SELECT current_setting('disabled_optimizers')").rows == [("filter_pullup",)]
    with pytest.raises(QueryTimeout):
        duck.run_with_join_order("SELECT count(*) FROM range(100000000) a(i), range(1000) b(j) WHERE i*j=7", 0.3)
    assert duck.fetch("SELECT current_setting('disabled_optimizers')").rows == [("filter_pullup",)]


# -- configuration errors -----------------------------------------------------


def test_malformed_dsn_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="malformed PostgreSQL DSN"):
        PostgresConnector("host=== nonsense")


def test_unreachable_server_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="cannot connect to PostgreSQL"):
        PostgresConnector("postgresql://postgres@127.0.0.1:1/postgres", connect_timeout_s=1)


def test_missing_duckdb_directory_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        DuckDBConnector(tmp_path / "missing" / "x.duckdb")


def test_connect_builds_the_configured_backend(tmp_path: Path, pg_dsn: str) -> None:
    duck = connect(Settings(backend="duckdb", duckdb_path=tmp_path / "x.duckdb"))
    assert isinstance(duck, DuckDBConnector)
    duck.close()
    pg = connect(Settings(backend="postgres", pg_dsn=pg_dsn))
    assert isinstance(pg, PostgresConnector)
    pg.close()


def test_settings_defaults_and_env(monkeypatch: pytest.MonkeyPatch) -> None:
    assert Settings().pg_dsn == "postgresql://postgres@127.0.0.1:5432/postgres"
    monkeypatch.setenv("RLQOPT_PG_DSN", "postgresql://u@h/db")
    monkeypatch.setenv("RLQOPT_SHARED_DIR", "/elsewhere")
    settings = Settings()
    assert settings.pg_dsn == "postgresql://u@h/db"
    assert settings.job_dir == Path("/elsewhere/workloads/job")
