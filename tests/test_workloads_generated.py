"""The generated user databases (workloads/generated): seeded, mixed-case, skewed and correlated, and their
queries run unchanged on PostgreSQL and DuckDB with the same results."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import sqlglot
from sqlglot import exp

from rlqopt.connectors import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.connectors.quoting import quote_ident
from rlqopt.server.workloads.importing import split_statements
from rlqopt.workloads.generated import GeneratedWorkload, data, generate_database, generate_queries, random_schema
from rlqopt.workloads.generated.__main__ import main
from rlqopt.workloads.generated.schema import Schema, Table
from rlqopt.workloads.job.orders import join_graph, random_order, with_join_order

SEED = 3
SCALE = 0.004  # the largest table about 13k rows


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("generated")


@pytest.fixture(scope="module")
def duck_workload(
    files: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Connector, GeneratedWorkload]]:
    conn = DuckDBConnector(tmp_path_factory.mktemp("generated_duck") / "g.duckdb")
    try:
        yield conn, generate_database(conn, SEED, SCALE, cache_dir=files)
    finally:
        conn.close()


@pytest.fixture(scope="module")
def pg_workload(files: Path, pg_server_dsn: str) -> Iterator[tuple[Connector, GeneratedWorkload]]:
    with scratch_database(pg_server_dsn, "generated") as dsn:
        conn = PostgresConnector(dsn)
        try:
            yield conn, generate_database(conn, SEED, SCALE, cache_dir=files)
        finally:
            conn.close()


def _links(schema: Schema) -> list[tuple[Table, str, Table]]:
    return [(t, fk.column, schema.table(fk.parent)) for t in schema.tables for fk in t.foreign_keys]


def _ref(table: Table, column: str, dialect: str) -> str:
    return quote_ident(table.column(column).name.catalog(dialect))  # type: ignore[arg-type]


# -- the schema ---------------------------------------------------------------------


def test_same_seed_same_database_other_seed_other_schema() -> None:
    schema = random_schema(SEED)
    assert random_schema(SEED) == schema
    assert random_schema(SEED + 1) != schema
    first, again = data.generate(schema, SEED, SCALE), data.generate(schema, SEED, SCALE)
    assert all(first[t].equals(again[t]) for t in first)
    assert generate_queries(schema, first, SEED) == generate_queries(schema, again, SEED)


@pytest.mark.parametrize("seed", range(12))
def test_schemas_look_like_user_schemas(seed: int) -> None:
    schema = random_schema(seed)
    tables = schema.tables
    assert 5 <= len(tables) <= 12
    assert len({t.name.text.lower() for t in tables}) == len(tables)
    for t in tables:
        assert len({c.name.text.lower() for c in t.columns}) == len(t.columns)
        assert {c.type for c in t.columns if c.kind == "key"} <= {"int", "bigint"}
    assert not tables[0].foreign_keys and all(1 <= len(t.foreign_keys) <= 3 for t in tables[1:])
    assert all(schema.position(fk.parent) < i for i, t in enumerate(tables) for fk in t.foreign_keys)
    rows = [t.rows for t in tables]
    assert max(rows) / min(rows) >= 1000  # sizes span orders of magnitude
    assert all(t.name.mixed_case for t in tables)
    assert {t.name.quoted for t in tables} == {True, False}
    mixed = [c for t in tables for c in t.columns if c.name.mixed_case]
    assert {c.name.quoted for c in mixed} == {True, False}


def test_topologies_vary_and_include_cycles() -> None:
    """Over seeds: stars (a table many reference), chains, and join graphs with cycles; index presence varies."""
    hubs, cycles, indexed = 0, 0, set()
    for seed in range(12):
        schema = random_schema(seed)
        links = _links(schema)
        children = [sum(p is t for _, _, p in links) for t in schema.tables]
        hubs += max(children) >= 3
        cycles += len(links) > len(schema.tables) - 1
        indexed |= {fk.indexed for t in schema.tables for fk in t.foreign_keys}
    assert hubs >= 3 and cycles >= 6
    assert indexed == {True, False}


def test_ddl_folds_and_quotes_names_as_created() -> None:
    schema = random_schema(SEED)
    pg, duck = schema.ddl("postgres"), schema.ddl("duckdb")
    for t in schema.tables:
        expected = t.name.text if t.name.quoted else t.name.text.lower()
        assert expected in pg.creates and t.name.text in duck.creates
        written = pg.creates[expected].split("(")[0].split()[-1]
        assert written == (f'"{t.name.text}"' if t.name.quoted else t.name.text)
    if any(c.type == "double" for t in schema.tables for c in t.columns):
        assert "double precision" in " ".join(pg.creates.values()) and " DOUBLE" in " ".join(duck.creates.values())
    assert len(pg.keys) == len(schema.tables) + len(_links(schema))


# -- the loaded database -----------------------------------------------------------


@pytest.mark.parametrize("fixture", ["duck_workload", "pg_workload"])
def test_catalog_holds_folded_and_exact_names(fixture: str, request: pytest.FixtureRequest) -> None:
    conn, workload = request.getfixturevalue(fixture)
    catalog = set(conn.tables())
    for t in workload.schema.tables:
        stored = t.name.catalog(conn.dialect)
        assert stored in catalog
        if conn.dialect == "postgres":
            assert (stored == t.name.text) == t.name.quoted  # unquoted mixed case folds to lower
    assert workload.load.rows == {t.name.catalog(conn.dialect): t.rows_at(SCALE) for t in workload.schema.tables}


@pytest.mark.parametrize("fixture", ["duck_workload", "pg_workload"])
def test_foreign_keys_reference_existing_rows(fixture: str, request: pytest.FixtureRequest) -> None:
    conn, workload = request.getfixturevalue(fixture)
    d = conn.dialect
    for child, column, parent in _links(workload.schema):
        fk, pk = _ref(child, column, d), _ref(parent, parent.key.name.text, d)
        orphans = conn.fetch(
            f"SELECT count(*) FROM {quote_ident(child.name.catalog(d))} c "
            f"LEFT JOIN {quote_ident(parent.name.catalog(d))} p ON c.{fk} = p.{pk} "
            f"WHERE c.{fk} IS NOT NULL AND p.{pk} IS NULL"
        ).rows[0][0]
        assert orphans == 0, f"{child.name.text}.{column}"


def test_fan_out_and_values_are_skewed() -> None:
    """Measured on the data: the busiest parent has many times the mean fan-out, the commonest category value
    many times a uniform share."""
    schema = random_schema(SEED)
    tables = data.generate(schema, SEED, 0.05)
    fan_out, top_share = [], []
    for child, column, parent in _links(schema):
        refs = tables[child.name.text][child.column(column).name.catalog("postgres")].drop_null().to_numpy()
        counts = np.bincount(refs, minlength=tables[parent.name.text].num_rows + 1)[1:]
        fan_out.append(counts.max() / counts.mean())
    for t in schema.tables:
        for c in t.columns:
            if c.kind == "category" and c.cardinality >= 5:
                counts = pc.value_counts(tables[t.name.text][c.name.catalog("postgres")].drop_null())
                top_share.append(counts.field("counts").to_numpy().max() / tables[t.name.text].num_rows * c.cardinality)
    assert max(fan_out) >= 20 and sum(f >= 5 for f in fan_out) >= len(fan_out) // 2
    assert max(top_share) >= 5 and sum(s >= 2 for s in top_share) >= len(top_share) // 2


def test_derived_columns_are_determined_by_their_source() -> None:
    schema = random_schema(SEED)
    tables = data.generate(schema, SEED, 0.05)
    derived = [(t, c) for t in schema.tables for c in t.columns if c.kind == "derived"]
    assert derived
    for t, c in derived:
        assert c.source is not None
        frame = tables[t.name.text].select([t.column(c.source).name.catalog("postgres"), c.name.catalog("postgres")])
        pairs = frame.to_pandas().dropna()
        # P(derived = its commonest value given the source) against that value's marginal share
        conditional = pairs.groupby(pairs.columns[0])[pairs.columns[1]].agg(lambda s: s.value_counts().iloc[0] / len(s))
        weights = pairs.groupby(pairs.columns[0]).size() / len(pairs)
        assert float((conditional * weights).sum()) >= 0.85
        assert pairs[pairs.columns[1]].value_counts(normalize=True).iloc[0] <= 0.8


def test_a_parent_predicate_changes_the_join_selectivity(duck_workload: tuple[Connector, GeneratedWorkload]) -> None:
    """Independence would make the share of child rows whose parent has category v the share of parents that
    have it. Measured with SQL: for some reference the two differ several-fold."""
    conn, workload = duck_workload
    ratios = []
    for child, column, parent in _links(workload.schema):
        category = next(c for c in parent.columns if c.kind == "category")
        cat, fk = _ref(parent, category.name.text, "duckdb"), _ref(child, column, "duckdb")
        pk = _ref(parent, parent.key.name.text, "duckdb")
        p_name, c_name = quote_ident(parent.name.text), quote_ident(child.name.text)
        rows = conn.fetch(
            f"WITH parents AS (SELECT {cat} AS v, count(*) / (SELECT count(*) FROM {p_name}) AS share "
            f"FROM {p_name} GROUP BY 1), children AS (SELECT p.{cat} AS v, count(*) / "
            f"(SELECT count({fk}) FROM {c_name}) AS share FROM {c_name} c JOIN {p_name} p ON c.{fk} = p.{pk} "
            "GROUP BY 1) SELECT parents.share, coalesce(children.share, 0) FROM parents LEFT JOIN children "
            "ON parents.v = children.v WHERE parents.share >= 0.02"
        ).rows
        ratios.append(max(max(c / p, p / max(c, 1e-9)) for p, c in rows))
    assert max(ratios) >= 3
    assert sum(r >= 1.5 for r in ratios) >= len(ratios) // 2


# -- the queries ------------------------------------------------------------------------


def test_queries_mix_forms_and_spell_names_as_a_user_would(duck_workload: tuple[Connector, GeneratedWorkload]) -> None:
    _, workload = duck_workload
    queries = list(workload.queries.values())
    assert len(queries) == 42 and len({q.template for q in queries}) == 14
    texts = "\n".join(q.sql for q in queries)
    assert "\nJOIN " in texts and any(q.sql == q.comma_sql for q in queries)
    assert "GROUP BY" in texts and "count(*)" in texts and "MIN(" in texts
    assert all(op in texts for op in (" IN (", " BETWEEN ", " LIKE ", " = "))
    sizes = [len(join_graph(q.comma_sql).relations) for q in queries]
    assert min(sizes) >= 3 and max(sizes) >= 6
    assert any(q.cyclic for q in queries) and not all(q.cyclic for q in queries)
    for t in workload.schema.tables:
        if t.name.quoted:
            assert t.name.text.lower() not in texts.replace(f'"{t.name.text}"', "").lower().split()
    unquoted = [t.name.text for t in workload.schema.tables if not t.name.quoted]
    spelled = {w for w in texts.split() if w.lower() in {u.lower() for u in unquoted}}
    assert spelled - set(unquoted)  # some query writes an unquoted name in another case


def _same_rows(left: list[tuple[Any, ...]], right: list[tuple[Any, ...]]) -> bool:
    def key(row: tuple[Any, ...]) -> tuple[Any, ...]:
        return tuple((v is None, str(v) if not isinstance(v, float) else round(v, 6)) for v in row)

    if len(left) != len(right):
        return False
    for a, b in zip(sorted(left, key=key), sorted(right, key=key), strict=True):
        for x, y in zip(a, b, strict=True):
            if isinstance(x, float) or isinstance(y, float):
                if x is None or y is None or not math.isclose(float(x), float(y), rel_tol=1e-9, abs_tol=1e-9):
                    return False
            elif x != y:
                return False
    return True


def test_every_query_returns_the_same_rows_on_both_engines(
    duck_workload: tuple[Connector, GeneratedWorkload], pg_workload: tuple[Connector, GeneratedWorkload]
) -> None:
    (duck, d), (pg, p) = duck_workload, pg_workload
    assert d.fingerprint == p.fingerprint and d.queries == p.queries
    non_empty = 0
    for q in d.queries.values():
        on_duck, on_pg = duck.fetch(q.sql).rows, pg.fetch(q.sql).rows
        assert _same_rows(on_duck, on_pg), q.name
        assert _same_rows(duck.fetch(q.comma_sql).rows, on_duck), q.name
        counted = q.sql.startswith("SELECT count(*)")
        non_empty += bool(on_duck) and (on_duck[0][0] > 0 if counted else any(v is not None for v in on_duck[0]))
    assert non_empty == len(d.queries)


def test_counted_join_rows_are_the_engines_count(duck_workload: tuple[Connector, GeneratedWorkload]) -> None:
    conn, workload = duck_workload
    for q in workload.queries.values():
        tree = sqlglot.parse_one(q.comma_sql, read="postgres")
        tree.set("expressions", [exp.Count(this=exp.Star())])
        tree.set("group", None)
        assert conn.fetch(tree.sql(dialect="duckdb")).rows[0][0] == q.join_rows >= 1, q.name


def test_forced_join_orders_keep_quoted_names(pg_workload: tuple[Connector, GeneratedWorkload]) -> None:
    """workloads.job.orders rewrites a generated query into any valid order, which PostgreSQL runs as written."""
    conn, workload = pg_workload
    rng = np.random.default_rng(0)
    for q in list(workload.queries.values())[::3]:
        graph = join_graph(q.comma_sql)
        forced = with_join_order(graph, random_order(graph, rng), "postgres")
        assert _same_rows(conn.run_with_join_order(forced, 30).rows, conn.fetch(q.sql).rows), q.name


def test_cli_loads_duckdb_and_writes_importable_queries(tmp_path: Path) -> None:
    out = tmp_path / "queries.sql"
    main(["--engine", "duckdb", "--database", str(tmp_path / "g.duckdb"), "--seed", "5", "--scale", "0.002",
          "--templates", "4", "--per-template", "2", "--data-dir", str(tmp_path / "files"),
          "--out", str(out)])  # fmt: skip
    statements = split_statements(out.read_text(), "postgres")
    assert len(statements) == 8
    with DuckDBConnector(tmp_path / "g.duckdb") as conn:
        assert len(conn.tables()) == len(random_schema(5).tables)
        assert all(conn.fetch(s).columns for s in statements)


def test_cached_files_are_reused_until_the_stamp_changes(tmp_path: Path) -> None:
    schema = random_schema(SEED)
    paths = data.generate_files(schema, SEED, 0.002, tmp_path)
    written = {p: p.stat().st_mtime_ns for p in paths.values()}
    assert data.generate_files(schema, SEED, 0.002, tmp_path) == paths
    assert {p: p.stat().st_mtime_ns for p in paths.values()} == written
    data.generate_files(schema, SEED, 0.003, tmp_path)
    assert pq.read_table(paths[schema.tables[-1].name.text]).num_rows == schema.tables[-1].rows_at(0.003)


def test_bad_scale_and_table_count_are_rejected() -> None:
    with pytest.raises(ValueError, match="scale"):
        data.generate(random_schema(SEED), SEED, 0)
    with pytest.raises(ValueError, match="tables"):
        random_schema(SEED, tables=2)
    assert len(random_schema(SEED, tables=3).tables) == 3
