"""The job store: every read and state change of a job is one SQL statement on Postgres.

State transitions are guarded in SQL (``WHERE status = ... AND worker_id = ...``) rather than
checked in Python first, so a worker that was presumed dead and reaped cannot overwrite the
outcome of the worker that took the job over.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal

from psycopg.types.json import Jsonb

from rlqopt.connectors.settings import Settings
from rlqopt.server.pg_store import PgStore

JobKind = Literal["cleaning", "training"]
JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]
TERMINAL: frozenset[str] = frozenset({"succeeded", "failed", "cancelled"})

_JOB_COLUMNS = (
    "id, kind, status, payload, progress, checkpoint, result, error, attempts, max_attempts, "
    "cancel_requested, worker_id, created_at, started_at, heartbeat_at, finished_at, acknowledged_at"
)


@dataclass(frozen=True)
class Job:
    id: uuid.UUID
    kind: JobKind
    status: JobStatus
    payload: dict[str, Any]
    progress: dict[str, Any]
    checkpoint: dict[str, Any] | None
    result: dict[str, Any] | None
    error: str | None
    attempts: int
    max_attempts: int
    cancel_requested: bool
    worker_id: str | None
    created_at: datetime
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None
    acknowledged_at: datetime | None

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL


@dataclass(frozen=True)
class JobEvent:
    seq: int
    job_id: uuid.UUID
    at: datetime
    kind: str
    data: dict[str, Any]


@dataclass(frozen=True)
class ModelRecord:
    id: uuid.UUID
    job_id: uuid.UUID | None
    workload: str
    split: str
    objective: str
    path: str
    metrics: dict[str, Any]
    created_at: datetime
    active: bool


class JobStateError(Exception):
    """A request asks for a transition the job's current state does not allow (e.g. cancel a finished job)."""


def jobs_dsn(settings: Settings) -> str:
    return settings.jobs_dsn or settings.pg_dsn


