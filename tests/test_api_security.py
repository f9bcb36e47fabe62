"""Auth, input validation against the catalog, request limits, problem details, and the OpenAPI contract."""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Iterator
from typing import Any

import httpx
import psycopg
import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from rlqopt.connectors import Settings
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.server.api.app import create_app
from rlqopt.server.api.routers import cleaning as cleaning_router
from rlqopt.server.api.routers import models as models_router
from rlqopt.server.api.routers import ops as ops_router
from rlqopt.server.api.routers import optimizer as optimizer_router
from rlqopt.server.api.state import ApiState
from rlqopt.server.jobs.store import JobStore
from tests.api_support import AUTH, MAX_BODY, api_settings, api_store, client

__all__ = ["api_settings", "api_store", "client"]

INJECTION = 'name"; DROP TABLE x; --'


@pytest.fixture(scope="module")
def canary(pg: PostgresConnector) -> str:
    """A table named `x` that the injection attempts try to drop, and a small table to aim requests at."""
    pg.execute("DROP TABLE IF EXISTS x")
    pg.execute("CREATE TABLE x (id int)")
    pg.execute("INSERT INTO x VALUES (1), (2)")
    pg.execute("DROP TABLE IF EXISTS people")
    pg.execute("CREATE TABLE people (name text, city text, county text)")
    pg.execute("INSERT INTO people VALUES ('a', 'c1', 'k1'), ('b', 'c1', 'k2')")
    return "x"


def _jobs(store: JobStore) -> int:
    return sum(store.count_by_status().values())


def _assert_problem(resp: httpx.Response, status: int, field: str | None = None) -> dict[str, Any]:
    assert resp.status_code == status, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = resp.json()
    assert body["status"] == status and body["title"] and body["detail"]
    if field is not None:
        fields = [e["field"] for e in body["errors"]]
        assert field in fields, body
    return body


def _canary_intact(pg: PostgresConnector) -> None:
    assert pg.fetch("SELECT count(*) FROM x").rows == [(2,)]


def _operations(client: TestClient) -> list[tuple[str, str]]:
    """Every (method, path) the routers declare; the OpenAPI test checks the app serves each of them."""
    ops = []
    for module in (ops_router, optimizer_router, models_router, cleaning_router):
        for route in module.router.routes:
            assert isinstance(route, APIRoute)
            ops += [(m, route.path) for m in sorted(route.methods or ())]
    return ops


def test_healthz_needs_no_token(client: TestClient) -> None:
    resp = client.get("/healthz")
    assert resp.status_code == 200
    assert resp.json() == {"status": "ok", "engine": "postgres", "job_store": "ok"}


def test_every_other_endpoint_needs_the_token(client: TestClient) -> None:
    ops = _operations(client)
    assert len(ops) >= 15
    job = uuid.uuid4()
    for method, path in ops:
        if path == "/healthz":
            continue
        url = path.replace("{job_id}", str(job)).replace("{model_id}", str(job))
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic abc"}):
            resp = client.request(method, url, headers=headers, json={})
            _assert_problem(resp, 401)
            assert resp.headers["www-authenticate"] == "Bearer"


def test_unknown_table_is_rejected_before_anything_runs(
    client: TestClient, api_store: JobStore, pg: PostgresConnector, canary: str
) -> None:
    before = _jobs(api_store)
    spec = {"constraints": [{"fd": "city ⇒ county"}]}
    resp = client.post("/v1/cleaning/jobs", headers=AUTH, json={"table": "no_such_table", "spec": spec})
    _assert_problem(resp, 422, "body.table")
    resp = client.post(
        "/v1/optimize", headers=AUTH, json={"sql": "SELECT * FROM no_such_table a, x b WHERE a.id = b.id"}
    )
    _assert_problem(resp, 422, "body.sql")
    assert _jobs(api_store) == before


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (
            {"table": "people", "spec": {"constraints": [{"fd": f"{INJECTION} ⇒ county"}]}},
            "body.spec.constraints[0].fd",
        ),
        (
            {
                "table": "people",
                "spec": {
                    "constraints": [{"fd": "city ⇒ county"}],
                    "templates": [{"conditional_assign": {"target": INJECTION, "when": ["city"]}}],
                },
            },
            "body.spec.templates[0].conditional_assign",
        ),
        ({"table": INJECTION, "spec": {"constraints": [{"fd": "city ⇒ county"}]}}, "body.table"),
        (
            {"table": "people", "spec": {"constraints": [{"fd": "city ⇒ county"}]}, "output": {"table": INJECTION}},
            "body.output.table",
        ),
        (
            {"table": "people", "spec": {"constraints": [{"fd": "city ⇒ county"}]}, "block_by": INJECTION},
            "body.block_by",
        ),
        ({"table": "people", "spec": {"fd_file": "/etc/passwd"}}, "body.spec.fd_file"),
        ({"table": "people", "spec": {"constraints": [{"fd": "city ⇒ county"}]}, "k": 0}, "body.k"),
        ({"table": "people", "spec": {"constraints": [{"fd": "city county"}]}}, "body.spec.constraints[0].fd"),
    ],
)
def test_bad_cleaning_requests_name_the_field_and_run_nothing(
    client: TestClient, api_store: JobStore, pg: PostgresConnector, canary: str, body: dict[str, object], field: str
) -> None:
    before = _jobs(api_store)
    tables = set(pg.tables())
    _assert_problem(client.post("/v1/cleaning/jobs", headers=AUTH, json=body), 422, field)
    assert _jobs(api_store) == before
    assert set(pg.tables()) == tables
    _canary_intact(pg)


