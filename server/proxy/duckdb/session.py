"""The embedded backend: an in-process DuckDB database served over the PostgreSQL v3 frontend.

Each client session gets its own DuckDB cursor on one shared database, and sessions'
statements run side by side (DuckDB settles concurrent writers with its own conflict
rules). A statement with a forced join order runs alone, because DuckDB's
``disabled_optimizers`` (how a forced order is expressed) is a global setting: holding
the others off is what keeps one session's forced order out of another's query.

Results and parameters are in text or binary format, as each Bind asks (`results`,
`params`); DECLARE/FETCH/CLOSE cursors are kept here (`cursors`); catalog
queries get the small shims psql needs to connect and list tables (``\\dt``).

Because statements queue behind each other, one that nobody waits for any more must
stop: a statement whose client went away is interrupted, and so is one running past the
session's ``statement_timeout`` (which DuckDB does not have, so the proxy keeps it) or
one whose client sent a CancelRequest (see `interrupt.Statement`).

The parts are modules by what they hold: the shared database and its lock in `engine`,
what a statement is planned into in `plan`, stopping statements and ``statement_timeout`` in
`interrupt`, a session's planning and running in `execute`, COPY in `copy`, and the
simple and extended protocols in `protocol`. What stays here is the entry point: the backend
that serves a client's session (login, then the protocol loop).
"""

from __future__ import annotations

import logging

from rlqopt.server.proxy import wire
from rlqopt.server.proxy.cancel import CancelRegistry
from rlqopt.server.proxy.conn import Conn
from rlqopt.server.proxy.duckdb import catalog as duck_catalog
from rlqopt.server.proxy.duckdb import settings as duck_settings
from rlqopt.server.proxy.duckdb.auth import LoginRefused, authenticate
from rlqopt.server.proxy.duckdb.engine import DuckEngine
from rlqopt.server.proxy.duckdb.protocol import DuckSession

log = logging.getLogger("rlqopt.proxy")


class DuckBackend(DuckEngine):
    async def serve(self, client: Conn, params: dict[str, str], registry: CancelRegistry) -> None:
        cursor = self._conn.cursor()
        user = params.get("user", "")
        duck_catalog.begin_session(
            cursor, database=params.get("database") or user, user=user, settings=duck_settings.initial(params)
        )
        session = DuckSession(self, cursor, client)
        key = registry.register(session.cancel)
        try:
            try:
                await authenticate(client, user, self._auth, self._timeout)
            except LoginRefused as exc:
                log.info("login refused for user %r: %s", user, exc)
                client.write(wire.error_response(str(exc), code=exc.code, severity="FATAL"))
                return
            out = [wire.authentication_ok()]
            out += [wire.parameter_status(k, v) for k, v in duck_settings.reported(params)]
            out.append(wire.parameter_status("TimeZone", "UTC"))
            out += [wire.parameter_status("session_authorization", user), wire.backend_key_data(*key)]
            out.append(wire.ready_for_query("I"))
            client.write(b"".join(out))
            await session.run()
        finally:
            registry.drop(key)
            cursor.close()
