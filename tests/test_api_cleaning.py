"""Cleaning jobs end to end: HTTP submission, a real `rlqopt worker` process, the hospital dataset on Postgres.

The worker is killed with SIGKILL mid-search in one test, and a second worker must finish the job:
nothing stays "running", and the source table never changes.
"""

from __future__ import annotations

import hashlib
import json
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from fastapi.testclient import TestClient

from rlqopt.cleaning.program import Program
from rlqopt.cleaning.quality import parse_fd
from rlqopt.connectors import quote_ident
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.server.jobs.store import JobStore
from tests.api_support import (
    AUTH,
    WorkerProcess,
    api_settings,
    api_store,
    client,
    start_worker,
    wait_for,
    wait_terminal,
)

__all__ = ["api_settings", "api_store", "client", "start_worker"]

FD_LINES: list[str] = []


@pytest.fixture(scope="module")
def hospital(pg: PostgresConnector, hospital_dir: Path) -> pd.DataFrame:
    """The dirty hospital table, loaded as text columns (the dataset encodes missing values as 'empty')."""
    df = pd.read_csv(hospital_dir / "dirty.csv", dtype=str, keep_default_na=False)
    pg.execute("DROP TABLE IF EXISTS hospital")
    pg.load_df("hospital", df)
    FD_LINES[:] = [line.strip() for line in (hospital_dir / "fd_rules.txt").read_text().splitlines() if line.strip()]
    return df


def _checksum(pg: PostgresConnector, table: str) -> str:
    rows = pg.fetch(f"SELECT * FROM {quote_ident(table)}").rows
    return hashlib.sha256(repr(sorted(rows, key=repr)).encode()).hexdigest()


def _spec(n_fds: int) -> dict[str, Any]:
    """The first `n_fds` hospital FDs; templates are derived from them (conditional assignment per FD)."""
    return {"constraints": [{"fd": line} for line in FD_LINES[:n_fds]]}


def _submit(client: TestClient, body: dict[str, Any]) -> uuid.UUID:
    resp = client.post("/v1/cleaning/jobs", headers=AUTH, json=body)
    assert resp.status_code == 202, resp.text
    location = resp.headers["location"]
    assert location == resp.json()["location"] and location.startswith("/v1/cleaning/jobs/")
    return uuid.UUID(location.rsplit("/", 1)[1])


def _sse(client: TestClient, job_id: uuid.UUID) -> list[tuple[str, dict[str, Any]]]:
    with client.stream("GET", f"/v1/cleaning/jobs/{job_id}/events", headers=AUTH) as resp:
        assert resp.status_code == 200 and resp.headers["content-type"].startswith("text/event-stream")
        text = "".join(resp.iter_text())
    events = []
    for block in text.strip().split("\n\n"):
        fields = dict(line.split(": ", 1) for line in block.splitlines() if not line.startswith(":"))
        events.append((fields["event"], json.loads(fields["data"])))
    return events


def _fd_violations(pg: PostgresConnector, table: str) -> float:
    total = 0.0
    for line in FD_LINES:
        count = parse_fd(line).count_in(pg, table)
        assert count is not None
        total += count
    return total


def test_hospital_job_completes_and_writes_a_cleaned_copy(
    client: TestClient,
    api_store: JobStore,
    pg: PostgresConnector,
    hospital: pd.DataFrame,
    start_worker: Callable[[], WorkerProcess],
) -> None:
    source_before = _checksum(pg, "hospital")
    worker = start_worker()
    job_id = _submit(client, {"table": "hospital", "spec": _spec(4), "k": 3})
    job = wait_terminal(api_store, job_id, timeout_s=120, worker=worker)
    assert job.status == "succeeded", (job.error, worker.output()[-3000:])

    view = client.get(f"/v1/cleaning/jobs/{job_id}", headers=AUTH).json()
    assert view["status"] == "succeeded" and view["attempts"] == 1 and view["error"] is None
    assert view["quality_after"] > view["quality_before"]
    before, after = view["engine_scores_before"], view["engine_scores_after"]
    assert set(before) == set(after) == set(FD_LINES[:4])
    assert all(after[fd] >= before[fd] for fd in before) and sum(after.values()) > sum(before.values())
    output = view["output_table"]
    assert output == f"hospital_clean_{job_id.hex[:8]}" and view["mode"] == "new_table"

    program = client.get(f"/v1/cleaning/jobs/{job_id}/program", headers=AUTH).json()
    assert program["applied"] is True and program["dialect"] == "postgres"
    assert program["text"].startswith("  1.") and len(program["program"]["steps"]) > 0
    assert program["sql"] and all(s.startswith(("UPDATE", "DELETE")) for s in program["sql"])

    # The output table is exactly the program applied to the source in pandas, and it violates the FDs less.
    expected = Program.from_json(program["program"]).apply(hospital)
    got = pg.fetch_df(f"SELECT * FROM {quote_ident(output)}")
    key = list(hospital.columns)
    assert sorted(map(tuple, got[key].astype(str).to_numpy())) == sorted(
        map(tuple, expected[key].astype(str).to_numpy())
    )
    assert _fd_violations(pg, output) < _fd_violations(pg, "hospital")
    assert _checksum(pg, "hospital") == source_before

    events = _sse(client, job_id)
    kinds = [k for k, _ in events]
    assert kinds[0] == "queued" and kinds[-1] == "succeeded"
    assert kinds.count("progress") >= 2
    progress = [d for k, d in events if k == "progress"]
    assert all(0 <= d["score"] <= 1 and d["block"] >= 1 for d in progress)
    # Resuming from a Last-Event-ID skips what was already seen.
    with client.stream(
        "GET", f"/v1/cleaning/jobs/{job_id}/events", headers={**AUTH, "Last-Event-ID": "999999999999"}
    ) as resp:
        assert "".join(resp.iter_text()) == ""


