"""The client matrix's Python programs: asyncpg, SQLAlchemy 2 (on psycopg 3 and on psycopg2) and psycopg2.

    python tests/clients/python_clients.py CLIENT CHECK...

bench/client_matrix.py runs it like the Java and node programs, and it imports nothing of rlqopt:
each check runs on a fresh connection, the way an application uses the driver, and prints one JSON
line with what it saw or the SQLSTATE it got. The server comes from the libpq variables (PGHOST...),
the statements from MATRIX_* variables. It judges nothing; the harness compares with known answers.
"""

from __future__ import annotations

import asyncio
import io
import json
import os
import re
import sys
import threading
from collections.abc import Callable
from datetime import date
from decimal import Decimal
from typing import Any

STATEMENT_S = 35  # a hung server fails the check, not the whole run


def env(name: str) -> str:
    return os.environ[name]


def join_params() -> list[tuple[str, date, Decimal]]:
    out = []
    for params in env("MATRIX_JOIN_PARAMS").split(";"):
        region, day, above = params.split("|")
        out.append((region, date.fromisoformat(day), Decimal(above)))
    return out


def texts(row: Any) -> list[str]:
    return [str(v) for v in row]


def emit(check: str, key: str, value: Any) -> None:
    print(json.dumps({"check": check, key: value}), flush=True)


def _after(seconds: float, action: Callable[[], object]) -> threading.Timer:
    timer = threading.Timer(seconds, action)
    timer.start()
    return timer


# -- asyncpg --------------------------------------------------------------------------------------------


async def _asyncpg(check: str) -> Any:
    import asyncpg

    conn = await asyncpg.connect(command_timeout=STATEMENT_S, timeout=10)
    try:
        if check == "connect":
            return texts(await conn.fetchrow(env("MATRIX_CHECK_SQL")))
        if check == "metadata":
            names = {}
            for key in ("tables", "columns", "pk"):
                names[key] = [r[0] for r in await conn.fetch(env(f"MATRIX_{key.upper()}_SQL"))]
            return names
        if check == "prepared_join":
            statement = await conn.prepare(env("MATRIX_JOIN_SQL"))
            return [texts(await statement.fetchrow(*params)) for params in join_params()]
        if check == "copy_out":
            out = io.BytesIO()
            await conn.copy_from_query(env("MATRIX_COPY_OUT_QUERY"), output=out, format="csv")
            return out.getvalue().decode()
        if check == "copy_in":
            for sql in env("MATRIX_COPY_SETUP").split("\n"):
                await conn.execute(sql)
            source = io.BytesIO(env("MATRIX_COPY_CSV").encode())
            await conn.copy_to_table(env("MATRIX_COPY_TABLE"), source=source, format="csv")
            return texts(await conn.fetchrow(env("MATRIX_COPY_CHECK")))
        if check == "cursor":
            rows = total = 0
            async with conn.transaction():
                cursor = await conn.cursor(env("MATRIX_CURSOR_SQL"))
                while batch := await cursor.fetch(int(env("MATRIX_CURSOR_FETCH"))):
                    rows += len(batch)
                    total += sum(r[0] for r in batch)
            return [str(rows), str(total)]
        if check == "errors":
            states = []
            for sql in env("MATRIX_ERRORS").split("\n"):
                try:
                    await conn.fetch(sql)
                    states.append("no error")
                except asyncpg.PostgresError as exc:
                    states.append(str(exc.sqlstate))
            return [*states, *texts(await conn.fetchrow(env("MATRIX_CHECK_SQL")))]
        if check == "cancel":
            # asyncpg's way to cancel: a timeout makes it send the CancelRequest and wait for the session.
            try:
                await conn.fetch(env("MATRIX_LONG_SQL"), timeout=0.5)
                outcome = "not cancelled"
            except TimeoutError:
                outcome = "timeout"
            except asyncpg.PostgresError as exc:
                outcome = str(exc.sqlstate)
            return [outcome, *texts(await conn.fetchrow(env("MATRIX_CHECK_SQL")))]
        if check == "abandon":
            running = asyncio.ensure_future(conn.fetch(env("MATRIX_LONG_SQL"), timeout=None))
            await asyncio.sleep(0.1)
            emit(check, "value", "started")  # the harness kills this process now
            await running
            return "finished"
        raise ValueError(f"unknown check {check}")
    finally:
        conn.terminate()


# -- psycopg2, and SQLAlchemy on psycopg 3 and psycopg2 ----------------------------------------------------


