"""A cleaning job submitted over HTTP with `parallel: {"workers": 2}`: a real `rlqopt worker` searches on a
local Ray instance, the events stream the search's progress, and the job writes the serial search's program."""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable
from typing import Any

import pytest
from fastapi.testclient import TestClient

from rlqopt.cleaning import optimise, parse_spec, search
from rlqopt.cleaning.synthetic import dirty_table
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.connectors.scaleout import ray_available
from rlqopt.server.jobs.store import JobStore
from tests.api_support import AUTH, WorkerProcess, api_settings, api_store, client, start_worker, wait_terminal
from tests.test_api_cleaning import _submit

__all__ = ["api_settings", "api_store", "client", "start_worker"]

pytestmark = pytest.mark.skipif(not ray_available(), reason="ray is not installed (the `distributed` extra)")


def _events(client: TestClient, job_id: uuid.UUID) -> list[tuple[str, dict[str, Any]]]:
    """The job's event stream until it ends; blocks without an event (keep-alives while Ray starts) skipped."""
    with client.stream("GET", f"/v1/cleaning/jobs/{job_id}/events", headers=AUTH) as resp:
        assert resp.status_code == 200
        text = "".join(resp.iter_text())
    out = []
    for block in text.strip().split("\n\n"):
        fields = dict(line.split(": ", 1) for line in block.splitlines() if ": " in line and not line.startswith(":"))
        if "event" in fields:
            out.append((fields["event"], json.loads(fields["data"])))
    return out


def test_parallel_job_streams_progress_and_writes_the_serial_program(
    client: TestClient,
    api_store: JobStore,
    pg: PostgresConnector,
    start_worker: Callable[[], WorkerProcess],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    table = dirty_table(entities=40, rows_per_entity=6, attributes=2, error_rate=0.06, seed=2)
    pg.execute("DROP TABLE IF EXISTS par_dirty")
    pg.load_df("par_dirty", table.dirty)
    monkeypatch.setenv("RLQOPT_PARALLEL_MIN_ROWS", "0")  # the worker inherits it: this small table goes to Ray
    monkeypatch.setenv("RLQOPT_PARALLEL_MIN_SHARE", "0")  # and stays there, however cheap its blocks
    worker = start_worker()
    spec = {"constraints": [{"fd": f} for f in table.fds()]}
    job_id = _submit(client, {"table": "par_dirty", "spec": spec, "parallel": {"workers": 2}})
    events = _events(client, job_id)
    job = wait_terminal(api_store, job_id, timeout_s=600, worker=worker)
    assert job.status == "succeeded", (job.error, worker.output()[-3000:])
    result = job.result
    assert result is not None
    searching = [data for kind, data in events if kind == "phase" and data.get("phase") == "searching"]
    assert searching and searching[0]["workers_requested"] == 2
    assert result["workers"] == 2  # searched on Ray, not the serial fallback
    assert result["workers_from_block"] == 0
    progress = [data for kind, data in events if kind == "progress"]
    assert 0 < len(progress) <= result["blocks"]
    df = pg.fetch_df("SELECT * FROM par_dirty")
    bound = parse_spec(spec).bind(df)
    expected = optimise(search(df, bound.quality, bound.templates, bound.config).program, df)
    assert result["program"] == {"steps": [s.to_dict() for s in expected.steps]}
