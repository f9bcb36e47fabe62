"""Workloads: import the user's own queries, list them, and see per template what the serving guard measured."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request
from starlette.concurrency import run_in_threadpool

from rlqopt.connectors.fingerprint import schema_fingerprint
from rlqopt.server.api.auth import require_token
from rlqopt.server.api.problems import Problem, responses
from rlqopt.server.api.schemas.workloads import ImportedView, ImportRequest, QueryView, WorkloadDetail, WorkloadView
from rlqopt.server.api.state import get_state, get_workloads
from rlqopt.server.proxy.guard.policy import template_report
from rlqopt.server.workloads.importing import (
    WorkloadFileError,
    database_label,
    numbered,
    split_statements,
)
from rlqopt.server.workloads.store import WorkloadExistsError
from rlqopt.server.workloads.validation import check_queries

router = APIRouter(prefix="/v1/workloads", tags=["workloads"], dependencies=[Depends(require_token)])


@router.post("", status_code=201, response_model=ImportedView, responses=responses(401, 409, 413, 422))
async def import_workload(body: ImportRequest, request: Request) -> ImportedView:
    """Store a workload taken on the service's database, and say which queries the optimizer can reorder."""
    state = get_state(request)
    connector = state.connector
    try:
        statements = body.queries if body.queries is not None else split_statements(body.sql or "", connector.dialect)
    except WorkloadFileError as exc:
        raise Problem(422, "Invalid request", str(exc), field="body.sql") from None
    if not statements:
        raise Problem(422, "Invalid request", "no statements in sql", field="body.sql")
    queries = numbered(statements)
    check = await run_in_threadpool(check_queries, queries, connector)
    fingerprint = await run_in_threadpool(schema_fingerprint, connector)
    try:
        record = await run_in_threadpool(
            lambda: get_workloads(state).import_workload(
                body.name, queries, dialect=connector.dialect, database=database_label(connector),
                schema_fingerprint=fingerprint, replace=body.replace,
            )
        )  # fmt: skip
    except WorkloadExistsError as exc:
        raise Problem(409, "Conflict", str(exc), field="body.name") from None
    return ImportedView(**WorkloadView.of(record).model_dump(), reorderable=check.reorderable,
                        left_as_written=check.reasons)  # fmt: skip


@router.get("", response_model=list[WorkloadView], responses=responses(401))
async def list_workloads(request: Request) -> list[WorkloadView]:
    records = await run_in_threadpool(get_workloads(get_state(request)).list_workloads)
    return [WorkloadView.of(r) for r in records]


@router.get("/{name}", response_model=WorkloadDetail, responses=responses(401, 404))
async def show_workload(name: str, request: Request) -> WorkloadDetail:
    """A workload's queries with, per template, native's latency and the arm the guard serves (once measured)."""
    store = get_workloads(get_state(request))
    record = await run_in_threadpool(store.get, name)
    if record is None:
        raise Problem(404, "Not found", f"no workload {name!r}", field="name")
    queries = await run_in_threadpool(store.queries, name)
    report = template_report(await run_in_threadpool(store.load_arms, record.database))
    rows = []
    for q in queries:
        r = report.get(q.template)
        rows.append(QueryView(
            name=q.name, template=q.template, sql=q.sql,
            native_ms=r.native_s * 1000 if r and r.native_s is not None else None, chosen=r.chosen if r else "native",
            chosen_ms=r.chosen_s * 1000 if r and r.chosen_s is not None else None, runs=r.runs if r else 0,
        ))  # fmt: skip
    return WorkloadDetail(**WorkloadView.of(record).model_dump(), query_list=rows)


@router.delete("/{name}", status_code=204, responses=responses(401, 404))
async def delete_workload(name: str, request: Request) -> None:
    if not await run_in_threadpool(get_workloads(get_state(request)).delete, name):
        raise Problem(404, "Not found", f"no workload {name!r}", field="name")