def test_killed_worker_mid_job_is_recovered_without_touching_the_source(
    client: TestClient,
    api_store: JobStore,
    pg: PostgresConnector,
    hospital: pd.DataFrame,
    start_worker: Callable[[], WorkerProcess],
) -> None:
    source_before = _checksum(pg, "hospital")
    first = start_worker()
    job_id = _submit(client, {"table": "hospital", "spec": _spec(6), "k": 3})

    def searching() -> bool:
        return len([e for e in api_store.events_after(job_id) if e.kind == "progress"]) >= 3

    wait_for(searching, timeout_s=90, what="the search to report progress")
    first.kill()
    job = api_store.get(job_id)
    assert job is not None and job.status == "running"  # the dead worker's lease still looks live ...
    assert job.checkpoint is None  # ... and it died before applying anything
    tables_after_kill = set(pg.tables())
    assert f"hospital_clean_{job_id.hex[:8]}" not in tables_after_kill

    second = start_worker()  # reaps the stale lease once it is older than --stale-after, then reruns the job
    job = wait_terminal(api_store, job_id, timeout_s=150, worker=second)
    assert job.status == "succeeded", (job.error, second.output()[-3000:])
    assert job.attempts == 2
    kinds = [e.kind for e in api_store.events_after(job_id)]
    assert "requeued" in kinds and kinds[-1] == "succeeded"
    requeued = next(e for e in api_store.events_after(job_id) if e.kind == "requeued")
    assert "stopped heartbeating" in requeued.data["error"]
    assert _checksum(pg, "hospital") == source_before
    output = job.payload["output_table"]
    assert pg.fetch(f"SELECT count(*) FROM {quote_ident(output)}").rows[0][0] == len(hospital)
    assert not [j for j in api_store.list_jobs("cleaning") if j.status == "running"]


def test_in_place_job_keeps_a_backup_until_acknowledged(
    client: TestClient,
    api_store: JobStore,
    pg: PostgresConnector,
    hospital: pd.DataFrame,
    start_worker: Callable[[], WorkerProcess],
) -> None:
    pg.execute("DROP TABLE IF EXISTS hospital_inplace")
    pg.execute("CREATE TABLE hospital_inplace AS SELECT * FROM hospital")
    original = _checksum(pg, "hospital_inplace")
    worker = start_worker()
    job_id = _submit(client, {"table": "hospital_inplace", "spec": _spec(2), "output": {"mode": "in_place"}})
    job = wait_terminal(api_store, job_id, timeout_s=120, worker=worker)
    assert job.status == "succeeded", job.error
    view = client.get(f"/v1/cleaning/jobs/{job_id}", headers=AUTH).json()
    backup = view["backup_table"]
    assert view["output_table"] and backup == f"hospital_inplace_backup_{job_id.hex[:8]}"
    assert _checksum(pg, backup) == original
    assert _checksum(pg, "hospital_inplace") != original
    resp = client.post(f"/v1/cleaning/jobs/{job_id}/acknowledge", headers=AUTH)
    assert resp.status_code == 200 and resp.json()["acknowledged_at"] is not None
    assert backup not in pg.tables()


def test_cancel_stops_the_search_and_applies_nothing(
    client: TestClient,
    api_store: JobStore,
    pg: PostgresConnector,
    hospital: pd.DataFrame,
    start_worker: Callable[[], WorkerProcess],
) -> None:
    worker = start_worker()
    job_id = _submit(client, {"table": "hospital", "spec": _spec(len(FD_LINES)), "k": 3})
    wait_for(
        lambda: any(e.kind == "progress" for e in api_store.events_after(job_id)),
        timeout_s=90,
        what="the search to start",
    )
    resp = client.post(f"/v1/cleaning/jobs/{job_id}/cancel", headers=AUTH)
    assert resp.status_code == 200 and resp.json()["cancel_requested"] is True
    job = wait_terminal(api_store, job_id, timeout_s=30, worker=worker)
    assert job.status == "cancelled" and job.error == "cancelled on request"
    assert f"hospital_clean_{job_id.hex[:8]}" not in pg.tables()
    program = client.get(f"/v1/cleaning/jobs/{job_id}/program", headers=AUTH).json()
    assert program["applied"] is False and program["sql"] == []
    # A finished job cannot be cancelled or acknowledged again.
    assert client.post(f"/v1/cleaning/jobs/{job_id}/cancel", headers=AUTH).status_code == 409
    assert client.post(f"/v1/cleaning/jobs/{job_id}/acknowledge", headers=AUTH).status_code == 409
