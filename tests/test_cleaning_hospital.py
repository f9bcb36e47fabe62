"""On hospital: the program search finds (from the dataset's denial constraints, no labels) repairs most
wrong cells, and its compiled SQL leaves exactly the pandas executor's table on DuckDB and PostgreSQL."""

from __future__ import annotations

from pathlib import Path

import pytest

from rlqopt.bench.cleaning_hospital import Outcome, load, run_variant, sql_matches, variants
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector


@pytest.fixture(scope="module")
def outcome(hospital_dir: Path) -> Outcome:
    dirty, clean = load(hospital_dir)
    return run_variant("dcs", variants(hospital_dir)["dcs"], dirty, clean)


def test_hospital_repair_accuracy(outcome: Outcome) -> None:
    scores = outcome.scores["all"]
    assert scores.errors == 509
    # measured 0.958 / 0.894 / 0.925; the guard leaves room for tie-breaking changes, not for regressions
    assert scores.precision > 0.94 and scores.recall > 0.87 and scores.f1 > 0.90
    assert outcome.result.score_after > outcome.result.score_before


def test_hospital_program_sql_equals_pandas(outcome: Outcome, hospital_dir: Path, pg: PostgresConnector) -> None:
    dirty, _ = load(hospital_dir)
    assert len(outcome.program) > 100
    duck = DuckDBConnector(":memory:")
    assert sql_matches(duck, outcome.program, dirty, outcome.repaired)
    duck.close()
    assert sql_matches(pg, outcome.program, dirty, outcome.repaired)
