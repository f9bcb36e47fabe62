"""A statement nobody waits for stops: a client gone mid-query gets it cancelled, and statement_timeout holds.

Against a real PostgreSQL (under both relays) and the embedded DuckDB backend. The
clients that die are raw sockets, so the test decides exactly how they go: a FIN (the
process exited) or a RST (it was killed with data unread). Every wait is a poll with a
generous bound, far below how long the abandoned statement would otherwise run.
"""

from __future__ import annotations

import os
import socket
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import duckdb
import psycopg
import pytest
from psycopg.conninfo import conninfo_to_dict, make_conninfo

from rlqopt.server.proxy import ProxyConfig, ProxyServer, RewriteOutcome, running_in_thread, wire
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from tests.api_support import wait_for
from tests.test_proxy_pg import _closed_handbacks, _sessions_end

PG_SLEEP = "SELECT pg_sleep(60)"
# A candidate for interception (two relations after FROM): through the test rewriter it runs in tracking mode.
PG_SLEEP_TRACKED = "SELECT pg_sleep(60) FROM (VALUES (1)) a, (VALUES (2)) b"
# About 10^13 rows to count: DuckDB does some 4 * 10^9 a second on this machine, so most of an hour.
DUCK_LONG = "SELECT count(*) FROM range(10000000) a, range(1000000) b"
GONE_WITHIN_S = 20.0  # the abandoned statements run for a minute (PostgreSQL) or far longer (DuckDB)


class _SameText:
    """A rewriter that 'rewrites' every candidate to itself: the proxy then runs it with the forced order, tracked."""

    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome:
        return RewriteOutcome(sql, "test: the same text", 0.0)


@pytest.fixture(scope="module", params=[True, False], ids=["c-relay", "python-relay"])
def pg_proxy(pg_dsn: str, request: pytest.FixtureRequest) -> Iterator[ProxyServer]:
    info = conninfo_to_dict(pg_dsn)
    config = ProxyConfig(
        listen_port=0,
        upstream_host=str(info.get("host", "127.0.0.1")),
        upstream_port=int(info.get("port", 5432)),
        c_relay=request.param,
        guard=False,  # the tracked case needs its rewrite to run
    )
    with running_in_thread(ProxyServer(config, rewriter=_SameText())) as server:
        yield server


@pytest.fixture(scope="module")
def duck_proxy(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ProxyServer]:
    path: Path = tmp_path_factory.mktemp("duck") / "cancel.duckdb"
    duckdb.connect(str(path)).close()
    config = ProxyConfig(backend="duckdb", duckdb_path=path, listen_port=0, duck_auth=DuckAuth(trust=True))
    with running_in_thread(ProxyServer(config)) as server:
        yield server


def _via(pg_dsn: str, proxy: ProxyServer) -> str:
    info = conninfo_to_dict(pg_dsn)
    info.update(host="127.0.0.1", port=proxy.port)
    return make_conninfo(**info)  # type: ignore[arg-type]


def _duck_dsn(proxy: ProxyServer) -> str:
    return f"host=127.0.0.1 port={proxy.port} user=demo dbname=cancel"


@dataclass
class _RawClient:
    """A client session on a bare socket, past startup: it sends a Query and dies without reading the answer."""

    sock: socket.socket

    @classmethod
    def connect(cls, port: int, params: dict[str, str]) -> _RawClient:
        sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        sock.sendall(wire.startup_message(params))
        frames = wire.FrameBuffer(max_length=None)
        while True:
            chunk = sock.recv(65536)
            assert chunk, "the proxy closed the connection during startup"
            frames.feed(chunk)
            for frame in frames.frames():
                assert frame.type != b"E", wire.error_fields(frame.body)
                if frame.type == b"Z":
                    return cls(sock)

    def send_query(self, sql: str) -> None:
        self.sock.sendall(wire.message(b"Q", sql.encode() + b"\0"))

    def die(self, how: str) -> None:
        if how == "reset":  # SO_LINGER 0: close() sends RST, as when a killed process leaves data unread
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        self.sock.close()


def _active(admin: psycopg.Connection[tuple[object, ...]], app: str, sql: str) -> object:
    """The pid of the backend running `sql` for client `app`, or None."""
    row = admin.execute(
        "SELECT pid FROM pg_stat_activity WHERE application_name = %s AND state = 'active' AND query = %s",
        (app, sql),
    ).fetchone()
    return None if row is None else row[0]


# -- PostgreSQL ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("sql", "how"),
    [(PG_SLEEP, "eof"), (PG_SLEEP, "reset"), (PG_SLEEP_TRACKED, "reset")],
    ids=["fast-eof", "fast-reset", "tracked-reset"],
)
def test_a_client_gone_mid_query_gets_its_backend_cancelled(
    pg_proxy: ProxyServer, pg_dsn: str, sql: str, how: str
) -> None:
    info = conninfo_to_dict(pg_dsn)
    app = f"rlqopt-cancel-{how}-{len(sql)}"
    before = _sessions_end(pg_proxy, 0)
    client = _RawClient.connect(
        pg_proxy.port, {"user": str(info["user"]), "database": str(info["dbname"]), "application_name": app}
    )
    client.send_query(sql)
    with psycopg.connect(pg_dsn, autocommit=True) as admin:
        pid = wait_for(lambda: _active(admin, app, sql), timeout_s=GONE_WITHIN_S, what="the query to start upstream")
        client.die(how)
        wait_for(
            lambda: admin.execute("SELECT pid FROM pg_stat_activity WHERE pid = %s", (pid,)).fetchone() is None,
            timeout_s=GONE_WITHIN_S,
            what=f"backend {pid} to stop (its pg_sleep would run for 60 s)",
        )
    after = _sessions_end(pg_proxy, 0)
    assert after["disconnect_cancels"] == before["disconnect_cancels"] + 1  # type: ignore[operator]
    if sql == PG_SLEEP_TRACKED:
        assert after["rewritten"] == before["rewritten"] + 1  # type: ignore[operator]
    elif pg_proxy.config.c_relay:  # the C relay had the session when the client died, and handed it back
        assert _closed_handbacks(after) == _closed_handbacks(before) + 1


