"""A user's own workload, end to end on both engines: import -> train -> plan -> rewrite, by the CLI and by the API.

The database is a generated user schema (`workloads.generated`) with mixed-case names, created quoted and
unquoted, and its join queries spell them as a user would. Every query of the workload must be imported as
reorderable, a model must train on it, and each query's rewrite by that model must return the original's
full result.
"""

from __future__ import annotations

import math
import shutil
import threading
import uuid
from collections import Counter
from collections.abc import Iterator
from decimal import Decimal
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from rlqopt.connectors import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.connectors.settings import Settings
from rlqopt.server.api.app import create_app
from rlqopt.server.api.state import ApiState
from rlqopt.server.cli import app
from rlqopt.server.jobs.handlers import build_handlers
from rlqopt.server.jobs.migrate import migrate
from rlqopt.server.jobs.store import JobStore
from rlqopt.server.jobs.worker import Worker
from rlqopt.server.workloads.importing import split_statements
from rlqopt.server.workloads.store import WorkloadStore
from rlqopt.workloads.generated import GeneratedWorkload, generate_database
from tests.api_support import AUTH, TOKEN, wait_terminal

SEED, SCALE = 3, 0.004
TRAIN = ["--updates", "60", "--episodes", "1", "--refine-rounds", "0", "--hidden", "16", "--split", "none"]


def _rows(conn: Connector, sql: str, *, forced: bool = False) -> Counter[tuple[Any, ...]]:
    """A result as a multiset, floats rounded: a join reorder changes float summation order and nothing else."""

    def norm(v: object) -> object:
        return round(float(v), 6) if isinstance(v, float | Decimal) and math.isfinite(float(v)) else v

    rows = conn.run_with_join_order(sql).rows if forced else conn.fetch(sql).rows
    return Counter(tuple(norm(v) for v in r) for r in rows)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("user-workload")


@pytest.fixture(scope="module")
def jobs(pg_dsn: str) -> str:
    migrate(pg_dsn)
    return pg_dsn


@pytest.fixture(scope="module")
def pg_user(files: Path, pg_server_dsn: str) -> Iterator[tuple[PostgresConnector, GeneratedWorkload]]:
    with scratch_database(pg_server_dsn, "userwl") as dsn:
        conn = PostgresConnector(dsn)
        try:
            yield conn, generate_database(conn, SEED, SCALE, cache_dir=files)
        finally:
            conn.close()


@pytest.fixture(scope="module")
def duck_user(files: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, GeneratedWorkload]]:
    path = tmp_path_factory.mktemp("user-duck") / "user.duckdb"
    conn = DuckDBConnector(path)
    try:
        generated = generate_database(conn, SEED, SCALE, cache_dir=files)
        conn.execute("CHECKPOINT")
    finally:
        conn.close()  # the CLI opens the file itself: DuckDB lets one process hold it
    yield path, generated


def _engine_args(engine: str, pg_user: Any, duck_user: Any) -> tuple[list[str], GeneratedWorkload]:
    if engine == "postgres":
        conn, generated = pg_user
        return ["--dsn", conn.dsn], generated
    path, generated = duck_user
    return ["--database", str(path)], generated


@pytest.mark.parametrize("engine", ["postgres", "duckdb"])
def test_cli_imports_trains_and_plans_every_query_of_a_mixed_case_workload(
    engine: str, pg_user: Any, duck_user: Any, jobs: str, tmp_path: Path
) -> None:
    engine_args, generated = _engine_args(engine, pg_user, duck_user)
    name = f"user-{engine}-{uuid.uuid4().hex[:6]}"
    queries = tmp_path / "queries.sql"
    queries.write_text(generated.statements())
    runner = CliRunner(env={"COLUMNS": "250"})  # tables wide enough to hold the names unwrapped
    imported = runner.invoke(app, ["workload", "import", name, "--queries", str(queries), *engine_args,
                                   "--jobs-dsn", jobs])  # fmt: skip
    assert imported.exit_code == 0, imported.output
    n, said = len(generated.queries), " ".join(imported.output.split())  # rich wraps long lines
    assert f"{n} queries" in said and f"({n} reorderable)" in said, said
    listed = runner.invoke(app, ["workload", "list", "--jobs-dsn", jobs])
    assert listed.exit_code == 0 and name in listed.output
    shown = runner.invoke(app, ["workload", "show", name, "--jobs-dsn", jobs])
    assert shown.exit_code == 0 and "q0001" in shown.output

    model = tmp_path / "model"
    trained = runner.invoke(app, ["train", "--workload", name, *TRAIN, *engine_args, "--jobs-dsn", jobs,
                                  "--out", str(model)])  # fmt: skip
    assert trained.exit_code == 0, trained.output
    assert "train_geomean_vs_dpccp" in trained.output and (model / "manifest.json").is_file()

    conn: Connector = pg_user[0] if engine == "postgres" else DuckDBConnector(duck_user[0], read_only=True)
    try:
        for sql in split_statements(generated.statements(), conn.dialect):
            planned = runner.invoke(app, ["plan", sql, "--model", str(model), *engine_args])
            assert planned.exit_code == 0, (sql, planned.output)
            rewrite = planned.output.rsplit("\n}\n", 1)[1].strip()
            assert _rows(conn, rewrite, forced=True) == _rows(conn, sql), sql
    finally:
        if engine == "duckdb":
            conn.close()


