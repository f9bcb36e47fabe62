"""Training a model as a durable job: POST /v1/models trains in a real worker, then list, activate and plan with it.

On PostgreSQL data the worker trains in a child process (which dies with a SIGKILLed worker); on
DuckDB it trains in-process on the worker's own connector, as under `rlqopt serve --backend duckdb`.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from rlqopt.connectors import Settings
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.server.api.app import create_app
from rlqopt.server.api.schemas.models import TrainRequest
from rlqopt.server.api.state import ApiState
from rlqopt.server.jobs.handlers import build_handlers
from rlqopt.server.jobs.store import JobStore
from rlqopt.server.jobs.worker import Worker
from rlqopt.workloads.tpch.queries import generate_queries
from tests.api_support import AUTH, TOKEN, WorkerProcess, api_store, process_gone, wait_for, wait_terminal
from tests.workload_fixtures import (
    TPCH_SF,
    imdb_small_files,
    imdb_small_pg,
    tpch_duck,
    tpch_files,
    tpch_pg,
)

__all__ = ["api_store", "imdb_small_files", "imdb_small_pg", "tpch_duck", "tpch_files", "tpch_pg"]

# Small enough to train in seconds on the sf 0.01 TPC-H fixture.
SMALL_TPCH = {"workload": "tpch", "sf": TPCH_SF, "train_queries": 12, "episodes": 1, "updates": 100, "seed": 3}


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("models")


@pytest.fixture(scope="module")
def imdb_client(imdb_small_pg: PostgresConnector, api_store: JobStore, models_dir: Path) -> Iterator[TestClient]:
    settings = Settings(backend="postgres", pg_dsn=imdb_small_pg.dsn, api_token=TOKEN, models_dir=models_dir)
    with TestClient(create_app(ApiState(settings=settings, connector=imdb_small_pg, store=api_store))) as c:
        yield c


def test_training_job_registers_a_model_that_can_be_activated(
    imdb_client: TestClient,
    imdb_small_pg: PostgresConnector,
    api_store: JobStore,
    pg_dsn: str,
    models_dir: Path,
    tmp_path: Path,
    job_dir: Path,  # `rlqopt train` reads the JOB queries from there: skip when they are absent
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("RLQOPT_MODELS_DIR", str(models_dir))  # read by the worker's Settings
    worker = WorkerProcess(imdb_small_pg.dsn, tmp_path / "worker.log", jobs_dsn=pg_dsn)
    try:
        body = {"objective": "cm2", "train_queries": 4, "episodes": 1, "updates": 40, "seed": 3}
        resp = imdb_client.post("/v1/models", headers=AUTH, json=body)
        assert resp.status_code == 202, resp.text
        job_id = uuid.UUID(resp.headers["location"].rsplit("/", 1)[1])
        job = wait_terminal(api_store, job_id, timeout_s=240, worker=worker)
        assert job.status == "succeeded", (job.error, worker.output()[-3000:])
    finally:
        worker.stop()
    view = imdb_client.get(f"/v1/models/jobs/{job_id}", headers=AUTH).json()
    assert view["status"] == "succeeded" and view["result"]["model_id"] == str(job_id)
    model_path = Path(view["result"]["path"])
    assert model_path.parent == models_dir and (model_path / "manifest.json").is_file()

    listed = {m["id"]: m for m in imdb_client.get("/v1/models", headers=AUTH).json()}
    model = listed[str(job_id)]
    assert model["objective"] == "cm2" and model["workload"] == "job" and model["active"] is False
    metrics = model["metrics"]
    assert metrics["train_queries"] == 4 and metrics["test_queries"] > 0
    # (That training improves held-out plans is test_learned_dq's: 40 updates here only exercise the job.)
    assert set(metrics) >= {"heldout_geomean_vs_dpccp", "heldout_max_vs_dpccp"}
    events = api_store.events_after(job_id)
    kinds = [e.kind for e in events]
    assert kinds[0] == "queued" and kinds[-1] == "succeeded" and "progress" in kinds
    phases = [e.data.get("phase") for e in events if e.kind == "phase"]
    assert phases[0] == "training" and {"statistics", "training", "held-out evaluation"} <= set(phases)

    activated = imdb_client.post(f"/v1/models/{job_id}/activate", headers=AUTH).json()
    assert activated["active"] is True
    active = api_store.active_model()
    assert active is not None and active.id == job_id and active.path == str(model_path)


def test_unsupported_training_options_are_rejected(imdb_client: TestClient) -> None:
    for body, field in (
        ({"objective": "fastest"}, "body.objective"),
        ({"objective": "cm2", "cost_model": "cm1"}, "body.cost_model"),
        ({"objective": "cm1", "latency": {"repeats": 1}}, "body.latency"),
        ({"objective": "latency", "latency": {"timeout_s": 0}}, "body.latency.timeout_s"),
        ({"workload": "tpcds"}, "body.workload"),
        ({"updates": 1}, "body.updates"),
        ({"bogus": 1}, "body.bogus"),
    ):
        resp = imdb_client.post("/v1/models", headers=AUTH, json=body)
        assert resp.status_code == 422
        assert field in [e["field"] for e in resp.json()["errors"]], resp.json()


@contextmanager
def _duck_service(conn: DuckDBConnector, store: JobStore, models_dir: Path) -> Iterator[TestClient]:
    """The API and a worker thread sharing one DuckDB connector, as `rlqopt serve --backend duckdb` runs them."""
    settings = Settings(backend="duckdb", duckdb_path=conn.path, api_token=TOKEN, models_dir=models_dir)
    worker = Worker(store, build_handlers(conn, store, settings), heartbeat_s=0.2, stale_after_s=5.0, poll_s=0.1)
    thread = threading.Thread(target=worker.run_forever, daemon=True, name="test-worker")
    thread.start()
    try:
        with TestClient(create_app(ApiState(settings=settings, connector=conn, store=store))) as client:
            yield client
    finally:
        worker.stop()
        thread.join(timeout=30)


def test_tpch_latency_model_trained_on_duckdb_plans_optimize_requests(
    tpch_duck: DuckDBConnector, api_store: JobStore, tmp_path: Path
) -> None:
    """API -> in-process worker on DuckDB -> model registered with latency metrics -> activate -> /v1/optimize."""
    with _duck_service(tpch_duck, api_store, tmp_path) as client:
        latency = {"rounds": 1, "plans_per_query": 2, "repeats": 1, "updates": 50, "timeout_s": 5}
        body = {**SMALL_TPCH, "objective": "latency", "cost_model": "cm1", "latency": latency}
        resp = client.post("/v1/models", headers=AUTH, json=body)
        assert resp.status_code == 202, resp.text
        job_id = uuid.UUID(resp.json()["id"])
        job = wait_terminal(api_store, job_id, timeout_s=240)
        assert job.status == "succeeded", job.error

        listed = {m["id"]: m for m in client.get("/v1/models", headers=AUTH).json()}
        model = listed[str(job_id)]
        assert model["objective"] == "latency" and model["workload"] == "tpch"
        metrics = model["metrics"]
        assert metrics["latency_pretrain_cost_model"] == "cm1" and metrics["latency_plans_executed"] >= 12
        assert metrics["latency_test_queries"] == metrics["test_queries"] > 0
        for key in ("heldout_latency_geomean_vs_native", "heldout_latency_geomean_vs_cost_model"):
            assert 0 < metrics[key] < float("inf")
        phases = {e.data.get("phase") for e in api_store.events_after(job_id) if e.kind == "phase"}
        assert {"latency: execute plans and fine-tune", "latency: held-out executions"} <= phases

        assert client.post(f"/v1/models/{job_id}/activate", headers=AUTH).json()["active"] is True
        sql = next(generate_queries(1, 11, sf=TPCH_SF, dialect="duckdb", templates_used=(5,))).sql
        resp = client.post("/v1/optimize", headers=AUTH, json={"sql": sql, "model": "active"})
        assert resp.status_code == 200, resp.text
        planned = resp.json()
        assert planned["planner"] == "learned" and planned["model_id"] == str(job_id) and planned["changed"]
        original = sorted(tpch_duck.fetch(sql).rows, key=repr)
        assert original and sorted(tpch_duck.run_with_join_order(planned["sql"]).rows, key=repr) == original


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states from /proc")
def test_sigkilled_worker_takes_its_training_child_with_it(
    tpch_pg: PostgresConnector, api_store: JobStore, pg_dsn: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RLQOPT_MODELS_DIR", str(tmp_path / "models"))
    payload = TrainRequest.model_validate({**SMALL_TPCH, "updates": 200_000}).model_dump()  # minutes of training
    job = api_store.enqueue("training", payload, max_attempts=1)
    worker = WorkerProcess(tpch_pg.dsn, tmp_path / "worker.log", jobs_dsn=pg_dsn)
    try:

        def training_child() -> int | None:
            events = api_store.events_after(job.id)
            pids = [e.data["pid"] for e in events if e.kind == "phase" and "pid" in e.data]
            busy = any(e.kind == "progress" and e.data.get("phase") == "training" for e in events)
            return pids[0] if pids and busy else None

        pid = wait_for(training_child, timeout_s=120, what="the training child to start its gradient steps")
        assert not process_gone(pid)
        worker.kill()
        wait_for(lambda: process_gone(pid), timeout_s=10, what=f"training child {pid} to die with its worker")
    finally:
        worker.stop()
    settings = Settings(backend="postgres", pg_dsn=tpch_pg.dsn, api_token=TOKEN, jobs_stale_after_s=2.0)
    with TestClient(create_app(ApiState(settings=settings, connector=tpch_pg, store=api_store))) as client:

        def reaped() -> dict[str, Any] | None:
            view: dict[str, Any] = client.get(f"/v1/models/jobs/{job.id}", headers=AUTH).json()
            return view if view["status"] != "running" else None

        view = wait_for(reaped, timeout_s=15, what="the dead worker's job to be reaped", poll_s=0.5)
    assert view["status"] == "failed" and "stopped heartbeating" in view["error"], view
    assert not (tmp_path / "models" / f"dq-{job.id}" / "manifest.json").exists()


def test_cancel_stops_an_in_process_duckdb_training_at_its_next_step(
    tpch_duck: DuckDBConnector, api_store: JobStore, tmp_path: Path
) -> None:
    with _duck_service(tpch_duck, api_store, tmp_path) as client:
        job_id = client.post("/v1/models", headers=AUTH, json={**SMALL_TPCH, "updates": 200_000}).json()["id"]

        def training() -> bool:
            events = api_store.events_after(uuid.UUID(job_id))
            return any(e.kind == "progress" and e.data.get("phase") == "training" for e in events)

        wait_for(training, timeout_s=120, what="gradient steps to start")
        assert client.post(f"/v1/models/jobs/{job_id}/cancel", headers=AUTH).status_code == 200
        job = wait_terminal(api_store, uuid.UUID(job_id), timeout_s=30)
    assert job.status == "cancelled" and job.error == "cancelled on request"
    assert not (tmp_path / f"dq-{job_id}").exists()  # nothing is saved from a stopped training
