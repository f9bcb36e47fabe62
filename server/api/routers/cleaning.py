"""Cleaning jobs: submit (202 + Location), poll, follow as SSE, fetch the program, cancel, acknowledge.

Everything the request names is checked before the job is queued: the table against the catalog,
the spec by the cleaning package's reader against the table's real columns, output names against
a plain-identifier pattern and for absence. The worker therefore only ever builds SQL from names the
catalog returned, always quoted.
"""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Request
from fastapi.responses import JSONResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from rlqopt.cleaning.errors import SpecError
from rlqopt.connectors import quote_ident
from rlqopt.connectors.base import Connector
from rlqopt.server.api.auth import require_token
from rlqopt.server.api.catalog import require_absent, require_columns, require_table
from rlqopt.server.api.jobs_http import SSE_RESPONSES, accepted, cancel_job, events_response, get_job
from rlqopt.server.api.problems import Problem, responses
from rlqopt.server.api.schemas.cleaning import CleaningJobView, CleaningRequest, ProgramView
from rlqopt.server.api.schemas.jobs import JobAccepted
from rlqopt.server.api.state import get_state
from rlqopt.server.jobs.cleaning_job import (
    SIMPLE_NAME,
    check_spec,
    parse_request_spec,
    reserved_names,
    typed_empty_frame,
)
from rlqopt.server.jobs.store import JobStateError, JobStore

router = APIRouter(prefix="/v1/cleaning/jobs", tags=["cleaning"], dependencies=[Depends(require_token)])


def _validated_payload(body: CleaningRequest, job_id: uuid.UUID, connector: Connector) -> dict[str, object]:
    if "." in body.table:
        raise Problem(422, "Invalid table", "schema-qualified table names are not supported", field="body.table")
    columns = require_table(connector, body.table, field="body.table")
    typed = typed_empty_frame(connector.columns(body.table))
    if body.output.table is not None:
        if body.output.mode == "in_place":
            raise Problem(
                422,
                "Invalid output",
                "in_place mode writes the source table; omit output.table",
                field="body.output.table",
            )
        if not SIMPLE_NAME.match(body.output.table):
            raise Problem(
                422,
                "Invalid output",
                "output table must be a plain identifier ([A-Za-z_][A-Za-z0-9_]*)",
                field="body.output.table",
            )
    if body.block_by is not None:
        require_columns(columns, [(body.block_by, "body.block_by")])
    try:
        check_spec(parse_request_spec(body.spec), typed, body.model_dump())
    except SpecError as exc:
        raise Problem(422, "Invalid cleaning spec", exc.message, field=f"body.spec.{exc.where}") from None
    except ValueError as exc:
        raise Problem(422, "Invalid cleaning spec", str(exc), field="body.spec") from None
    output_table, backup_table = reserved_names(body.table, job_id, body.output.table)
    reserved = backup_table if body.output.mode == "in_place" else output_table
    require_absent(connector, reserved, field="body.output.table")
    return {**body.model_dump(), "output_table": output_table, "backup_table": backup_table}


def _submit(body: CleaningRequest, connector: Connector, store: JobStore, max_attempts: int) -> JSONResponse:
    job_id = uuid.uuid4()
    payload = _validated_payload(body, job_id, connector)
    job = store.enqueue("cleaning", payload, max_attempts=max_attempts, job_id=job_id)
    return accepted(job, f"/v1/cleaning/jobs/{job.id}")


@router.post("", status_code=202, response_model=JobAccepted, responses=responses(401, 409, 413, 422))
async def submit(body: CleaningRequest, request: Request) -> JSONResponse:
    """Queue a cleaning job. The response's Location is the job; its `events` URL streams progress."""
    state = get_state(request)
    return await run_in_threadpool(_submit, body, state.connector, state.store, state.settings.jobs_max_attempts)


@router.get("", response_model=list[CleaningJobView], responses=responses(401))
async def list_jobs(request: Request) -> list[CleaningJobView]:
    jobs = await run_in_threadpool(get_state(request).store.list_jobs, "cleaning")
    return [CleaningJobView.of_cleaning(j) for j in jobs]


@router.get("/{job_id}", response_model=CleaningJobView, responses=responses(401, 404))
async def status(job_id: uuid.UUID, request: Request) -> CleaningJobView:
    """Status, progress (the latest event), quality before and after, output/backup tables, and the error if any."""
    return CleaningJobView.of_cleaning(await get_job(get_state(request), job_id, "cleaning"))


@router.get(
    "/{job_id}/events",
    response_class=StreamingResponse,
    responses=SSE_RESPONSES,
)
async def events(
    job_id: uuid.UUID, request: Request, last_event_id: Annotated[str | None, Header()] = None
) -> StreamingResponse:
    """Server-sent events, one per progress step; the stream ends after the job's final event."""
    return await events_response(get_state(request), job_id, "cleaning", last_event_id)


@router.get("/{job_id}/program", response_model=ProgramView, responses=responses(401, 404, 409))
async def program(job_id: uuid.UUID, request: Request) -> ProgramView:
    """The program as text and JSON, and the SQL it compiled to (empty for a cancelled job: nothing was applied)."""
    job = await get_job(get_state(request), job_id, "cleaning")
    result = job.result or (job.checkpoint or {}).get("result")
    if result is None:
        raise Problem(
            409, "No program yet", f"job {job_id} is {job.status}; no program has been found yet", field="job_id"
        )
    return ProgramView(
        job_id=job.id,
        status=job.status,
        text=result["text"],
        program=result["program"],
        sql=result["sql"],
        dialect=result.get("dialect", get_state(request).connector.dialect),
        applied=bool(result.get("applied")) and job.status == "succeeded",
    )


@router.post("/{job_id}/cancel", response_model=CleaningJobView, responses=responses(401, 404, 409))
async def cancel(job_id: uuid.UUID, request: Request) -> CleaningJobView:
    """A queued job is cancelled at once; a running one stops at its search's next step and applies nothing."""
    return CleaningJobView.of_cleaning(await cancel_job(get_state(request), job_id, "cleaning"))


def _acknowledge(job_id: uuid.UUID, connector: Connector, store: JobStore) -> CleaningJobView:
    job = store.get(job_id)
    assert job is not None
    if job.status != "succeeded":
        raise Problem(
            409, "Conflict", f"only a succeeded job can be acknowledged; job {job_id} is {job.status}", field="job_id"
        )
    if job.payload["output"]["mode"] == "in_place":
        connector.execute(f"DROP TABLE IF EXISTS {quote_ident(job.payload['backup_table'])}")
    try:
        return CleaningJobView.of_cleaning(store.acknowledge(job_id))
    except JobStateError as exc:
        raise Problem(409, "Conflict", str(exc), field="job_id") from None


@router.post("/{job_id}/acknowledge", response_model=CleaningJobView, responses=responses(401, 404, 409))
async def acknowledge(job_id: uuid.UUID, request: Request) -> CleaningJobView:
    """Accept the result: for an in-place job this drops the backup table kept until now."""
    state = get_state(request)
    await get_job(state, job_id, "cleaning")
    return await run_in_threadpool(_acknowledge, job_id, state.connector, state.store)
