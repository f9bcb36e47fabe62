"""The synthetic IMDB: real lookup ids, proportional sizes, skew with a ceiling, determinism, JOB coverage."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from rlqopt.connectors.base import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.quoting import quote_literal
from rlqopt.server.cli import app
from rlqopt.workloads.imdb import harvest, synth, vocab
from rlqopt.workloads.job import load_queries
from tests.workload_fixtures import IMDB_SF

ENGINES = ["imdb_duck", "imdb_pg"]


def _one(conn: Connector, sql: str) -> object:
    return conn.fetch(sql).rows[0][0]


def test_lookup_tables_carry_the_real_ids(imdb_duck: Connector) -> None:
    real = [
        ("kind_type", "kind", 1, "movie"),
        ("kind_type", "kind", 7, "episode"),
        ("company_type", "kind", 2, "production companies"),
        ("role_type", "role", 1, "actor"),
        ("role_type", "role", 2, "actress"),
        ("info_type", "info", 3, "genres"),
        ("info_type", "info", 16, "release dates"),
        ("info_type", "info", 101, "rating"),
        ("info_type", "info", 112, "top 250 rank"),
        ("info_type", "info", 113, "bottom 10 rank"),
        ("link_type", "link", 1, "follows"),
        ("comp_cast_type", "kind", 4, "complete+verified"),
    ]
    for table, column, key, label in real:
        assert _one(imdb_duck, f"SELECT {column} FROM {table} WHERE id = {key}") == label
    assert _one(imdb_duck, "SELECT count(*) FROM info_type") == 113


def test_row_counts_are_proportional_to_the_real_database(imdb_duck: Connector) -> None:
    target = synth.rows_at(IMDB_SF)
    assert synth.rows_at(1.0)["cast_info"] == 36_244_344 and synth.rows_at(1.0)["title"] == 2_528_312
    for table in ("title", "name", "char_name", "company_name", "keyword"):
        assert _one(imdb_duck, f"SELECT count(*) FROM {table}") == target[table]
    for table in ("cast_info", "movie_info", "movie_keyword", "movie_companies", "person_info", "aka_name"):
        rows = _one(imdb_duck, f"SELECT count(*) FROM {table}")
        assert 0.8 * target[table] <= rows <= 1.2 * target[table], (table, rows, target[table])


def test_foreign_keys_are_skewed_but_bounded(imdb_duck: Connector) -> None:
    famous = sum(len(f.cast) for fs in (*vocab.TITLE_FACTS.values(), *vocab.PERSON_FACTS.values()) for f in fs)
    bound = synth.CAP["cast_info"] + famous
    per_movie = imdb_duck.fetch(
        f"SELECT max(n) FILTER (WHERE n <= {bound}), count(*) FILTER (WHERE n > {bound}), "
        f"min(n) FILTER (WHERE n > {bound}), max(n), "
        "sum(n) FILTER (WHERE r <= (SELECT count(*) FROM title) / 100) * 1.0 / sum(n) FROM "
        "(SELECT count(*) AS n, row_number() OVER (ORDER BY count(*) DESC) AS r FROM cast_info GROUP BY movie_id)"
    ).rows[0]
    # Only the heavy series pass the ceiling, each with exactly its fixed fan-out.
    heavy = max(1, round(synth.rows_at(IMDB_SF)["title"] * synth.HEAVY_SHARE))
    assert per_movie[1] == heavy and per_movie[2] == per_movie[3] == synth.HEAVY["cast_info"]
    assert per_movie[4] > 0.03  # the top 1% of titles hold well over 1% of the cast
    per_person = _one(imdb_duck, "SELECT max(n) FROM (SELECT count(*) AS n FROM cast_info GROUP BY person_id)")
    assert per_person <= synth.CAP["person_cast"] + 10
    # every foreign key points at an existing row
    for child, column, parent in (("cast_info", "person_id", "name"), ("movie_keyword", "keyword_id", "keyword")):
        assert (
            _one(imdb_duck, f"SELECT count(*) FROM {child} LEFT JOIN {parent} p ON p.id = {column} WHERE p.id IS NULL")
            == 0
        )


def test_attributes_are_correlated(imdb_duck: Connector) -> None:
    # Voice credits concentrate in animated titles; roles follow gender.
    voice = imdb_duck.fetch(
        "SELECT EXISTS (SELECT 1 FROM movie_info mi WHERE mi.movie_id = ci.movie_id AND mi.info_type_id = 3 "
        "AND mi.info = 'Animation'), avg(coalesce(ci.note LIKE '(voice%', false)::int) FROM cast_info ci "
        "WHERE ci.role_id IN (1, 2) GROUP BY 1"
    ).rows
    share = dict(voice)
    assert share[True] > 3 * share[False]
    mismatched = (
        "SELECT count(*) FROM cast_info ci JOIN name n ON n.id = ci.person_id WHERE ci.role_id = 2 AND n.gender = 'm'"
    )
    assert _one(imdb_duck, mismatched) == 0
    # Episodes are recent; movies reach back further.
    years = dict(imdb_duck.fetch("SELECT kind_id, median(production_year) FROM title GROUP BY 1").rows)
    assert years[7] > years[1]


def test_every_literal_the_queries_filter_on_occurs(imdb_duck: Connector) -> None:
    lookups = {"kind_type": vocab.KIND_TYPE, "link_type": vocab.LINK_TYPE, "info_type": vocab.INFO_TYPE}
    missing = []
    for f in harvest.load_filters():
        if f.op not in ("=", "in", "like"):
            continue
        for value in f.values:
            if f.table in lookups and f.op != "like" and value not in lookups[f.table]:
                continue  # e.g. link 'sequel': no such link type on the real IMDB either
            op = "LIKE" if f.op == "like" else "="
            if not _one(imdb_duck, f"SELECT count(*) FROM {f.table} WHERE {f.column} {op} {quote_literal(value)}"):
                missing.append((f.table, f.column, value))
    assert missing == []


@pytest.mark.parametrize("engine", ENGINES)
def test_at_least_85_percent_of_job_queries_are_non_empty(
    engine: str, request: pytest.FixtureRequest, job_dir: Path
) -> None:
    conn: Connector = request.getfixturevalue(engine)
    queries = load_queries(job_dir, dialect=conn.dialect)
    empty = [name for name, sql in queries.items() if conn.fetch(sql).rows[0][0] is None]
    share = 1 - len(empty) / len(queries)
    assert share >= 0.85, f"{share:.0%} non-empty; empty: {empty}"


def test_both_engines_hold_the_same_data(imdb_small_duck: Connector, imdb_small_pg: Connector) -> None:
    for table in synth.schema().tables:
        sql = f"SELECT count(*), count(DISTINCT id), min(id), max(id) FROM {table}"
        assert imdb_small_duck.fetch(sql).rows == imdb_small_pg.fetch(sql).rows, table
    text = "SELECT sum(length(title)), count(production_year) FROM title"
    assert imdb_small_duck.fetch(text).rows == imdb_small_pg.fetch(text).rows


def test_same_seed_same_data_other_seed_other_data() -> None:
    first = synth.generate(0.002, seed=11, show_progress=False)
    again = synth.generate(0.002, seed=11, show_progress=False)
    other = synth.generate(0.002, seed=12, show_progress=False)
    assert all(first[t].equals(again[t]) for t in first)
    assert not first["title"].equals(other["title"]) and not first["cast_info"].equals(other["cast_info"])
    assert first["info_type"].equals(other["info_type"])  # the lookup tables are the real ones, whatever the seed


def test_bad_scale_is_rejected() -> None:
    with pytest.raises(ValueError, match="scale factor"):
        synth.generate(0, show_progress=False)


def test_cli_generates_and_loads_into_duckdb(tmp_path: Path) -> None:
    db = tmp_path / "imdb.duckdb"
    args = [
        "workload",
        "imdb-synth",
        "--sf",
        "0.001",
        "--seed",
        "3",
        "--database",
        str(db),
        "--data-dir",
        str(tmp_path),
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    with DuckDBConnector(db, read_only=True) as conn:
        assert _one(conn, "SELECT count(*) FROM title") == synth.rows_at(0.001)["title"]
    bad = CliRunner().invoke(app, ["workload", "imdb-synth", "--sf", "-1", "--database", str(db)])
    assert bad.exit_code == 2 and "--sf" in bad.output
