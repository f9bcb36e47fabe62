"""Bearer-token check, applied to every router except the health probe."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from rlqopt.server.api.problems import Problem
from rlqopt.server.api.state import get_state

_bearer = HTTPBearer(auto_error=False, description="The token from RLQOPT_API_TOKEN.")


def require_token(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    expected = get_state(request).settings.api_token
    challenge = {"WWW-Authenticate": "Bearer"}
    if not expected:  # an app built without a token must not accept an empty one
        raise Problem(
            401, "Unauthorized", "no API token is configured on the server (RLQOPT_API_TOKEN)", headers=challenge
        )
    if credentials is None:
        raise Problem(401, "Unauthorized", "missing bearer token (Authorization: Bearer <token>)", headers=challenge)
    if not secrets.compare_digest(credentials.credentials.encode(), expected.encode()):
        raise Problem(401, "Unauthorized", "invalid bearer token", headers=challenge)