def _psycopg2(check: str) -> Any:
    import psycopg2

    conn = psycopg2.connect(connect_timeout=10)
    conn.autocommit = True
    try:
        cur = conn.cursor()

        def one(sql: str, params: Any = None) -> list[str]:
            cur.execute(sql, params)
            return texts(cur.fetchone())

        if check == "connect":
            return one(env("MATRIX_CHECK_SQL"))
        if check == "metadata":
            names = {}
            for key in ("tables", "columns", "pk"):
                cur.execute(env(f"MATRIX_{key.upper()}_SQL"))
                names[key] = [r[0] for r in cur.fetchall()]
            return names
        if check == "prepared_join":
            sql = re.sub(r"\$\d+", "%s", env("MATRIX_JOIN_SQL"))
            return [one(sql, params) for params in join_params()]
        if check == "copy_out":
            out = io.StringIO()
            cur.copy_expert(f"COPY ({env('MATRIX_COPY_OUT_QUERY')}) TO STDOUT WITH (FORMAT csv)", out)
            return out.getvalue()
        if check == "copy_in":
            for sql in env("MATRIX_COPY_SETUP").split("\n"):
                cur.execute(sql)
            source = io.StringIO(env("MATRIX_COPY_CSV"))
            cur.copy_expert(f"COPY {env('MATRIX_COPY_TABLE')} FROM STDIN WITH (FORMAT csv)", source)
            return one(env("MATRIX_COPY_CHECK"))
        if check == "cursor":
            conn.autocommit = False  # a named cursor (DECLARE ... CURSOR) lives in a transaction
            named = conn.cursor(name="matrix_cursor")
            named.itersize = int(env("MATRIX_CURSOR_FETCH"))
            named.execute(env("MATRIX_CURSOR_SQL"))
            keys = [r[0] for r in named]
            named.close()
            conn.commit()
            return [str(len(keys)), str(sum(keys))]
        if check == "errors":
            states = []
            for sql in env("MATRIX_ERRORS").split("\n"):
                try:
                    cur.execute(sql)
                    states.append("no error")
                except psycopg2.Error as exc:
                    states.append(str(exc.pgcode))
            return [*states, *one(env("MATRIX_CHECK_SQL"))]
        if check == "cancel":
            timer = _after(0.5, conn.cancel)
            try:
                cur.execute(env("MATRIX_LONG_SQL"))
                outcome = "not cancelled"
            except psycopg2.Error as exc:
                outcome = str(exc.pgcode)
            timer.join()
            return [outcome, *one(env("MATRIX_CHECK_SQL"))]
        if check == "abandon":
            _after(0.1, lambda: emit(check, "value", "started"))  # the harness kills this process then
            cur.execute(env("MATRIX_LONG_SQL"))
            return "finished"
        raise ValueError(f"unknown check {check}")
    finally:
        conn.close()


def _sqlalchemy(check: str, driver: str) -> Any:
    import sqlalchemy as sa
    from sqlalchemy.engine import URL

    url = URL.create(
        f"postgresql+{driver}",
        username=env("PGUSER"),
        password=env("PGPASSWORD") or None,
        host=env("PGHOST"),
        port=int(env("PGPORT")),
        database=env("PGDATABASE"),
    )
    engine = sa.create_engine(url, connect_args={"connect_timeout": 10}, poolclass=sa.pool.NullPool)

    def sqlstate(exc: sa.exc.DBAPIError) -> str:
        orig = exc.orig
        return str(getattr(orig, "sqlstate", None) or getattr(orig, "pgcode", None))

    try:
        with engine.connect() as conn:
            if check == "connect":
                return texts(conn.execute(sa.text(env("MATRIX_CHECK_SQL"))).one())
            if check == "metadata":
                inspector = sa.inspect(conn)
                return {
                    "tables": inspector.get_table_names(),
                    "columns": [c["name"] for c in inspector.get_columns("orders")],
                    "pk": inspector.get_pk_constraint("orders")["constrained_columns"],
                }
            if check == "prepared_join":
                # psycopg 3 prepares a statement on the server from its fifth execution; psycopg2 never does.
                join = sa.text(re.sub(r"\$(\d+)", r":p\1", env("MATRIX_JOIN_SQL")))
                return [texts(conn.execute(join, {"p1": r, "p2": d, "p3": p}).one()) for r, d, p in join_params()]
            if check == "cursor":
                keys: list[int] = []
                result = conn.execution_options(stream_results=True, max_row_buffer=int(env("MATRIX_CURSOR_FETCH")))
                for row in result.execute(sa.text(env("MATRIX_CURSOR_SQL"))):
                    keys.append(row[0])
                return [str(len(keys)), str(sum(keys))]
            if check == "errors":
                states = []
                for sql in env("MATRIX_ERRORS").split("\n"):
                    try:
                        conn.execute(sa.text(sql))
                        states.append("no error")
                    except sa.exc.DBAPIError as exc:
                        states.append(sqlstate(exc))
                    conn.rollback()
                return [*states, *texts(conn.execute(sa.text(env("MATRIX_CHECK_SQL"))).one())]
            if check == "cancel":
                raw: Any = conn.connection.driver_connection
                timer = _after(0.5, raw.cancel_safe if driver == "psycopg" else raw.cancel)
                try:
                    conn.execute(sa.text(env("MATRIX_LONG_SQL")))
                    outcome = "not cancelled"
                except sa.exc.DBAPIError as exc:
                    outcome = sqlstate(exc)
                timer.join()
                conn.rollback()
                return [outcome, *texts(conn.execute(sa.text(env("MATRIX_CHECK_SQL"))).one())]
            if check == "abandon":
                _after(0.1, lambda: emit(check, "value", "started"))  # the harness kills this process then
                conn.execute(sa.text(env("MATRIX_LONG_SQL")))
                return "finished"
            raise ValueError(f"unknown check {check}")
    finally:
        engine.dispose()


def run(client: str, check: str) -> Any:
    if client == "asyncpg":
        return asyncio.run(_asyncpg(check))
    if client == "psycopg2":
        return _psycopg2(check)
    if client in ("sqlalchemy-psycopg", "sqlalchemy-psycopg2"):
        return _sqlalchemy(check, client.removeprefix("sqlalchemy-"))
    raise ValueError(f"unknown client {client}")


def main() -> None:
    client, *checks = sys.argv[1:]
    for check in checks:
        try:
            emit(check, "value", run(client, check))
        except Exception as exc:
            state = getattr(exc, "sqlstate", None) or getattr(exc, "pgcode", None)
            orig = getattr(exc, "orig", None)
            state = state or getattr(orig, "sqlstate", None) or getattr(orig, "pgcode", None)
            emit(check, "error", f"{state or type(exc).__name__}: {str(exc).strip()[:500]}")


if __name__ == "__main__":
    main()