def test_a_spec_with_labels_is_accepted_and_its_label_columns_are_checked(
    client: TestClient, api_store: JobStore, canary: str
) -> None:
    """Labels name rows the submit does not read: only their columns (and row names) are checked there."""
    spec = {"constraints": [{"fd": "city ⇒ county"}], "labels": [{"row": 1, "county": "k1"}]}
    resp = client.post("/v1/cleaning/jobs", headers=AUTH, json={"table": "people", "spec": spec})
    assert resp.status_code == 202, resp.text
    before = _jobs(api_store)
    bad_column = {**spec, "labels": [{"row": 1, "nope": "k1"}]}
    body = _assert_problem(
        client.post("/v1/cleaning/jobs", headers=AUTH, json={"table": "people", "spec": bad_column}),
        422,
        "body.spec.labels[0].nope",
    )
    assert "unknown column 'nope'" in body["detail"]
    bad_row = {**spec, "labels": [{"row": "first", "county": "k1"}]}
    _assert_problem(
        client.post("/v1/cleaning/jobs", headers=AUTH, json={"table": "people", "spec": bad_row}),
        422,
        "body.spec.labels[0]",
    )
    by_key = {**spec, "key": "nope", "labels": [{"nope": "a", "county": "k1"}]}
    _assert_problem(
        client.post("/v1/cleaning/jobs", headers=AUTH, json={"table": "people", "spec": by_key}), 422, "body.spec.key"
    )
    assert _jobs(api_store) == before


def test_existing_output_table_is_a_conflict(client: TestClient, api_store: JobStore, canary: str) -> None:
    body = {"table": "people", "spec": {"constraints": [{"fd": "city ⇒ county"}]}, "output": {"table": "x"}}
    _assert_problem(client.post("/v1/cleaning/jobs", headers=AUTH, json=body), 409, "body.output.table")


@pytest.mark.parametrize(
    "sql",
    ["SELECT 1; DROP TABLE x", "DROP TABLE x", f"SELECT * FROM x WHERE id = 1; {INJECTION}", "DELETE FROM x"],
)
def test_optimize_accepts_only_one_select(client: TestClient, pg: PostgresConnector, canary: str, sql: str) -> None:
    _assert_problem(client.post("/v1/optimize", headers=AUTH, json={"sql": sql}), 422, "body.sql")
    _assert_problem(client.post("/v1/explain", headers=AUTH, json={"sql": sql}), 422, "body.sql")
    _canary_intact(pg)


def test_unknown_enumerator_and_cost_model_name_their_field(client: TestClient, canary: str) -> None:
    sql = "SELECT * FROM x a, x b, x c WHERE a.id = b.id AND b.id = c.id"
    resp = client.post("/v1/optimize", headers=AUTH, json={"sql": sql, "enumerator": "nope"})
    _assert_problem(resp, 422, "body.enumerator")
    resp = client.post("/v1/optimize", headers=AUTH, json={"sql": sql, "compare": ["dpccp", "nope"]})
    _assert_problem(resp, 422, "body.compare.1")
    resp = client.post("/v1/optimize", headers=AUTH, json={"sql": sql, "cost_model": "cm9"})
    _assert_problem(resp, 422, "body.cost_model")


