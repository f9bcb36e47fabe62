"""JOB: the query loader, the committed splits and filters, the schema files, the real-IMDB CSV loader, join orders."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from sqlglot import exp

from rlqopt.connectors.base import ConfigError, Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.quoting import quote_literal
from rlqopt.workloads.imdb import harvest
from rlqopt.workloads.job import imdb_csv, load_queries, sort_key, splits
from rlqopt.workloads.job.orders import join_graph, random_order, with_join_order


@pytest.fixture(scope="module")
def queries(job_dir: Path) -> dict[str, str]:
    return load_queries(job_dir)


def test_all_113_queries_load_in_natural_order(queries: dict[str, str]) -> None:
    names = list(queries)
    assert len(names) == 113
    assert names[:3] == ["1a", "1b", "1c"] and names[-1] == "33c"
    assert names.index("2a") < names.index("10a")
    assert all(sql.upper().startswith("SELECT") and not sql.endswith(";") for sql in queries.values())


def test_duckdb_text_quotes_the_reserved_alias(job_dir: Path) -> None:
    duck = load_queries(job_dir, dialect="duckdb")
    assert 'AS "at"' in duck["15a"] and "AS at," in load_queries(job_dir)["15a"]


def test_missing_directory_names_the_setting(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RLQOPT_SHARED_DIR", str(tmp_path / "nowhere"))
    with pytest.raises(ConfigError, match="RLQOPT_SHARED_DIR") as err:
        load_queries()
    assert str(tmp_path / "nowhere") in str(err.value)
    with pytest.raises(ConfigError, match=r"no JOB query files"):
        load_queries(tmp_path)
    with pytest.raises(ValueError, match="not a JOB query name"):
        sort_key("schema")


def test_committed_splits_match_the_seeded_recipe(queries: dict[str, str]) -> None:
    names = list(queries)
    split = splits.standard_split()
    assert (len(split.train), len(split.test)) == (90, 23)
    assert set(split.train).isdisjoint(split.test) and set(split.train) | set(split.test) == set(names)
    assert split == splits.random_split(names)
    folds = splits.standard_folds()
    assert len(folds) == 4 and folds == splits.cross_validation(names)
    tests = [n for f in folds for n in f.test]
    assert sorted(tests, key=sort_key) == names  # every query is tested exactly once
    assert all(set(f.train) == set(names) - set(f.test) for f in folds)
    assert splits.random_split(names, seed=1) != split


def test_schema_files_match_the_job_schema(job_dir: Path) -> None:
    def columns(text: str) -> dict[str, list[str]]:
        tables = re.findall(r"CREATE TABLE (\w+) \((.*?)\n\);", text, re.S)
        return {t: [line.split()[0] for line in body.strip().splitlines()] for t, body in tables}

    ours = columns((imdb_csv.SCHEMA_DIR / "schema.sql").read_text())
    assert ours == columns((job_dir / "schema.sql").read_text()) and len(ours) == 21
    schema = imdb_csv.schema()
    assert len(schema.keys) == 21 and len(schema.indexes) == 23


def test_committed_filters_match_the_queries(queries: dict[str, str]) -> None:
    assert harvest.harvest(queries) == harvest.load_filters()


def test_harvest_keeps_the_lookup_context() -> None:
    filters = harvest.harvest_query(
        "x",
        "SELECT 1 FROM movie_info AS mi, info_type AS it WHERE it.info = 'genres' "
        "AND mi.info IN ('Horror', 'Drama') AND mi.note NOT LIKE '%(x)%' AND it.id = mi.info_type_id",
    )
    by_column = {(f.table, f.column, f.op): f for f in filters}
    assert by_column[("movie_info", "info", "in")].context == ["genres"]
    assert by_column[("movie_info", "info", "in")].values == ["Horror", "Drama"]
    assert ("movie_info", "note", "not like") in by_column


def test_imdb_csv_directory_errors_name_the_setting(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="RLQOPT_DATA_DIR"):
        imdb_csv.csv_files(tmp_path / "absent")
    (tmp_path / "title.csv").write_text("")
    with pytest.raises(ConfigError, match=r"aka_name\.csv"):
        imdb_csv.csv_files(tmp_path)


def test_real_imdb_csvs_round_trip(imdb_small_files: dict[str, Path], tmp_path: Path) -> None:
    """Write the synthetic IMDB in the real CSVs' format (no header, backslash escapes) and load it back."""
    with DuckDBConnector(":memory:") as source:
        for table, path in imdb_small_files.items():
            source.execute(f"CREATE TABLE {table} AS SELECT * FROM read_parquet({quote_literal(str(path))})")
            if table == "name":
                source.execute("UPDATE name SET name = 'O\"Brien, \\Pat' WHERE id = 1")
            target = quote_literal(str(tmp_path / f"{table}.csv"))
            source.execute(f"COPY {table} TO {target} (FORMAT csv, HEADER false, ESCAPE '\\')")
        expected = {t: source.fetch(f"SELECT count(*) FROM {t}").rows[0][0] for t in imdb_small_files}
    with DuckDBConnector(":memory:") as fresh:
        report = imdb_csv.load_real_imdb(fresh, tmp_path, show_progress=False)
        assert report.rows == {t: expected[t] for t in imdb_csv.schema().tables}
        assert fresh.fetch("SELECT name FROM name WHERE id = 1").rows == [('O"Brien, \\Pat',)]
        assert "id" in fresh.stats("cast_info").indexed_columns


@pytest.mark.parametrize("engine", ["imdb_small_duck", "imdb_small_pg"])
def test_random_join_orders_are_valid_and_keep_the_answer(
    engine: str, request: pytest.FixtureRequest, job_dir: Path
) -> None:
    conn: Connector = request.getfixturevalue(engine)
    native_text = load_queries(job_dir, dialect=conn.dialect)
    rng = np.random.default_rng(0)
    for name in ("1a", "8c", "17b", "25c", "33a"):
        graph = join_graph(load_queries(job_dir)[name])
        order = random_order(graph, rng)
        assert sorted(order) == sorted(graph.relations)
        for i in range(1, len(order)):  # every relation joins one placed before it: no cross products
            placed = set(order[: i + 1])
            assert any(order[i] in aliases(j) and aliases(j) <= placed for j in graph.joins), (name, order)
        forced = conn.run_with_join_order(with_join_order(graph, order, conn.dialect), timeout_s=60).rows
        assert forced == conn.fetch(native_text[name]).rows, name


def aliases(pred: exp.Expr) -> set[str]:
    return {c.table for c in pred.find_all(exp.Column)}
