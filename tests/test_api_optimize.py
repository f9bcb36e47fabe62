"""/v1/optimize and /v1/explain on JOB queries over the synthetic IMDB in Postgres: rewrites return the same rows."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from rlqopt.connectors import Settings
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.server.api.app import create_app
from rlqopt.server.api.state import ApiState
from rlqopt.server.jobs.store import JobStore
from tests.api_support import AUTH, TOKEN, api_store
from tests.workload_fixtures import imdb_small_files, imdb_small_pg

__all__ = ["api_store", "imdb_small_files", "imdb_small_pg"]

# A spread of JOB query shapes, from 5 relations (1a) to 17 (29a).
QUERIES = ("1a", "10a", "6a", "29a")


@pytest.fixture(scope="module")
def imdb_client(imdb_small_pg: PostgresConnector, api_store: JobStore) -> Iterator[TestClient]:
    settings = Settings(backend="postgres", pg_dsn=imdb_small_pg.dsn, api_token=TOKEN)
    with TestClient(create_app(ApiState(settings=settings, connector=imdb_small_pg, store=api_store))) as c:
        yield c


def _leaves(node: dict[str, Any] | None) -> list[str]:
    if node is None:
        return []
    if node["relation"] is not None:
        return [node["relation"]]
    return _leaves(node["left"]) + _leaves(node["right"])


def _tables(tree: Any) -> list[str]:
    return [tree] if isinstance(tree, str) else [t for side in tree for t in _tables(side)]


@pytest.mark.parametrize("name", QUERIES)
def test_optimize_job_query_rewrite_returns_the_same_rows(
    imdb_client: TestClient, imdb_small_pg: PostgresConnector, job_dir: Path, name: str
) -> None:
    sql = (job_dir / f"{name}.sql").read_text().strip().rstrip(";")
    resp = imdb_client.post("/v1/optimize", headers=AUTH, json={"sql": sql, "compare": ["goo", "left_deep"]})
    assert resp.status_code == 200, resp.text
    body = resp.json()
    assert body["changed"] is True and body["reason"] is None and body["dialect"] == "postgres"
    assert body["planning_ms"] > 0
    leaves = _leaves(body["plan"])
    assert len(leaves) == len(set(leaves)) == body["relations"] >= 5
    assert set(body["costs"]) == {"cm1", "cm2", "cm3", "cout"} and all(v > 0 for v in body["costs"].values())
    # DPccp is exhaustive over bushy plans for the cost model it was given: no heuristic finds a cheaper plan.
    assert [a["enumerator"] for a in body["compare"]] == ["goo", "left_deep"]
    for alt in body["compare"]:
        assert alt["changed"] and alt["cost"] >= body["costs"]["cm1"] * (1 - 1e-9)
    original = imdb_small_pg.fetch(sql).rows
    rewritten = imdb_small_pg.run_with_join_order(body["sql"]).rows
    assert sorted(rewritten, key=repr) == sorted(original, key=repr)
    for alt in body["compare"]:
        assert sorted(imdb_small_pg.run_with_join_order(alt["sql"]).rows, key=repr) == sorted(original, key=repr)


def test_explain_shows_the_engine_plan_of_both(imdb_client: TestClient, job_dir: Path) -> None:
    sql = (job_dir / "10a.sql").read_text().strip().rstrip(";")
    resp = imdb_client.post("/v1/explain", headers=AUTH, json={"sql": sql, "cost_model": "cm2"})
    assert resp.status_code == 200, resp.text
    body = resp.json()
    original, rewrite = body["original"], body["rewrite"]
    assert body["changed"] and original["sql"] == sql and rewrite["sql"] != sql
    assert original["forced_join_order"] is False and rewrite["forced_join_order"] is True
    assert original["cost"] > 0 and rewrite["cost"] > 0
    # 10a is MIN(...)s with no GROUP BY: one result row, whatever the join order, and the engine's estimate says so.
    assert original["rows"] == rewrite["rows"] == 1
    assert rewrite["plan"][0]["Plan"]["Plan Rows"] == rewrite["rows"]
    assert original["plan"][0]["Plan"]["Plan Rows"] == original["rows"]
    assert sorted(_tables(original["join_tree"])) == sorted(_tables(rewrite["join_tree"]))
    assert len(_tables(rewrite["join_tree"])) == 7  # 10a joins seven tables
    assert original["plan"][0]["Plan"]["Total Cost"] == pytest.approx(original["cost"])


def test_a_two_table_query_is_left_as_written_with_the_reason(imdb_client: TestClient) -> None:
    sql = "SELECT count(*) FROM title t, movie_companies mc WHERE t.id = mc.movie_id"
    body = imdb_client.post("/v1/optimize", headers=AUTH, json={"sql": sql}).json()
    assert body["changed"] is False and body["sql"] == sql and "2 relations < 3" in body["reason"]
    assert body["plan"] is None and body["costs"] == {}
