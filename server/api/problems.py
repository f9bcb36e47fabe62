"""RFC 9457 problem-details errors: every 4xx/5xx the API sends has this one JSON shape.

Handlers raise `Problem`; validation errors from pydantic are rewritten into the same shape with
one entry per bad field, each named by its dotted path in the request (``body.spec.k``), so a
client can point at the field without parsing prose.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from rlqopt.connectors.base import ConnectorError

log = logging.getLogger("rlqopt.api")

MEDIA_TYPE = "application/problem+json"


class FieldError(BaseModel):
    field: str
    message: str


class ProblemDetail(BaseModel):
    type: str = "about:blank"
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[FieldError] = []


class Problem(Exception):
    def __init__(
        self,
        status: int,
        title: str,
        detail: str,
        *,
        field: str | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.title = title
        self.detail = detail
        self.errors = [FieldError(field=field, message=detail)] if field else []
        self.headers = headers


_TITLES = {
    400: "Bad request",
    401: "Unauthorized",
    404: "Not found",
    405: "Method not allowed",
    409: "Conflict",
    413: "Request body too large",
    422: "Invalid request",
    500: "Internal error",
    503: "Service unavailable",
}


def problem_response(
    status: int,
    detail: str,
    *,
    title: str | None = None,
    errors: list[FieldError] | None = None,
    instance: str | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    body = ProblemDetail(
        title=title or _TITLES.get(status, "Error"),
        status=status,
        detail=detail,
        instance=instance,
        errors=errors or [],
    )
    return JSONResponse(body.model_dump(), status_code=status, media_type=MEDIA_TYPE, headers=headers)


_PROBLEM_REF = {"$ref": "#/components/schemas/ProblemDetail"}


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses=` entries declaring the problem shape for each error code a route can send."""
    return {
        code: {"description": _TITLES.get(code, "Error"), "content": {MEDIA_TYPE: {"schema": _PROBLEM_REF}}}
        for code in codes
    }


def add_schema(openapi: dict[str, Any]) -> None:
    """Register ProblemDetail (and FieldError) under components, where `responses()` points, and describe
    FastAPI's automatic 422s (its HTTPValidationError) as the problem documents the handler really sends."""
    schema = ProblemDetail.model_json_schema(ref_template="#/components/schemas/{model}")
    components = openapi.setdefault("components", {}).setdefault("schemas", {})
    components.update(schema.pop("$defs", {}))
    components["ProblemDetail"] = schema
    for operations in openapi.get("paths", {}).values():
        for operation in operations.values():
            for code, response in operation.get("responses", {}).items():
                if code.startswith(("4", "5")):
                    response["content"] = {MEDIA_TYPE: {"schema": _PROBLEM_REF}}
    for name in ("HTTPValidationError", "ValidationError"):
        components.pop(name, None)


def _field_path(loc: tuple[Any, ...] | list[Any]) -> str:
    return ".".join(str(part) for part in loc)


def install(app: FastAPI) -> None:
    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem) -> JSONResponse:
        return problem_response(
            exc.status, exc.detail, title=exc.title, errors=exc.errors, instance=request.url.path, headers=exc.headers
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [FieldError(field=_field_path(e["loc"]), message=e["msg"]) for e in exc.errors()]
        detail = "; ".join(f"{e.field}: {e.message}" for e in errors) or "invalid request"
        return problem_response(422, detail, errors=errors, instance=request.url.path)

    @app.exception_handler(ConnectorError)
    async def _engine(request: Request, exc: ConnectorError) -> JSONResponse:
        log.warning("engine error on %s: %s", request.url.path, exc)
        return problem_response(503, f"the engine failed: {exc}", instance=request.url.path)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        # Details stay in the server log: an internal error message can carry data the caller should not see.
        log.exception("unhandled error on %s", request.url.path)
        return problem_response(500, "internal error (logged on the server)", instance=request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return problem_response(
            exc.status_code, str(exc.detail), instance=request.url.path, headers=getattr(exc, "headers", None)
        )
