"""Models: train the learned join optimizer as a durable job, list the results, pick the one the proxy uses."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Request
from fastapi.responses import JSONResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from rlqopt.server.api.auth import require_token
from rlqopt.server.api.jobs_http import SSE_RESPONSES, accepted, cancel_job, events_response, get_job
from rlqopt.server.api.problems import Problem, responses
from rlqopt.server.api.schemas.jobs import JobAccepted, JobView
from rlqopt.server.api.schemas.models import ModelView, TrainRequest
from rlqopt.server.api.state import get_state, get_workloads
from rlqopt.server.workloads.resolve import BUILTIN

router = APIRouter(prefix="/v1/models", tags=["models"], dependencies=[Depends(require_token)])


@router.post("", status_code=202, response_model=JobAccepted, responses=responses(401, 413, 422))
async def train(body: TrainRequest, request: Request) -> JSONResponse:
    """Queue a training job; poll the Location, or follow its events, until it has produced a model."""
    state = get_state(request)
    if body.workload not in BUILTIN:
        record = await run_in_threadpool(get_workloads(state).get, body.workload)
        if record is None:
            known = " or ".join(BUILTIN)
            detail = f"unknown workload {body.workload!r}: not {known} and not stored (GET /v1/workloads)"
            raise Problem(422, "Invalid request", detail, field="body.workload")
    job = await run_in_threadpool(
        state.store.enqueue, "training", body.model_dump(), max_attempts=state.settings.jobs_max_attempts
    )
    return accepted(job, f"/v1/models/jobs/{job.id}")


@router.get("", response_model=list[ModelView], responses=responses(401))
async def list_models(request: Request) -> list[ModelView]:
    """Every trained model, newest first, with its held-out metrics and whether it is the active one."""
    models = await run_in_threadpool(get_state(request).store.list_models)
    return [ModelView.of(m) for m in models]


@router.post("/{model_id}/activate", response_model=ModelView, responses=responses(401, 404))
async def activate(model_id: uuid.UUID, request: Request) -> ModelView:
    """Make this the model the proxy plans with (stored in Postgres, so every proxy process sees it)."""
    try:
        model = await run_in_threadpool(get_state(request).store.activate_model, model_id)
    except KeyError:
        raise Problem(404, "Not found", f"no model {model_id}", field="model_id") from None
    return ModelView.of(model)


@router.get("/jobs/{job_id}", response_model=JobView, responses=responses(401, 404))
async def training_job(job_id: uuid.UUID, request: Request) -> JobView:
    return JobView.of(await get_job(get_state(request), job_id, "training"))


@router.get(
    "/jobs/{job_id}/events",
    response_class=StreamingResponse,
    responses=SSE_RESPONSES,
)
async def training_events(
    job_id: uuid.UUID, request: Request, last_event_id: Annotated[str | None, Header()] = None
) -> StreamingResponse:
    return await events_response(get_state(request), job_id, "training", last_event_id)


@router.post("/jobs/{job_id}/cancel", response_model=JobView, responses=responses(401, 404, 409))
async def cancel_training(job_id: uuid.UUID, request: Request) -> JobView:
    return JobView.of(await cancel_job(get_state(request), job_id, "training"))
