"""`rlqopt train --workload tpch`: a seeded TPC-H model trained by the CLI plans a query whose rewrite keeps its rows;
the training API's tpch options are tested in tests/test_jobs_training.py."""

from __future__ import annotations

import shutil
from decimal import Decimal
from pathlib import Path

from typer.testing import CliRunner

from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.server.cli import app
from rlqopt.workloads.tpch.queries import generate_queries
from tests.workload_fixtures import TPCH_SF

TEMPLATE = 5  # six relations: customer, orders, lineitem, supplier, nation, region


def _rows(conn: DuckDBConnector, sql: str) -> list[tuple[object, ...]]:
    """Rows as a sorted multiset, floats rounded: a join reorder may change float summation order, nothing else."""

    def norm(v: object) -> object:
        return round(float(v), 6) if isinstance(v, float | Decimal) else v

    return sorted((tuple(norm(v) for v in row) for row in conn.fetch(sql).rows), key=repr)


def test_cli_trains_a_tpch_model_whose_plan_keeps_the_rows(tpch_duck: DuckDBConnector, tmp_path: Path) -> None:
    tpch_duck.execute("CHECKPOINT")
    database = tmp_path / "tpch.duckdb"
    shutil.copy(tpch_duck.path, database)  # the CLI opens read-only; DuckDB refuses a second config in one process
    model_dir = tmp_path / "model"
    runner = CliRunner()
    trained = runner.invoke(
        app,
        ["train", "--workload", "tpch", "--sf", str(TPCH_SF), "--train-queries", "12", "--updates", "150",
         "--episodes", "1", "--refine-rounds", "0", "--hidden", "32", "--seed", "3",
         "--database", str(database), "--out", str(model_dir)],
    )  # fmt: skip
    assert trained.exit_code == 0, trained.output
    assert "heldout_geomean_vs_dpccp" in trained.output and (model_dir / "manifest.json").exists()

    sql = next(generate_queries(1, 11, sf=TPCH_SF, dialect="duckdb", templates_used=(TEMPLATE,))).sql
    planned = runner.invoke(app, ["plan", sql, "--model", str(model_dir), "--database", str(database)])
    assert planned.exit_code == 0, planned.output
    assert '"relations": 6' in planned.output
    rewrite = planned.output.rsplit("\n}\n", 1)[1].strip()
    assert rewrite != sql.strip() and "JOIN" in rewrite.upper()
    original_rows = _rows(tpch_duck, sql)
    assert original_rows and _rows(tpch_duck, rewrite) == original_rows


def test_cli_names_an_unknown_workload() -> None:
    refused = CliRunner().invoke(app, ["train", "--workload", "tpcds"])
    assert refused.exit_code == 2
    assert "--workload" in refused.output and "tpcds" in refused.output