def test_oversized_bodies_get_413_and_run_nothing(
    client: TestClient, api_store: JobStore, pg: PostgresConnector, canary: str
) -> None:
    before = _jobs(api_store)
    big = {"table": "people", "spec": {"constraints": [{"fd": "city ⇒ county"}], "pad": "x" * MAX_BODY}}
    _assert_problem(client.post("/v1/cleaning/jobs", headers=AUTH, json=big), 413)

    def chunks() -> Iterator[bytes]:
        yield b'{"sql": "SELECT 1 /*'
        for _ in range(MAX_BODY // 1024 + 1):
            yield b"x" * 1024
        yield b'*/"}'

    resp = client.post("/v1/optimize", headers={**AUTH, "Content-Type": "application/json"}, content=chunks())
    _assert_problem(resp, 413)
    assert _jobs(api_store) == before
    _canary_intact(pg)


def test_malformed_json_is_a_problem(client: TestClient) -> None:
    resp = client.post("/v1/optimize", headers={**AUTH, "Content-Type": "application/json"}, content=b"{not json")
    _assert_problem(resp, 422)


def test_unknown_job_is_404(client: TestClient) -> None:
    missing = uuid.uuid4()
    for url in (f"/v1/cleaning/jobs/{missing}", f"/v1/cleaning/jobs/{missing}/program", f"/v1/models/jobs/{missing}"):
        _assert_problem(client.get(url, headers=AUTH), 404, "job_id")
    _assert_problem(client.post(f"/v1/models/{missing}/activate", headers=AUTH), 404, "model_id")
    _assert_problem(client.get("/v1/cleaning/jobs/not-a-uuid", headers=AUTH), 422, "path.job_id")


def test_openapi_covers_every_endpoint_with_its_errors(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    paths = schema["paths"]
    for method, path in _operations(client):
        op = paths[path][method.lower()]
        codes = set(op["responses"])
        if path != "/healthz":
            assert "401" in codes, (method, path)
            assert op["responses"]["401"]["content"]["application/problem+json"], (method, path)
        if "requestBody" in op:
            assert {"413", "422"} <= codes, (method, path)
        if "{job_id}" in path or "{model_id}" in path:
            assert {"404", "422"} <= codes, (method, path)
        for code, response in op["responses"].items():
            if code.startswith(("4", "5")):  # every error is documented as what is really sent
                assert list(response["content"]) == ["application/problem+json"], (method, path, code)
    assert "ProblemDetail" in schema["components"]["schemas"]
    assert "HTTPValidationError" not in schema["components"]["schemas"]
    refs = set(re.findall(r"#/components/schemas/(\w+)", json.dumps(schema)))
    assert refs <= set(schema["components"]["schemas"]), "dangling $ref"


def test_metrics_in_prometheus_text_format(client: TestClient) -> None:
    client.get("/healthz")
    resp = client.get("/metrics", headers=AUTH)
    assert resp.status_code == 200 and resp.headers["content-type"].startswith("text/plain")
    text = resp.text
    assert "# TYPE rlqopt_http_requests_total counter" in text
    assert 'rlqopt_http_requests_total{method="GET",route="/healthz",status="200"}' in text
    assert "# TYPE rlqopt_jobs gauge" in text


def test_models_list_and_activate(client: TestClient, api_store: JobStore, pg_dsn: str) -> None:
    model_id = uuid.uuid4()
    api_store.add_model(
        model_id=model_id, job_id=None, workload="job", split="random", objective="cm1", path="/m", metrics={"gm": 1.2}
    )
    listed = client.get("/v1/models", headers=AUTH).json()
    assert [m["id"] for m in listed if m["id"] == str(model_id)] == [str(model_id)]
    resp = client.post(f"/v1/models/{model_id}/activate", headers=AUTH)
    assert resp.status_code == 200 and resp.json()["active"] is True
    with psycopg.connect(pg_dsn) as conn:
        assert conn.execute("SELECT model_id FROM rlqopt.active_model").fetchall() == [(model_id,)]


def test_reading_a_job_whose_worker_died_never_shows_running(
    client: TestClient, api_store: JobStore, pg_dsn: str
) -> None:
    """With no worker alive to reap it, the API's own read notices the stale lease and fails the job with the reason."""
    job_id = uuid.uuid4()
    payload = {"table": "people", "spec": {}, "output": {"mode": "new_table", "table": None}}
    api_store.enqueue("cleaning", payload, max_attempts=1, job_id=job_id)
    with psycopg.connect(pg_dsn, autocommit=True) as conn:  # claimed by a worker that then vanished
        conn.execute(
            "UPDATE rlqopt.jobs SET status = 'running', worker_id = 'gone', attempts = 1, "
            "heartbeat_at = now() - interval '1 hour' WHERE id = %s",
            [job_id],
        )
    view = client.get(f"/v1/cleaning/jobs/{job_id}", headers=AUTH).json()
    assert view["status"] == "failed" and "worker gone stopped heartbeating" in view["error"]


def test_sql_the_engine_rejects_is_a_422_with_its_message(client: TestClient, canary: str) -> None:
    resp = client.post("/v1/explain", headers=AUTH, json={"sql": "SELECT no_such_column FROM x"})
    body = _assert_problem(resp, 422, "body.sql")
    assert "no_such_column" in body["detail"]


def test_an_app_without_a_configured_token_refuses_everyone(
    pg: PostgresConnector, api_store: JobStore, pg_dsn: str
) -> None:
    app = create_app(
        ApiState(settings=Settings(backend="postgres", pg_dsn=pg_dsn, api_token=""), connector=pg, store=api_store)
    )
    with TestClient(app) as bare:
        for headers in ({}, {"Authorization": "Bearer "}, {"Authorization": "Bearer x"}):
            _assert_problem(bare.get("/v1/models", headers=headers), 401)
        assert bare.get("/healthz").status_code == 200
