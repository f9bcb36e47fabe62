"""Training a model as a durable job: POST /v1/models runs `rlqopt train` in a real worker, then list and activate."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from connectors import Settings
from connectors.postgres import PostgresConnector
from server.api.app import create_app
from server.api.state import ApiState
from server.jobs.store import JobStore
from tests.api_support import AUTH, TOKEN, WorkerProcess, api_store, wait_terminal
from tests.workload_fixtures import imdb_small_files, imdb_small_pg

__all__ = ["api_store", "imdb_small_files", "imdb_small_pg"]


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
    # Held-out cost relative to exhaustive DPccp under the same model: a ratio, never below 1.
    assert metrics["heldout_geomean_vs_dpccp"] >= 1.0 - 1e-9
    events = [e.kind for e in api_store.events_after(job_id)]
    assert events[0] == "queued" and events[-1] == "succeeded" and "output" in events

    activated = imdb_client.post(f"/v1/models/{job_id}/activate", headers=AUTH).json()
    assert activated["active"] is True
    active = api_store.active_model()
    assert active is not None and active.id == job_id and active.path == str(model_path)


def test_unsupported_training_options_are_rejected(imdb_client: TestClient) -> None:
    for body, field in (
        ({"objective": "latency"}, "body.objective"),
        ({"workload": "tpcds"}, "body.workload"),
        ({"updates": 1}, "body.updates"),
        ({"bogus": 1}, "body.bogus"),
    ):
        resp = imdb_client.post("/v1/models", headers=AUTH, json=body)
        assert resp.status_code == 422
        assert field in [e["field"] for e in resp.json()["errors"]], resp.json()