class JobStore(PgStore):
    def __init__(self, dsn: str, *, max_size: int = 4, connect_timeout_s: float = 5.0) -> None:
        super().__init__(dsn, what="job", max_size=max_size, connect_timeout_s=connect_timeout_s)

    def _job(self, query: str, params: Sequence[Any] = ()) -> Job | None:
        rows = self._rows(query, params)
        return Job(**rows[0]) if rows else None

    # -- submitting and reading -----------------------------------------

    def enqueue(
        self, kind: JobKind, payload: dict[str, Any], *, max_attempts: int, job_id: uuid.UUID | None = None
    ) -> Job:
        """Queue a job; pass `job_id` when the payload must name things after the job (output tables)."""
        job = self._job(
            f"INSERT INTO rlqopt.jobs (id, kind, payload, max_attempts) VALUES (%s, %s, %s, %s) "
            f"RETURNING {_JOB_COLUMNS}",
            [job_id or uuid.uuid4(), kind, Jsonb(payload), max_attempts],
        )
        assert job is not None
        self.add_event(job.id, "queued", {})
        return job

    def get(self, job_id: uuid.UUID) -> Job | None:
        return self._job(f"SELECT {_JOB_COLUMNS} FROM rlqopt.jobs WHERE id = %s", [job_id])

    def list_jobs(self, kind: JobKind | None = None, limit: int = 100) -> list[Job]:
        rows = self._rows(
            f"SELECT {_JOB_COLUMNS} FROM rlqopt.jobs WHERE %s::text IS NULL OR kind = %s "
            "ORDER BY created_at DESC LIMIT %s",
            [kind, kind, limit],
        )
        return [Job(**r) for r in rows]

    def count_by_status(self) -> dict[tuple[str, str], int]:
        rows = self._rows("SELECT kind, status, count(*) AS n FROM rlqopt.jobs GROUP BY kind, status")
        return {(r["kind"], r["status"]): int(r["n"]) for r in rows}

    def events_after(self, job_id: uuid.UUID, seq: int = 0, limit: int = 500) -> list[JobEvent]:
        rows = self._rows(
            "SELECT seq, job_id, at, kind, data FROM rlqopt.job_events WHERE job_id = %s AND seq > %s "
            "ORDER BY seq LIMIT %s",
            [job_id, seq, limit],
        )
        return [JobEvent(**r) for r in rows]

    def request_cancel(self, job_id: uuid.UUID) -> Job:
        """A queued job is cancelled at once; a running one is flagged and its worker stops at the next step."""
        job = self._job(
            "WITH j AS (UPDATE rlqopt.jobs SET "
            "status = CASE WHEN status = 'queued' THEN 'cancelled' ELSE status END, "
            "finished_at = CASE WHEN status = 'queued' THEN now() ELSE finished_at END, "
            "error = CASE WHEN status = 'queued' THEN 'cancelled before it started' ELSE error END, "
            "cancel_requested = true "
            f"WHERE id = %s AND status IN ('queued', 'running') RETURNING {_JOB_COLUMNS}), "
            "e AS (INSERT INTO rlqopt.job_events (job_id, kind, data) "
            "SELECT id, CASE WHEN status = 'cancelled' THEN 'cancelled' ELSE 'cancel_requested' END, '{}'::jsonb "
            "FROM j) SELECT * FROM j",
            [job_id],
        )
        if job is None:
            raise self._refusal(job_id, "job {id} is already {status}")
        return job

    def acknowledge(self, job_id: uuid.UUID) -> Job:
        job = self._job(
            "UPDATE rlqopt.jobs SET acknowledged_at = coalesce(acknowledged_at, now()) "
            f"WHERE id = %s AND status = 'succeeded' RETURNING {_JOB_COLUMNS}",
            [job_id],
        )
        if job is None:
            raise self._refusal(job_id, "only a succeeded job can be acknowledged; job {id} is {status}")
        return job

    def _refusal(self, job_id: uuid.UUID, why: str) -> Exception:
        """Why a guarded UPDATE matched no row: KeyError for no such job, else `why` (with {id}, {status})."""
        current = self.get(job_id)
        if current is None:
            return KeyError(job_id)
        return JobStateError(why.format(id=job_id, status=current.status))

    # -- the worker's side ----------------------------------------------

    def claim(self, worker_id: str, kinds: Sequence[str]) -> Job | None:
        return self._job(
            "UPDATE rlqopt.jobs SET status = 'running', worker_id = %s, attempts = attempts + 1, "
            "started_at = now(), heartbeat_at = now() "
            "WHERE id = (SELECT id FROM rlqopt.jobs WHERE status = 'queued' AND kind = ANY(%s) "
            "ORDER BY created_at FOR UPDATE SKIP LOCKED LIMIT 1) "
            f"RETURNING {_JOB_COLUMNS}",
            [worker_id, list(kinds)],
        )

    def heartbeat(self, job_id: uuid.UUID, worker_id: str) -> bool | None:
        """Refresh the lease; return whether cancel was requested, or None if this worker no longer owns the job."""
        rows = self._rows(
            "UPDATE rlqopt.jobs SET heartbeat_at = now() WHERE id = %s AND worker_id = %s AND status = 'running' "
            "RETURNING cancel_requested",
            [job_id, worker_id],
        )
        return bool(rows[0]["cancel_requested"]) if rows else None

    def report(self, job_id: uuid.UUID, worker_id: str, kind: str, data: dict[str, Any]) -> None:
        """Record a progress event and make it the job's current progress."""
        self._rows(
            "UPDATE rlqopt.jobs SET progress = %s, heartbeat_at = now() "
            "WHERE id = %s AND worker_id = %s AND status = 'running'",
            [Jsonb({"event": kind, **data}), job_id, worker_id],
        )
        self.add_event(job_id, kind, data)

    def add_event(self, job_id: uuid.UUID, kind: str, data: dict[str, Any]) -> None:
        self._rows(
            "INSERT INTO rlqopt.job_events (job_id, kind, data) VALUES (%s, %s, %s)", [job_id, kind, Jsonb(data)]
        )

    def save_checkpoint(self, job_id: uuid.UUID, worker_id: str, checkpoint: dict[str, Any]) -> None:
        self._rows(
            "UPDATE rlqopt.jobs SET checkpoint = %s WHERE id = %s AND worker_id = %s AND status = 'running'",
            [Jsonb(checkpoint), job_id, worker_id],
        )

    def finish(
        self,
        job_id: uuid.UUID,
        worker_id: str,
        status: JobStatus,
        *,
        result: dict[str, Any] | None = None,
        error: str | None = None,
    ) -> bool:
        """Record the outcome; False when this worker lost the job (it was reaped) and the outcome was dropped."""
        # The status change and its event commit together, so an SSE reader that sees the final status
        # is guaranteed to find the final event too.
        rows = self._rows(
            "WITH j AS (UPDATE rlqopt.jobs SET status = %s, result = %s, error = %s, finished_at = now() "
            "WHERE id = %s AND worker_id = %s AND status = 'running' RETURNING id) "
            "INSERT INTO rlqopt.job_events (job_id, kind, data) SELECT id, %s, %s FROM j RETURNING job_id",
            [
                status,
                Jsonb(result) if result is not None else None,
                error,
                job_id,
                worker_id,
                status,
                Jsonb({"error": error} if error else {}),
            ],
        )
        return bool(rows)

    def release(self, job_id: uuid.UUID, worker_id: str, reason: str) -> bool:
        """Give an unfinished job back to the queue (worker shutdown); the attempt does not count."""
        rows = self._rows(
            "WITH j AS (UPDATE rlqopt.jobs SET status = 'queued', worker_id = NULL, heartbeat_at = NULL, "
            "attempts = attempts - 1 WHERE id = %s AND worker_id = %s AND status = 'running' RETURNING id) "
            "INSERT INTO rlqopt.job_events (job_id, kind, data) SELECT id, 'released', %s FROM j RETURNING job_id",
            [job_id, worker_id, Jsonb({"reason": reason})],
        )
        return bool(rows)

    def reap_stale(self, stale_after_s: float) -> list[Job]:
        """Jobs whose worker stopped heartbeating: re-queue them, or fail them once out of attempts."""
        rows = self._rows(
            "WITH j AS (UPDATE rlqopt.jobs SET "
            "status = CASE WHEN cancel_requested THEN 'cancelled' "
            "WHEN attempts < max_attempts THEN 'queued' ELSE 'failed' END, "
            "error = format('worker %%s stopped heartbeating (last beat %%s, attempt %%s of %%s)', "
            "worker_id, heartbeat_at, attempts, max_attempts), "
            "finished_at = CASE WHEN cancel_requested OR attempts >= max_attempts THEN now() END, "
            "worker_id = NULL "
            "WHERE status = 'running' AND heartbeat_at < now() - make_interval(secs => %s) "
            f"RETURNING {_JOB_COLUMNS}), "
            "e AS (INSERT INTO rlqopt.job_events (job_id, kind, data) "
            "SELECT id, CASE WHEN status = 'queued' THEN 'requeued' ELSE status END, "
            "jsonb_build_object('error', error) FROM j) "
            "SELECT * FROM j",
            [stale_after_s],
        )
        return [Job(**r) for r in rows]

    # -- models ---------------------------------------------------------

    _MODEL_SELECT = (
        "SELECT m.id, m.job_id, m.workload, m.split, m.objective, m.path, m.metrics, m.created_at, "
        "(a.model_id IS NOT NULL) AS active FROM rlqopt.models m LEFT JOIN rlqopt.active_model a ON a.model_id = m.id"
    )

    def add_model(
        self,
        *,
        model_id: uuid.UUID,
        job_id: uuid.UUID | None,
        workload: str,
        split: str,
        objective: str,
        path: str,
        metrics: dict[str, Any],
    ) -> ModelRecord:
        self._rows(
            "INSERT INTO rlqopt.models (id, job_id, workload, split, objective, path, metrics) "
            "VALUES (%s, %s, %s, %s, %s, %s, %s) ON CONFLICT (id) DO NOTHING",
            [model_id, job_id, workload, split, objective, path, Jsonb(metrics)],
        )
        model = self.get_model(model_id)
        assert model is not None
        return model

    def get_model(self, model_id: uuid.UUID) -> ModelRecord | None:
        rows = self._rows(self._MODEL_SELECT + " WHERE m.id = %s", [model_id])
        return ModelRecord(**rows[0]) if rows else None

    def list_models(self) -> list[ModelRecord]:
        return [ModelRecord(**r) for r in self._rows(self._MODEL_SELECT + " ORDER BY m.created_at DESC")]

    def activate_model(self, model_id: uuid.UUID) -> ModelRecord:
        rows = self._rows(
            "INSERT INTO rlqopt.active_model (singleton, model_id) SELECT true, id FROM rlqopt.models WHERE id = %s "
            "ON CONFLICT (singleton) DO UPDATE SET model_id = EXCLUDED.model_id, activated_at = now() "
            "RETURNING model_id",
            [model_id],
        )
        if not rows:
            raise KeyError(model_id)
        model = self.get_model(model_id)
        assert model is not None
        return model

    def active_model(self) -> ModelRecord | None:
        rows = self._rows(self._MODEL_SELECT + " WHERE a.model_id IS NOT NULL")
        return ModelRecord(**rows[0]) if rows else None
