"""Serving a trained DQ model: plan_query with a planner object, loading per database, the active model, /v1/optimize.

The model is really trained here (small and seeded) on the synthetic IMDB in Postgres, saved the way
`rlqopt train` saves it, and registered in the job store like a finished training job's model.
"""

from __future__ import annotations

import logging
import os
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from rlqopt.connectors import Settings
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.api import plan_query
from rlqopt.optimizer.cardinality import TextbookEstimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import get_cost_model
from rlqopt.optimizer.featurize import Schema
from rlqopt.optimizer.learned import TrainConfig, featurizer_for, fit, query_graph, sample_workload
from rlqopt.optimizer.model_store import load_planner
from rlqopt.optimizer.plan import Leaf
from rlqopt.rl import ModelLoadError, SchemaMismatchError
from rlqopt.server.active_model import ActiveModel
from rlqopt.server.api.app import create_app
from rlqopt.server.api.state import ApiState
from rlqopt.server.jobs.store import JobStore, ModelRecord
from rlqopt.workloads.job.queries import load_queries
from tests.api_support import AUTH, TOKEN, api_store
from tests.workload_fixtures import imdb_small_files, imdb_small_pg

__all__ = ["api_store", "imdb_small_files", "imdb_small_pg"]

TRAIN = ["1a", "2a", "3a", "6a", "8a", "13a", "17a"]  # 4 to 9 relations: cheap to label
PLANNED = ("10a", "29a")  # not trained on; 7 and 17 relations


@dataclass(frozen=True)
class Trained:
    path: Path
    record: ModelRecord


