"""Operations: the unauthenticated liveness probe and the Prometheus scrape."""

from __future__ import annotations

from collections.abc import Mapping

from fastapi import APIRouter, Depends, Request
from fastapi.responses import PlainTextResponse
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool

from rlqopt.server.api.auth import require_token
from rlqopt.server.api.metrics import Family, metric_name, render
from rlqopt.server.api.problems import responses
from rlqopt.server.api.state import ApiState, get_state
from rlqopt.server.proxy.guard.policy import TemplateReport

router = APIRouter(tags=["operations"])


class Health(BaseModel):
    status: str
    engine: str
    job_store: str


@router.get("/healthz", response_model=Health, responses=responses(503))
async def healthz(request: Request) -> Health:
    """Liveness without a token: reports the engine and whether the job database answers."""
    state = get_state(request)
    try:
        await run_in_threadpool(state.store.count_by_status)
        job_store = "ok"
    except Exception as exc:
        job_store = f"error: {type(exc).__name__}"
    return Health(status="ok" if job_store == "ok" else "degraded", engine=state.connector.dialect, job_store=job_store)


def _families(state: ApiState) -> list[Family]:
    counts, seconds = state.requests.samples()
    jobs = state.store.count_by_status()
    families = [
        Family(
            "rlqopt_http_requests_total",
            "counter",
            "HTTP requests served, by method, route template and status.",
            [({"method": m, "route": r, "status": s}, float(n)) for (m, r, s), n in sorted(counts.items())],
        ),
        Family(
            "rlqopt_http_request_seconds_total",
            "counter",
            "Total seconds spent serving HTTP requests, by method and route template.",
            [({"method": m, "route": r}, v) for (m, r), v in sorted(seconds.items())],
        ),
        Family(
            "rlqopt_jobs",
            "gauge",
            "Jobs in the durable queue, by kind and status.",
            [({"kind": k, "status": s}, float(n)) for (k, s), n in sorted(jobs.items())],
        ),
    ]
    if state.proxy_counters is not None:
        families += proxy_families(state.proxy_counters())
    return families


GUARD_TEMPLATES_SHOWN = 200  # the most-run templates on /metrics: labels per template must stay bounded


def guard_families(report: Mapping[str, TemplateReport]) -> list[Family]:
    """Per template: native's and the served arm's geometric-mean latency, and which arm is served."""
    top = sorted(report.items(), key=lambda kv: -kv[1].runs)[:GUARD_TEMPLATES_SHOWN]
    latency = []
    for template, r in top:
        if r.native_s is not None and r.chosen_s is not None:
            latency += [({"template": template, "arm": "native"}, r.native_s),
                        ({"template": template, "arm": "served"}, r.chosen_s)]  # fmt: skip
    return [
        Family("rlqopt_guard_latency_seconds", "gauge",
               "Geometric-mean latency per template: the native plan's and the arm the guard serves.", latency),
        Family("rlqopt_guard_served", "gauge", "The arm the guard serves per template (1 on its label).",
               [({"template": t, "arm": r.chosen}, 1.0) for t, r in top]),
        Family("rlqopt_guard_runs_total", "counter", "Measured executions per template.",
               [({"template": t}, float(r.runs)) for t, r in top]),
    ]  # fmt: skip


def proxy_families(snapshot: Mapping[str, object]) -> list[Family]:
    """The proxy's counters; `*_active` values are gauges, a mapping becomes one labelled counter family."""
    out = []
    for name, value in sorted(snapshot.items()):
        if name == "guard_templates" and isinstance(value, Mapping):
            out += guard_families(value)
            continue
        metric = f"rlqopt_proxy_{metric_name(name)}"
        if isinstance(value, Mapping):
            samples = [({"reason": k}, float(v)) for k, v in sorted(value.items())]
            out.append(Family(f"{metric}_total", "counter", f"Proxy {name}, by label.", samples))
        elif isinstance(value, int | float):
            kind = "gauge" if name.endswith("_active") else "counter"
            full = metric if kind == "gauge" else f"{metric.removesuffix('_total')}_total"
            out.append(Family(full, kind, f"Proxy {name}.", [({}, float(value))]))
    return out


@router.get(
    "/metrics",
    response_class=PlainTextResponse,
    dependencies=[Depends(require_token)],
    responses={**responses(401), 200: {"content": {"text/plain": {}}, "description": "Prometheus text format 0.0.4"}},
)
async def metrics(request: Request) -> PlainTextResponse:
    """Request counters, job-queue gauges and (when the proxy runs in this process) the proxy's counters."""
    families = await run_in_threadpool(_families, get_state(request))
    return PlainTextResponse(render(families), media_type="text/plain; version=0.0.4")