def test_a_client_gone_while_idle_costs_no_cancel(pg_proxy: ProxyServer, pg_dsn: str) -> None:
    before = _sessions_end(pg_proxy, 0)
    conn = psycopg.connect(_via(pg_dsn, pg_proxy), autocommit=True)
    assert conn.execute("SELECT %s::int + 1", (41,)).fetchone() == (42,)  # extended protocol: Sync answered
    assert conn.execute("SELECT 'simple'").fetchone() == ("simple",)
    gone = socket.socket(fileno=os.dup(conn.pgconn.socket))
    gone.shutdown(socket.SHUT_RDWR)
    gone.close()
    after = _sessions_end(pg_proxy, 0)
    assert after["disconnect_cancels"] == before["disconnect_cancels"]
    assert after["sessions_opened"] == before["sessions_opened"] + 1  # type: ignore[operator]
    conn.close()


# -- DuckDB ------------------------------------------------------------------------------------


def test_a_duckdb_client_gone_mid_statement_frees_the_backend(duck_proxy: ProxyServer) -> None:
    """A client that vanishes mid-statement has its statement interrupted and its session ended, as on
    PostgreSQL; other sessions are served meanwhile (reads run side by side on this backend)."""
    before = _sessions_end(duck_proxy, 0)
    client = _RawClient.connect(duck_proxy.port, {"user": "a", "database": "cancel"})
    client.send_query(DUCK_LONG)
    wait_for(
        lambda: duck_proxy.metrics.snapshot()["queries"] == before["queries"] + 1,  # type: ignore[operator]
        timeout_s=GONE_WITHIN_S,
        what="the long statement to start",
    )
    with psycopg.connect(_duck_dsn(duck_proxy), autocommit=True) as conn:
        assert conn.execute("SELECT 6 * 7").fetchone() == (42,)  # not queued behind the long statement
    client.die("reset")
    after = _sessions_end(duck_proxy, 0)  # the abandoned session ends: its statement was interrupted
    assert after["disconnect_cancels"] == before["disconnect_cancels"] + 1  # type: ignore[operator]


# -- statement_timeout: native on PostgreSQL, kept by the proxy on DuckDB; both must look alike ------------


def _check_statement_timeout(dsn: str, long_sql: str, long_with_param: tuple[str, tuple[int]]) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        assert conn.execute("SHOW statement_timeout").fetchone() == ("0",)
        conn.execute("SET statement_timeout = 200")
        assert conn.execute("SHOW statement_timeout").fetchone() == ("200ms",)
        for sql, params in ((long_sql, None), long_with_param):  # simple protocol, then extended
            backstop = threading.Timer(GONE_WITHIN_S, conn.cancel_safe)  # a timeout that never fires still ends
            backstop.start()
            with pytest.raises(psycopg.errors.QueryCanceled) as caught:
                conn.execute(sql, params)
            backstop.cancel()
            assert caught.value.sqlstate == "57014"
            assert caught.value.diag.message_primary == "canceling statement due to statement timeout"
            assert conn.execute("SELECT 1").fetchone() == (1,)
        conn.execute("SET statement_timeout TO '1.5s'")
        assert conn.execute("SHOW statement_timeout").fetchone() == ("1500ms",)
        conn.execute("SET SESSION statement_timeout = '2 min'")
        assert conn.execute("SHOW statement_timeout").fetchone() == ("2min",)
        with pytest.raises(psycopg.errors.InvalidParameterValue, match='"soon"'):
            conn.execute("SET statement_timeout = 'soon'")
        with pytest.raises(psycopg.errors.InvalidParameterValue, match="outside the valid range"):
            conn.execute("SET statement_timeout = -1")
        assert conn.execute("SHOW statement_timeout").fetchone() == ("2min",)
        conn.execute("RESET statement_timeout")
        assert conn.execute("SHOW statement_timeout").fetchone() == ("0",)
        conn.execute("SET statement_timeout = 100")
        conn.execute("SET statement_timeout TO DEFAULT")
        assert conn.execute("SHOW statement_timeout").fetchone() == ("0",)


def test_statement_timeout_on_postgres(pg_proxy: ProxyServer, pg_dsn: str) -> None:
    _check_statement_timeout(_via(pg_dsn, pg_proxy), PG_SLEEP, ("SELECT pg_sleep(%s)", (60,)))


def test_statement_timeout_on_duckdb(duck_proxy: ProxyServer) -> None:
    before = _sessions_end(duck_proxy, 0)
    with_param = ("SELECT count(*) FROM range(%s) a, range(1000000) b", (10_000_000,))
    _check_statement_timeout(_duck_dsn(duck_proxy), DUCK_LONG, with_param)
    after = _sessions_end(duck_proxy, 0)
    assert after["disconnect_cancels"] == before["disconnect_cancels"]  # a timeout is not a disconnect
