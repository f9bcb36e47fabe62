"""Assemble the FastAPI app: routers, problem-details errors, body limit, request metrics."""

from __future__ import annotations

import time
from typing import Any

from fastapi import FastAPI
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from rlqopt.server.api import problems
from rlqopt.server.api.limits import BodySizeLimit
from rlqopt.server.api.routers import cleaning, models, ops, optimizer, workloads
from rlqopt.server.api.state import ApiState


class _RequestMetricsMiddleware:
    """Counts requests by route *template* (``/v1/cleaning/jobs/{job_id}``), read after routing has matched."""

    def __init__(self, app: ASGIApp, state: ApiState) -> None:
        self.app = app
        self.state = state

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", "unmatched")
            self.state.requests.observe(scope["method"], template, status, time.perf_counter() - start)


def create_app(state: ApiState) -> FastAPI:
    app = FastAPI(
        title="rlqopt",
        version="0.1.0",
        description=(
            "Learned join-order optimisation and AlphaClean data cleaning over PostgreSQL and DuckDB. "
            "Every endpoint but /healthz needs `Authorization: Bearer <RLQOPT_API_TOKEN>`. "
            "Errors are RFC 9457 problem-details JSON."
        ),
    )
    app.state.rlqopt = state
    problems.install(app)
    for module in (ops, optimizer, models, workloads, cleaning):
        app.include_router(module.router)
    base_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            problems.add_schema(base_openapi())
        return app.openapi_schema  # type: ignore[return-value]

    app.openapi = openapi  # type: ignore[method-assign]
    app.add_middleware(BodySizeLimit, max_bytes=state.settings.api_max_body_bytes)
    app.add_middleware(_RequestMetricsMiddleware, state=state)
    return app
