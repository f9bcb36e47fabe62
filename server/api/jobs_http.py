"""HTTP plumbing shared by the routes that front durable jobs: lookup, 202 Accepted, SSE."""

from __future__ import annotations

import uuid
from typing import Any

from fastapi.responses import JSONResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from rlqopt.server.api.problems import Problem, responses
from rlqopt.server.api.schemas.jobs import JobAccepted
from rlqopt.server.api.sse import job_events
from rlqopt.server.api.state import ApiState
from rlqopt.server.jobs.store import Job, JobKind, JobStateError


async def get_job(state: ApiState, job_id: uuid.UUID, kind: JobKind) -> Job:
    """The job, after reaping dead workers' leases: a reader never sees "running" for a job nobody runs,
    even while no worker is up to reap it."""
    await run_in_threadpool(state.store.reap_stale, state.settings.jobs_stale_after_s)
    job = await run_in_threadpool(state.store.get, job_id)
    if job is None or job.kind != kind:
        raise Problem(404, "Not found", f"no {kind} job {job_id}", field="job_id")
    return job


def accepted(job: Job, location: str) -> JSONResponse:
    body = JobAccepted(id=job.id, status=job.status, location=location, events=f"{location}/events")
    return JSONResponse(body.model_dump(mode="json"), status_code=202, headers={"Location": location})


SSE_RESPONSES: dict[int | str, dict[str, Any]] = {
    **responses(401, 404, 422),
    200: {"content": {"text/event-stream": {}}, "description": "SSE"},
}
"""OpenAPI `responses=` of a job's events route."""


async def events_response(
    state: ApiState, job_id: uuid.UUID, kind: JobKind, last_event_id: str | None
) -> StreamingResponse:
    """The SSE stream of a `kind` job's events after `last_event_id` (404 for no such job, 422 for a bad id)."""
    job = await get_job(state, job_id, kind)
    after = 0
    if last_event_id:
        if not last_event_id.isdigit():
            raise Problem(422, "Invalid request", "Last-Event-ID must be an event id", field="header.Last-Event-ID")
        after = int(last_event_id)
    return StreamingResponse(
        job_events(state.store, job.id, after=after),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


async def cancel_job(state: ApiState, job_id: uuid.UUID, kind: JobKind) -> Job:
    """Cancel a `kind` job (404 for no such job, 409 for one already finished)."""
    await get_job(state, job_id, kind)
    try:
        return await run_in_threadpool(state.store.request_cancel, job_id)
    except JobStateError as exc:
        raise Problem(409, "Conflict", str(exc), field="job_id") from None