def test_training_on_a_workload_taken_on_another_schema_is_refused(
    pg_user: Any, duck_user: Any, jobs: str, tmp_path: Path
) -> None:
    """A workload remembers its schema: trained against a database whose tables differ, it is refused."""
    conn, generated = pg_user
    store = WorkloadStore(jobs)
    name = f"moved-{uuid.uuid4().hex[:6]}"
    try:
        from rlqopt.server.workloads.importing import numbered

        store.import_workload(name, numbered(split_statements(generated.statements(), "postgres")),
                              dialect="postgres", database="elsewhere", schema_fingerprint="0123456789abcdef")
    finally:
        store.close()
    refused = CliRunner().invoke(app, ["train", "--workload", name, *TRAIN, "--dsn", conn.dsn, "--jobs-dsn", jobs])
    assert refused.exit_code == 2 and "changed shape" in refused.output


@pytest.fixture
def api_on(pg_user: Any, duck_user: Any, jobs: str, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[
    tuple[TestClient, Connector, GeneratedWorkload, JobStore]
]:  # fmt: skip
    """The API and a worker thread on one engine's connector, as `rlqopt serve` runs them."""
    engine = request.param
    if engine == "postgres":
        conn, generated = pg_user
        settings = Settings(backend="postgres", pg_dsn=conn.dsn, jobs_dsn=jobs, api_token=TOKEN,
                            models_dir=tmp_path)  # fmt: skip
    else:
        source, generated = duck_user
        path = tmp_path / "api.duckdb"  # the CLI tests held the file read-only in this process: DuckDB wants one mode
        shutil.copy(source, path)
        conn = DuckDBConnector(path)
        settings = Settings(backend="duckdb", duckdb_path=path, jobs_dsn=jobs, api_token=TOKEN, models_dir=tmp_path)
    store = JobStore(jobs)
    worker = Worker(store, build_handlers(conn, store, settings), heartbeat_s=0.2, stale_after_s=5.0, poll_s=0.1)
    thread = threading.Thread(target=worker.run_forever, daemon=True, name="user-workload-worker")
    thread.start()
    try:
        with TestClient(create_app(ApiState(settings=settings, connector=conn, store=store))) as client:
            yield client, conn, generated, store
    finally:
        worker.stop()
        thread.join(timeout=30)
        store.close()
        if engine == "duckdb":
            conn.close()


@pytest.mark.parametrize("api_on", ["postgres", "duckdb"], indirect=True)
def test_api_imports_trains_and_optimizes_every_query_of_a_mixed_case_workload(
    api_on: tuple[TestClient, Connector, GeneratedWorkload, JobStore],
) -> None:
    client, conn, generated, store = api_on
    name = f"api-{conn.dialect}-{uuid.uuid4().hex[:6]}"
    resp = client.post("/v1/workloads", headers=AUTH, json={"name": name, "sql": generated.statements()})
    assert resp.status_code == 201, resp.text
    body = resp.json()
    assert body["queries"] == len(generated.queries) == body["reorderable"], body
    assert name in {w["name"] for w in client.get("/v1/workloads", headers=AUTH).json()}

    train = {"workload": name, "objective": "cm1", "split": "none", "episodes": 1, "updates": 60, "seed": 1}
    resp = client.post("/v1/models", headers=AUTH, json=train)
    assert resp.status_code == 202, resp.text
    job_id = uuid.UUID(resp.json()["id"])
    job = wait_terminal(store, job_id, timeout_s=300)
    assert job.status == "succeeded", job.error
    assert client.post(f"/v1/models/{job_id}/activate", headers=AUTH).json()["active"] is True

    for sql in split_statements(generated.statements(), conn.dialect):
        resp = client.post("/v1/optimize", headers=AUTH, json={"sql": sql, "model": "active"})
        assert resp.status_code == 200, (sql, resp.text)
        planned = resp.json()
        assert planned["planner"] == "learned" and planned["changed"], planned
        assert _rows(conn, planned["sql"], forced=True) == _rows(conn, sql), sql
    detail = client.get(f"/v1/workloads/{name}", headers=AUTH).json()
    assert len(detail["query_list"]) == len(generated.queries)


@pytest.mark.parametrize("api_on", ["postgres"], indirect=True)
def test_an_unknown_workload_is_a_422_on_the_api(
    api_on: tuple[TestClient, Connector, GeneratedWorkload, JobStore],
) -> None:
    client = api_on[0]
    resp = client.post("/v1/models", headers=AUTH, json={"workload": "nowhere-to-be-found"})
    assert resp.status_code == 422 and "body.workload" in [e["field"] for e in resp.json()["errors"]]