@pytest.fixture(scope="module")
def trained(
    imdb_small_pg: PostgresConnector, api_store: JobStore, job_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Trained:
    estimator = TextbookEstimator(imdb_small_pg)
    schema = Schema.from_catalog(imdb_small_pg.tables(), estimator.catalog)
    graphs = {n: query_graph(sql, "postgres", estimator.catalog.columns) for n, sql in load_queries(job_dir).items()}
    featurizer = featurizer_for(schema, graphs.values(), cardinality_block=True)
    contexts = {n: PlanningContext(graphs[n], estimator) for n in TRAIN}
    cm = get_cost_model("cm1")
    config = TrainConfig(hidden=(64, 32), updates=300, episodes=2, seed=0)
    samples = sample_workload(contexts, cm, featurizer, config.epsilon, config.episodes, config.seed)
    path = tmp_path_factory.mktemp("dq") / "dq-imdb-cm1"
    fit(samples.values(), featurizer, cm, config).save(path)
    record = api_store.add_model(
        model_id=uuid.uuid4(), job_id=None, workload="job", split="random", objective="cm1", path=str(path), metrics={}
    )
    return Trained(path, record)


@pytest.fixture(scope="module")
def imdb_client(imdb_small_pg: PostgresConnector, api_store: JobStore) -> Iterator[TestClient]:
    settings = Settings(backend="postgres", pg_dsn=imdb_small_pg.dsn, api_token=TOKEN)
    with TestClient(create_app(ApiState(settings=settings, connector=imdb_small_pg, store=api_store))) as c:
        yield c


def _sql(job_dir: Path, name: str) -> str:
    return (job_dir / f"{name}.sql").read_text().strip().rstrip(";")


def _same_rows(conn: PostgresConnector, original: str, rewritten: str) -> bool:
    return sorted(conn.run_with_join_order(rewritten).rows, key=repr) == sorted(conn.fetch(original).rows, key=repr)


# -- plan_query with a planner object --------------------------------------------


@pytest.mark.parametrize("name", PLANNED)
def test_plan_query_with_the_learned_planner_returns_the_same_rows(
    trained: Trained, imdb_small_pg: PostgresConnector, job_dir: Path, name: str
) -> None:
    planner = load_planner(trained.path, imdb_small_pg)
    sql = _sql(job_dir, name)
    rewrite = plan_query(sql, dialect="postgres", connector=imdb_small_pg, enumerator=planner.enumerator())
    assert rewrite.changed and rewrite.reason is None and rewrite.plan is not None and rewrite.cost is not None
    assert rewrite.relations == {"10a": 7, "29a": 17}[name]
    assert _same_rows(imdb_small_pg, sql, rewrite.sql)


def test_plan_query_reports_a_planner_error_or_bad_plan_and_keeps_the_text(
    trained: Trained, imdb_small_pg: PostgresConnector, job_dir: Path
) -> None:
    sql = _sql(job_dir, "10a")
    search = load_planner(trained.path, imdb_small_pg).enumerator()
    wrong_cm = plan_query(sql, dialect="postgres", connector=imdb_small_pg, enumerator=search, cost_model="cm2")
    assert not wrong_cm.changed and wrong_cm.sql == sql
    assert wrong_cm.reason == "optimizer error: ValueError: this model was trained for cost model 'cm1', not 'cm2'"
    partial = plan_query(sql, dialect="postgres", connector=imdb_small_pg, enumerator=lambda ctx, cm, seed: Leaf(0))
    assert not partial.changed and partial.reason is not None
    assert partial.reason.startswith("optimizer error: ValueError: plan covers relations [0], expected 0..6")
    # The reasons the proxy matches on are unchanged for named enumerators and for blocks too small to plan.
    assert plan_query(sql, dialect="postgres", connector=imdb_small_pg, enumerator="nope").reason == (
        "unknown enumerator 'nope'; choose one of dpccp, left_deep, right_deep, zigzag, goo, ikkbz, quickpick, geqo"
    )
    small = plan_query(sql, dialect="postgres", connector=imdb_small_pg, enumerator=search, min_relations=8)
    assert small.reason == "7 relations < 8"


# -- loading against a database ----------------------------------------------------


def test_load_planner_is_cached_until_the_files_change(trained: Trained, imdb_small_pg: PostgresConnector) -> None:
    first = load_planner(trained.path, imdb_small_pg)
    assert load_planner(trained.path, imdb_small_pg) is first
    weights = trained.path / "weights.pt"
    stat = weights.stat()
    os.utime(weights, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    reloaded = load_planner(trained.path, imdb_small_pg)
    assert reloaded is not first and reloaded.model.cost_model.name == "cm1"


def test_load_planner_refuses_a_database_with_another_schema(trained: Trained, duck: DuckDBConnector) -> None:
    duck.execute("CREATE TABLE title (id INTEGER, title VARCHAR)")
    for _ in range(2):  # the second refusal comes from the cache, with the same reason and type
        with pytest.raises(SchemaMismatchError, match="different schema/featurizer; refusing to load") as refused:
            load_planner(trained.path, duck)
        assert "tables: model has" in str(refused.value)
    empty = DuckDBConnector(":memory:")
    try:
        with pytest.raises(ModelLoadError, match="cannot read the schema"):
            load_planner(trained.path, empty)
    finally:
        empty.close()
    with pytest.raises(ModelLoadError, match="no model at"):
        load_planner(trained.path.parent / "nowhere", duck)


# -- the active model ------------------------------------------------------------


def test_active_model_is_used_when_loadable_and_skipped_with_a_logged_reason_otherwise(
    trained: Trained,
    imdb_small_pg: PostgresConnector,
    api_store: JobStore,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    broken = api_store.add_model(
        model_id=uuid.uuid4(), job_id=None, workload="job", split="random", objective="cm1",
        path=str(tmp_path / "deleted"), metrics={},
    )  # fmt: skip
    api_store.activate_model(broken.id)
    active = ActiveModel(api_store, ttl_s=0)
    with caplog.at_level(logging.WARNING, logger="rlqopt.models"):
        assert active.choice(imdb_small_pg) is None
        assert active.choice(imdb_small_pg) is None
    logged = [r.getMessage() for r in caplog.records if r.name == "rlqopt.models"]
    assert len(logged) == 1 and f"the active model {broken.id} cannot be used: no model at" in logged[0]

    api_store.activate_model(trained.record.id)
    choice = active.choice(imdb_small_pg)
    assert choice is not None and choice.planner == "learned" and choice.model_id == trained.record.id
    assert choice.cost_model == "cm1" and callable(choice.enumerator)
    cached = ActiveModel(api_store, ttl_s=3600)
    first = cached.record()
    assert first is not None and first.id == trained.record.id
    api_store.activate_model(broken.id)
    assert cached.record() == first  # within its TTL the store is not asked again...
    fresh = active.record()
    assert fresh is not None and fresh.id == broken.id  # ...without one, every call asks


# -- /v1/optimize -----------------------------------------------------------------


def test_optimize_plans_with_the_active_model_and_the_rewrite_returns_the_same_rows(
    trained: Trained, imdb_client: TestClient, imdb_small_pg: PostgresConnector, api_store: JobStore, job_dir: Path
) -> None:
    api_store.activate_model(trained.record.id)
    sql = _sql(job_dir, "29a")
    resp = imdb_client.post("/v1/optimize", headers=AUTH, json={"sql": sql, "model": "active", "compare": ["dpccp"]})
    assert resp.status_code == 200, resp.text
    body = resp.json()
    assert body["planner"] == "learned" and body["model_id"] == str(trained.record.id) and body["planner_note"] is None
    assert body["changed"] and body["cost_model"] == "cm1" and body["relations"] == 17
    # DPccp is exhaustive for cm1: the learned plan can match it, never beat it.
    assert body["costs"]["cm1"] >= body["compare"][0]["cost"] * (1 - 1e-9)
    assert _same_rows(imdb_small_pg, sql, body["sql"])

    by_id = imdb_client.post("/v1/optimize", headers=AUTH, json={"sql": sql, "model": str(trained.record.id)})
    assert by_id.status_code == 200 and by_id.json()["sql"] == body["sql"]
    explained = imdb_client.post("/v1/explain", headers=AUTH, json={"sql": sql, "model": "active"})
    assert explained.status_code == 200 and explained.json()["planner"] == "learned"
    plain = imdb_client.post("/v1/optimize", headers=AUTH, json={"sql": sql}).json()
    assert plain["planner"] == "dpccp" and plain["model_id"] is None


def test_optimize_falls_back_or_refuses_when_the_model_cannot_plan(
    trained: Trained, imdb_client: TestClient, api_store: JobStore, duck: DuckDBConnector, job_dir: Path, tmp_path: Path
) -> None:
    sql = _sql(job_dir, "10a")
    broken = api_store.add_model(
        model_id=uuid.uuid4(), job_id=None, workload="job", split="random", objective="cm1",
        path=str(tmp_path / "deleted"), metrics={},
    )  # fmt: skip
    api_store.activate_model(broken.id)
    resp = imdb_client.post("/v1/optimize", headers=AUTH, json={"sql": sql, "model": "active", "enumerator": "goo"})
    assert resp.status_code == 200, resp.text
    body = resp.json()
    assert body["planner"] == "goo" and body["model_id"] is None and body["changed"]
    assert body["planner_note"].startswith(f"the active model {broken.id} cannot be used: no model at")

    def problem(json: dict[str, str], via: TestClient = imdb_client, text: str = sql) -> tuple[int, str, str]:
        r = via.post("/v1/optimize", headers=AUTH, json={"sql": text, **json})
        errors = r.json()["errors"]
        return r.status_code, r.json()["detail"], errors[0]["field"] if errors else ""

    assert problem({"model": str(broken.id)})[::2] == (422, "body.model")
    assert "no model at" in problem({"model": str(broken.id)})[1]
    assert problem({"model": str(uuid.uuid4())})[::2] == (404, "body.model")
    status, detail, _ = problem({"model": "latest"})
    assert status == 422 and "model must be 'active' or a model id" in detail
    status, detail, field = problem({"model": str(trained.record.id), "cost_model": "cm2"})
    assert (status, field) == (422, "body.cost_model") and "trained for cost model 'cm1', not 'cm2'" in detail
    # A database whose schema is not the IMDB the model was trained on: refused, naming the model.
    duck.execute("CREATE TABLE title (id INTEGER, kind_id INTEGER)")
    other = "SELECT count(*) FROM title a, title b, title c WHERE a.id = b.id AND b.kind_id = c.kind_id"
    settings = Settings(backend="duckdb", api_token=TOKEN)
    with TestClient(create_app(ApiState(settings=settings, connector=duck, store=api_store))) as duck_client:
        status, detail, field = problem({"model": str(trained.record.id)}, duck_client, other)
    assert (status, field) == (422, "body.model") and "different schema/featurizer; refusing to load" in detail


# -- the proxy's rewriter -----------------------------------------------------------


def test_proxy_rewriter_plans_with_the_active_model_and_falls_back_to_its_enumerator(
    trained: Trained, imdb_small_pg: PostgresConnector, api_store: JobStore, job_dir: Path, tmp_path: Path
) -> None:
    from rlqopt.server.proxy.planning.rewriter import PlanQueryRewriter

    sql = _sql(job_dir, "29a")
    learned = load_planner(trained.path, imdb_small_pg).enumerator()
    expected = plan_query(sql, dialect="postgres", connector=imdb_small_pg, enumerator=learned).sql
    classical = plan_query(sql, dialect="postgres", connector=imdb_small_pg, enumerator="goo").sql
    assert expected != classical  # otherwise this test could not tell the two planners apart
    choose = ActiveModel(api_store, ttl_s=0).choice
    rewriter = PlanQueryRewriter(lambda _db: imdb_small_pg, dialect="postgres", enumerator="goo", choose=choose)
    api_store.activate_model(trained.record.id)
    outcome = rewriter.rewrite(sql, database="imdb")
    assert outcome.sql == expected and not outcome.fallback
    assert _same_rows(imdb_small_pg, sql, outcome.sql)
    broken = api_store.add_model(
        model_id=uuid.uuid4(), job_id=None, workload="job", split="random", objective="cm1",
        path=str(tmp_path / "deleted"), metrics={},
    )  # fmt: skip
    api_store.activate_model(broken.id)
    assert rewriter.rewrite(sql, database="imdb").sql == classical
