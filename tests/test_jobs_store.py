"""The durable job queue on a real Postgres: migrations, claims, leases, reaping, cancel, models."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import psycopg
import pytest

from rlqopt.connectors.base import ConfigError
from rlqopt.server.jobs.migrate import load_migrations, migrate
from rlqopt.server.jobs.store import Job, JobStateError, JobStore
from rlqopt.server.jobs.worker import JobCancelled, JobContext, Worker


@pytest.fixture(scope="module")
def store(pg_dsn: str) -> Iterator[JobStore]:
    migrate(pg_dsn)
    s = JobStore(pg_dsn)
    yield s
    s.close()


@pytest.fixture(autouse=True)
def _empty_queue(store: JobStore, pg_dsn: str) -> None:
    with psycopg.connect(pg_dsn, autocommit=True) as conn:
        conn.execute("DELETE FROM rlqopt.active_model")
        conn.execute("DELETE FROM rlqopt.models")
        conn.execute("DELETE FROM rlqopt.jobs")


def _age_heartbeat(dsn: str, job_id: uuid.UUID, seconds: int) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute(
            "UPDATE rlqopt.jobs SET heartbeat_at = now() - make_interval(secs => %s) WHERE id = %s", [seconds, job_id]
        )


def test_migrations_are_idempotent_and_versioned(store: JobStore, pg_dsn: str) -> None:
    assert migrate(pg_dsn) == []  # already applied by the fixture
    with psycopg.connect(pg_dsn) as conn:
        versions = [r[0] for r in conn.execute("SELECT version FROM rlqopt.schema_migrations ORDER BY 1")]
    assert versions == [m.version for m in load_migrations()]


def test_an_edited_migration_is_refused(store: JobStore, pg_dsn: str, tmp_path: Path) -> None:
    for m in load_migrations():
        (tmp_path / f"{m.version:04d}_{m.name}.sql").write_text(m.sql + "\n-- edited\n")
    with pytest.raises(ConfigError, match="edited after it was applied"):
        migrate(pg_dsn, tmp_path)


def test_badly_named_migration_is_refused(tmp_path: Path) -> None:
    (tmp_path / "jobs.sql").write_text("SELECT 1")
    with pytest.raises(ConfigError, match=r"NNNN_name\.sql"):
        load_migrations(tmp_path)


def test_claims_never_hand_one_job_to_two_workers(store: JobStore) -> None:
    ids = {store.enqueue("cleaning", {"n": i}, max_attempts=1).id for i in range(6)}
    claimed: list[uuid.UUID] = []
    lock = threading.Lock()

    def claimer(name: str) -> None:
        while (job := store.claim(name, ["cleaning"])) is not None:
            with lock:
                claimed.append(job.id)

    threads = [threading.Thread(target=claimer, args=(f"w{i}",)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claimed) == sorted(ids)
    assert store.claim("w9", ["cleaning"]) is None


def test_claim_respects_kind_and_order(store: JobStore) -> None:
    first = store.enqueue("training", {}, max_attempts=1)
    store.enqueue("training", {}, max_attempts=1)
    assert store.claim("w", ["cleaning"]) is None
    job = store.claim("w", ["training"])
    assert job is not None and job.id == first.id and job.status == "running" and job.attempts == 1


def test_stale_job_is_requeued_then_failed_with_reason(store: JobStore, pg_dsn: str) -> None:
    job = store.enqueue("cleaning", {}, max_attempts=2)
    assert store.claim("dead-1", ["cleaning"]) is not None
    assert store.reap_stale(30) == []  # fresh lease: left alone
    _age_heartbeat(pg_dsn, job.id, 60)
    [requeued] = store.reap_stale(30)
    assert requeued.status == "queued" and "dead-1 stopped heartbeating" in (requeued.error or "")
    # The presumed-dead worker comes back: its outcome must not land.
    assert store.finish(job.id, "dead-1", "succeeded", result={}) is False
    assert store.heartbeat(job.id, "dead-1") is None
    again = store.claim("dead-2", ["cleaning"])
    assert again is not None and again.attempts == 2
    _age_heartbeat(pg_dsn, job.id, 60)
    [failed] = store.reap_stale(30)
    assert failed.status == "failed" and "attempt 2 of 2" in (failed.error or "")
    assert failed.finished_at is not None
    kinds = [e.kind for e in store.events_after(job.id)]
    assert kinds == ["queued", "requeued", "failed"]


def test_cancel_queued_running_and_finished(store: JobStore) -> None:
    queued = store.enqueue("cleaning", {}, max_attempts=1)
    assert store.request_cancel(queued.id).status == "cancelled"
    running = store.enqueue("cleaning", {}, max_attempts=1)
    store.claim("w", ["cleaning"])
    flagged = store.request_cancel(running.id)
    assert flagged.status == "running" and flagged.cancel_requested
    assert store.heartbeat(running.id, "w") is True
    assert store.finish(running.id, "w", "cancelled", error="cancelled on request")
    with pytest.raises(JobStateError, match="already cancelled"):
        store.request_cancel(running.id)
    with pytest.raises(KeyError):
        store.request_cancel(uuid.uuid4())


def test_worker_runs_handler_reports_and_stops_on_cancel(store: JobStore) -> None:
    """A real Worker loop: one job succeeds with its events recorded, a second stops at its next step on cancel."""
    steps_seen: list[int] = []

    def handler(job: Job, ctx: JobContext) -> dict[str, object]:
        for step in range(10_000):
            if ctx.should_stop():
                raise JobCancelled({"steps": step})
            ctx.report("step", step=step)
            steps_seen.append(step)
            if step + 1 == job.payload["steps"]:
                return {"steps": step + 1}
            time.sleep(0.05)
        raise AssertionError("unreachable")

    worker = Worker(store, {"training": handler}, heartbeat_s=0.1, stale_after_s=5, poll_s=0.05)
    quick = store.enqueue("training", {"steps": 3}, max_attempts=1)
    assert worker.run_once()
    done = store.get(quick.id)
    assert done is not None and done.status == "succeeded" and done.result == {"steps": 3}
    assert [e.data.get("step") for e in store.events_after(quick.id) if e.kind == "step"] == [0, 1, 2]

    slow = store.enqueue("training", {"steps": 10_000}, max_attempts=1)
    loop = threading.Thread(target=worker.run_forever)
    loop.start()
    try:
        deadline = time.monotonic() + 10
        while (j := store.get(slow.id)) is not None and j.progress.get("step", -1) < 2:
            assert time.monotonic() < deadline, "the job never started"
            time.sleep(0.05)
        store.request_cancel(slow.id)
        while (j := store.get(slow.id)) is not None and not j.terminal:
            assert time.monotonic() < deadline, "cancel was not honoured"
            time.sleep(0.05)
    finally:
        worker.stop()
        loop.join()
    final = store.get(slow.id)
    assert final is not None and final.status == "cancelled" and final.result is not None
    assert final.result["steps"] < 10_000


def test_handler_exception_fails_the_job_with_its_message(store: JobStore) -> None:
    def handler(job: Job, ctx: JobContext) -> dict[str, object]:
        raise ValueError("bad table layout")

    worker = Worker(store, {"cleaning": handler}, heartbeat_s=0.1, stale_after_s=5)
    job = store.enqueue("cleaning", {}, max_attempts=1)
    assert worker.run_once()
    failed = store.get(job.id)
    assert failed is not None and failed.status == "failed" and failed.error == "ValueError: bad table layout"


def test_models_activate_exactly_one(store: JobStore) -> None:
    a, b = uuid.uuid4(), uuid.uuid4()
    for mid in (a, b):
        store.add_model(
            model_id=mid, job_id=None, workload="job", split="random", objective="cm1", path="/m", metrics={"gm": 1.1}
        )
    assert store.active_model() is None
    store.activate_model(a)
    store.activate_model(b)
    active = store.active_model()
    assert active is not None and active.id == b
    assert [m.active for m in store.list_models() if m.id == a] == [False]
    with pytest.raises(KeyError):
        store.activate_model(uuid.uuid4())


def test_worker_shutdown_puts_the_running_job_back_without_using_an_attempt(store: JobStore) -> None:
    def handler(job: Job, ctx: JobContext) -> dict[str, object]:
        while not ctx.should_stop():
            ctx.report("step")
            time.sleep(0.02)
        ctx.raise_if_stopped()
        raise AssertionError("raise_if_stopped must raise once should_stop is true")

    worker = Worker(store, {"training": handler}, heartbeat_s=0.1, stale_after_s=5, poll_s=0.05)
    job = store.enqueue("training", {}, max_attempts=1)
    loop = threading.Thread(target=worker.run_forever)
    loop.start()
    try:
        wait = time.monotonic() + 10
        while not [e for e in store.events_after(job.id) if e.kind == "step"]:
            assert time.monotonic() < wait, "the job never started"
            time.sleep(0.02)
    finally:
        worker.stop()
        loop.join()
    back = store.get(job.id)
    assert back is not None and back.status == "queued" and back.attempts == 0 and back.worker_id is None
    assert [e.kind for e in store.events_after(job.id)][-1] == "released"
