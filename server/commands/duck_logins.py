"""Who may log in to the embedded DuckDB backend, from the settings, for `rlqopt proxy` and `rlqopt serve`.

Safe by default without making a first run hard: with no logins configured and trust
not asked for, a random password for user `postgres` is made for this run and printed
with a psql line, as the API's bearer token is.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass

from rlqopt.connectors import Settings
from rlqopt.server.proxy.duckdb.auth import Credential, DuckAuth

GENERATED_USER = "postgres"


@dataclass(frozen=True)
class DuckLogins:
    auth: DuckAuth
    generated_password: str | None  # set when made for this run: print it, it is nowhere else


def duck_logins(settings: Settings) -> DuckLogins:
    """RLQOPT_DUCK_USERS / RLQOPT_DUCK_TRUST, else a generated password; ValueError names a bad login entry."""
    configured = DuckAuth.from_text(settings.duck_users.get_secret_value(), trust=settings.duck_trust)
    if configured.trust or configured.users:
        return DuckLogins(configured, None)
    password = secrets.token_urlsafe(18)
    return DuckLogins(DuckAuth({GENERATED_USER: Credential.from_password(password)}), password)


def psql_line(host: str, port: int, logins: DuckLogins | None) -> str:
    """The command that connects to the proxy, with the generated password when there is one."""
    if logins is not None and logins.generated_password is not None:
        return f"PGPASSWORD={logins.generated_password} psql -h {host} -p {port} -U {GENERATED_USER}"
    user = next(iter(logins.auth.users), GENERATED_USER) if logins is not None else GENERATED_USER
    return f"psql -h {host} -p {port} -U {user}"  # a configured user's password is the user's to give
