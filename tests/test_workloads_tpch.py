"""TPC-H: the loaders on both engines, the 22 templates, and the specification's parameter rules."""

from __future__ import annotations

from datetime import date
from decimal import Decimal
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rlqopt.connectors.base import Connector, ConnectorError
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.server.cli import app
from rlqopt.workloads import tpch
from rlqopt.workloads.loading import Schema, load
from rlqopt.workloads.tpch import params as tpch_params
from rlqopt.workloads.tpch import spec

ENGINES = ["tpch_duck", "tpch_pg"]


@pytest.fixture(params=ENGINES)
def engine(request: pytest.FixtureRequest) -> Connector:
    return request.getfixturevalue(request.param)


def test_every_table_loads_in_full_with_its_primary_key_indexed(engine: Connector, tpch_files: dict) -> None:
    primary = {"region": "r_regionkey", "orders": "o_orderkey", "lineitem": "l_orderkey", "part": "p_partkey"}
    for table, path in tpch_files.items():
        assert engine.fetch(f"SELECT count(*) FROM {table}").rows[0][0] == pq.ParquetFile(path).metadata.num_rows
    for table, column in primary.items():
        assert column in engine.stats(table).indexed_columns


def test_foreign_keys_are_enforced(engine: Connector) -> None:
    with pytest.raises(Exception, match=r"(?i)foreign key|violates"):
        engine.execute("INSERT INTO nation VALUES (99, 'NOWHERE', 42, 'no such region')")


def test_duckdb_gets_the_keys_folded_into_create_table() -> None:
    folded = tpch.schema().creates_with_keys()
    assert "FOREIGN KEY (l_partkey, l_suppkey) REFERENCES partsupp (ps_partkey, ps_suppkey)" in folded["lineitem"]
    assert "PRIMARY KEY (l_orderkey, l_linenumber)" in folded["lineitem"]


def test_all_22_validation_queries_run_and_agree_across_engines(tpch_duck: Connector, tpch_pg: Connector) -> None:
    duck = tpch.validation_queries("duckdb", sf=0.01)
    pg = tpch.validation_queries("postgres", sf=0.01)
    assert sorted(duck) == list(range(1, 23))
    for n in duck:
        d, p = tpch_duck.fetch(duck[n]).rows, tpch_pg.fetch(pg[n]).rows
        assert len(d) == len(p) >= 1, f"Q{n}: duckdb {len(d)} rows, postgres {len(p)} rows"
    # Q1's first group is the same aggregate on both engines.
    assert tpch_duck.fetch(duck[1]).rows[0][:3] == tpch_pg.fetch(pg[1]).rows[0][:3]


def test_generated_parameters_lie_in_their_domain_for_every_template() -> None:
    rng = np.random.default_rng(7)
    for template in tpch.TEMPLATE_IDS:
        for _ in range(200):
            p = tpch_params.generate(template, rng, sf=0.01)
            assert tpch.violations(template, p, sf=0.01) == [], (template, p)


def test_generated_queries_run_on_both_engines(tpch_duck: Connector, tpch_pg: Connector) -> None:
    for conn in (tpch_duck, tpch_pg):
        for q in tpch.generate_queries(44, seed=3, sf=0.01, dialect=conn.dialect):
            assert tpch.violations(q.template, q.params, sf=0.01) == [], (q.template, q.params)
            assert conn.fetch(q.sql).columns, f"template {q.template} returned no result set on {conn.dialect}"


def test_generated_parameters_cover_their_domain() -> None:
    seen = [q.params for q in tpch.generate_queries(22 * 300, seed=1) if q.template == 1]
    deltas = {p["DELTA"] for p in seen}
    assert min(deltas) == 60 and max(deltas) == 120
    regions = {q.params["REGION"] for q in tpch.generate_queries(22 * 100, seed=1) if q.template == 5}
    assert regions == set(spec.REGIONS)


def test_the_domain_check_catches_values_outside_the_specification() -> None:
    assert tpch.violations(1, {"DELTA": 121}) == ["DELTA"]
    assert tpch.violations(6, {"DATE": date(1994, 1, 1), "DISCOUNT": Decimal("0.10"), "QUANTITY": 24}) == ["DISCOUNT"]
    assert tpch.violations(7, {"NATION1": "FRANCE", "NATION2": "FRANCE"}) == ["NATION2"]
    assert tpch.violations(8, {"NATION": "BRAZIL", "REGION": "ASIA", "TYPE": "ECONOMY ANODIZED STEEL"}) == ["REGION"]
    assert tpch.violations(16, {**tpch.validation(16), "SIZE8": 49}) == ["SIZE1..8"]
    assert tpch.violations(3, {"SEGMENT": "BUILDING"}) == ["missing DATE"]
    assert tpch.violations(11, tpch.validation(11, sf=0.1), sf=0.1) == []


def test_same_seed_same_stream_and_another_seed_another() -> None:
    first = [q.sql for q in tpch.generate_queries(30, seed=5)]
    assert first == [q.sql for q in tpch.generate_queries(30, seed=5)]
    assert first != [q.sql for q in tpch.generate_queries(30, seed=6)]


def test_bad_input_is_named() -> None:
    with pytest.raises(tpch.ParameterError, match="23"):
        tpch.render(23, {})
    with pytest.raises(tpch.ParameterError, match="REGION"):
        tpch.render(5, {"DATE": date(1994, 1, 1)})
    with pytest.raises(ValueError, match="mysql"):
        tpch.render(1, {"DELTA": 90}, "mysql")  # type: ignore[arg-type]


def test_literals_are_quoted_not_spliced() -> None:
    sql = tpch.render(21, {"NATION": "O'BRIEN"})
    assert "n_name = 'O''BRIEN'" in sql


def test_cli_emits_the_requested_number_of_queries() -> None:
    result = CliRunner().invoke(app, ["workload", "tpch", "--queries", "25", "--seed", "1"])
    assert result.exit_code == 0, result.output
    assert result.stdout.count("-- query ") == 25
    assert "template 3:" in result.stdout
    bad = CliRunner().invoke(app, ["workload", "tpch", "--templates", "1,x"])
    assert bad.exit_code == 2 and "--templates" in bad.output


def test_loader_names_what_is_wrong(tmp_path: Path, tpch_files: dict) -> None:
    (tmp_path / "schema.sql").write_text("CREATE TABLE a (x INT);\nDROP TABLE b;")
    (tmp_path / "keys.sql").write_text("")
    (tmp_path / "indexes.sql").write_text("")
    with pytest.raises(ConnectorError, match="not a CREATE TABLE statement: 'DROP TABLE b'"):
        Schema.from_dir(tmp_path)
    with DuckDBConnector(":memory:") as conn:
        partial = {t: p for t, p in tpch_files.items() if t != "lineitem"}
        with pytest.raises(ConnectorError, match=r"no data file for table.*lineitem"):
            load(conn, tpch.schema(), partial, show_progress=False)
        conn.execute("CREATE TABLE region (r_regionkey BIGINT)")
        with pytest.raises(ConnectorError, match="already exist: region"):
            load(conn, tpch.schema(), tpch_files, replace=False, show_progress=False)
        report = load(conn, tpch.schema(), tpch_files, show_progress=False)  # replace=True drops it first
        assert report.rows["region"] == 5
