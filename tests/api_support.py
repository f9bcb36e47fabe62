"""Fixtures and helpers shared by the HTTP API tests: an app on the session's Postgres, and real worker processes.

Imported by the tests/test_api_*.py modules (fixtures are picked up from the module namespace).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from rlqopt.connectors import Settings
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.connectors.settings import REPO_ROOT
from rlqopt.server.api.app import create_app
from rlqopt.server.api.state import ApiState
from rlqopt.server.jobs.migrate import migrate
from rlqopt.server.jobs.store import Job, JobStore

TOKEN = "test-token-" + uuid.uuid4().hex[:8]
AUTH = {"Authorization": f"Bearer {TOKEN}"}
MAX_BODY = 64 * 1024


@pytest.fixture(scope="session")
def api_store(pg_dsn: str) -> Iterator[JobStore]:
    migrate(pg_dsn)
    store = JobStore(pg_dsn)
    yield store
    store.close()


@pytest.fixture(scope="session")
def api_settings(pg_dsn: str) -> Settings:
    return Settings(backend="postgres", pg_dsn=pg_dsn, api_token=TOKEN, api_max_body_bytes=MAX_BODY)


@pytest.fixture(scope="session")
def client(pg: PostgresConnector, api_store: JobStore, api_settings: Settings) -> Iterator[TestClient]:
    """An unauthenticated client: tests add `headers=AUTH` themselves, so a forgotten token shows as a 401."""
    app = create_app(ApiState(settings=api_settings, connector=pg, store=api_store))
    with TestClient(app) as c:
        yield c


class WorkerProcess:
    """`rlqopt worker` as a real subprocess, with a short lease so a killed one is noticed quickly."""

    def __init__(
        self,
        dsn: str,
        log: Path,
        *,
        jobs_dsn: str | None = None,
        heartbeat_s: float = 0.2,
        stale_after_s: float = 2.0,
    ) -> None:
        self.log = log
        args = [sys.executable, "-m", "rlqopt.server.cli", "worker", "--backend", "postgres", "--dsn", dsn]
        args += ["--jobs-dsn", jobs_dsn or dsn]
        args += ["--heartbeat", str(heartbeat_s), "--stale-after", str(stale_after_s)]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        with log.open("ab") as fh:
            self.proc = subprocess.Popen(args, cwd=REPO_ROOT, stdout=fh, stderr=subprocess.STDOUT, env=env)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)

    def output(self) -> str:
        return self.log.read_text(errors="replace")


@pytest.fixture
def start_worker(pg_dsn: str, tmp_path: Path) -> Iterator[Callable[[], WorkerProcess]]:
    started: list[WorkerProcess] = []

    def start() -> WorkerProcess:
        w = WorkerProcess(pg_dsn, tmp_path / f"worker-{len(started)}.log")
        started.append(w)
        return w

    yield start
    for w in started:
        w.stop()


def process_gone(pid: int) -> bool:
    """No such process, or only its zombie (a container's init may be slow to reap an orphan). Reads /proc."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def wait_for(predicate: Callable[[], Any], *, timeout_s: float, what: str, poll_s: float = 0.1) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s}s waiting for {what}")


def wait_terminal(store: JobStore, job_id: uuid.UUID, *, timeout_s: float, worker: WorkerProcess | None = None) -> Job:
    def done() -> Job | None:
        job = store.get(job_id)
        if worker is not None and worker.proc.poll() is not None:
            raise AssertionError(f"worker exited with {worker.proc.returncode}:\n{worker.output()[-3000:]}")
        return job if job is not None and job.terminal else None

    result: Job = wait_for(done, timeout_s=timeout_s, what=f"job {job_id} to finish")
    return result
