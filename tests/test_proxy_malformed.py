"""Malformed protocol input: each gets an ErrorResponse or a clean close, quickly, and other sessions carry on."""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Iterator

import psycopg
import pytest
from psycopg.conninfo import conninfo_to_dict, make_conninfo

from rlqopt.server.proxy import ProxyConfig, ProxyServer, running_in_thread, wire

_TIMEOUT_S = 1.0  # the proxy's limit for a half-sent message in this module


@pytest.fixture(scope="module")
def proxy(pg_dsn: str) -> Iterator[ProxyServer]:
    info = conninfo_to_dict(pg_dsn)
    config = ProxyConfig(
        listen_port=0,
        upstream_host=str(info.get("host", "127.0.0.1")),
        upstream_port=int(info.get("port", 5432)),
        message_timeout_s=_TIMEOUT_S,
        max_message_bytes=1 << 20,
    )
    with running_in_thread(ProxyServer(config)) as server:
        yield server


@pytest.fixture(scope="module")
def bystander(proxy: ProxyServer, pg_dsn: str) -> Iterator[psycopg.Connection[tuple[object, ...]]]:
    """A well-behaved session open across every test; it must keep working."""
    info = conninfo_to_dict(pg_dsn)
    info["port"] = proxy.port
    with psycopg.connect(make_conninfo(**info), autocommit=True) as conn:  # type: ignore[arg-type]
        yield conn


def _connect(proxy: ProxyServer) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", proxy.port), timeout=5)
    return sock


def _read_all(sock: socket.socket, deadline_s: float = 5.0) -> bytes:
    """Everything the proxy sends until it closes the connection (fails the test if it never does)."""
    sock.settimeout(deadline_s)
    data = bytearray()
    while True:
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            pytest.fail(f"the proxy neither answered nor closed within {deadline_s}s (got {bytes(data)!r})")
        if not chunk:
            return bytes(data)
        data += chunk


def _frames(data: bytes) -> list[wire.Frame]:
    buf = wire.FrameBuffer(max_length=None)
    buf.feed(data)
    return list(buf.frames())


def _session(proxy: ProxyServer, pg_dsn: str) -> socket.socket:
    """A raw socket past startup (trust auth) and the first ReadyForQuery."""
    info = conninfo_to_dict(pg_dsn)
    sock = _connect(proxy)
    sock.sendall(wire.startup_message({"user": str(info["user"]), "database": str(info["dbname"])}))
    got = bytearray()
    while not got.endswith(wire.ready_for_query("I")):
        chunk = sock.recv(65536)
        assert chunk, f"proxy closed during startup: {bytes(got)!r}"
        got += chunk
    return sock


def _assert_error_then_close(sock: socket.socket, code: str = "08P01") -> dict[str, str]:
    start = time.perf_counter()
    frames = _frames(_read_all(sock))
    assert time.perf_counter() - start < 5.0
    errors = [wire.error_fields(f.body) for f in frames if f.type == b"E"]
    assert errors, f"expected an ErrorResponse before the close, got {frames}"
    assert errors[-1]["C"] == code
    return errors[-1]


def _still_fine(bystander: psycopg.Connection[tuple[object, ...]], proxy: ProxyServer, pg_dsn: str) -> None:
    assert bystander.execute("SELECT 1 + 1").fetchone() == (2,)
    fresh = _session(proxy, pg_dsn)
    fresh.sendall(wire.message(b"Q", b"SELECT 7\0"))
    reply = fresh.recv(65536)
    assert b"7" in reply and reply.endswith(wire.ready_for_query("I"))
    fresh.close()


def test_unknown_message_type(proxy: ProxyServer, pg_dsn: str, bystander: psycopg.Connection) -> None:
    sock = _session(proxy, pg_dsn)
    sock.sendall(b"y" + struct.pack("!I", 8) + b"abcd")
    fields = _assert_error_then_close(sock)
    assert "unknown message type" in fields["M"]
    _still_fine(bystander, proxy, pg_dsn)


@pytest.mark.parametrize("length", [0, 3])
def test_length_below_four(proxy: ProxyServer, pg_dsn: str, bystander: psycopg.Connection, length: int) -> None:
    sock = _session(proxy, pg_dsn)
    sock.sendall(b"Q" + struct.pack("!I", length))
    assert "invalid length" in _assert_error_then_close(sock)["M"]
    _still_fine(bystander, proxy, pg_dsn)


def test_oversized_length_is_refused_without_waiting(
    proxy: ProxyServer, pg_dsn: str, bystander: psycopg.Connection
) -> None:
    sock = _session(proxy, pg_dsn)
    sock.sendall(b"Q" + struct.pack("!I", 0x7FFFFFFF) + b"SELECT")
    start = time.perf_counter()
    assert "exceeds" in _assert_error_then_close(sock)["M"]
    assert time.perf_counter() - start < _TIMEOUT_S  # rejected on the header, not after a timeout
    _still_fine(bystander, proxy, pg_dsn)


def test_truncated_message_then_stall(proxy: ProxyServer, pg_dsn: str, bystander: psycopg.Connection) -> None:
    sock = _session(proxy, pg_dsn)
    sock.sendall(b"Q" + struct.pack("!I", 100) + b"SELECT 1")
    assert "incomplete message" in _assert_error_then_close(sock)["M"]
    _still_fine(bystander, proxy, pg_dsn)


def test_truncated_message_then_disconnect(proxy: ProxyServer, pg_dsn: str, bystander: psycopg.Connection) -> None:
    active = proxy.metrics.snapshot()["sessions_active"]
    sock = _session(proxy, pg_dsn)
    sock.sendall(b"P" + struct.pack("!I", 400) + b"\0SELECT")
    sock.close()
    deadline = time.monotonic() + 30  # a wait, not a timing: long enough for a loaded machine
    while proxy.metrics.snapshot()["sessions_active"] > active and time.monotonic() < deadline:
        time.sleep(0.05)
    # the session and its upstream were closed (an earlier test's session may close meanwhile: at most `active`)
    assert proxy.metrics.snapshot()["sessions_active"] <= active
    _still_fine(bystander, proxy, pg_dsn)


def test_query_without_terminator_is_relayed_to_the_server(
    proxy: ProxyServer, pg_dsn: str, bystander: psycopg.Connection
) -> None:
    sock = _session(proxy, pg_dsn)
    sock.sendall(wire.message(b"Q", b"SELECT 1"))  # no NUL: PostgreSQL words the rejection itself
    got = bytearray()
    while not got.endswith(wire.ready_for_query("I")):
        chunk = sock.recv(65536)
        assert chunk, "the session closed instead of answering"
        got += chunk
    assert [wire.error_fields(f.body)["C"] for f in _frames(bytes(got)) if f.type == b"E"] == ["08P01"]
    sock.sendall(wire.message(b"Q", b"SELECT 'usable'\0"))  # the server kept the session, so does the proxy
    assert b"usable" in sock.recv(65536)
    sock.close()
    _still_fine(bystander, proxy, pg_dsn)


@pytest.mark.parametrize(
    "packet",
    [
        struct.pack("!I", 4),  # shorter than any startup packet
        struct.pack("!II", 1 << 20, 196608),  # longer than PostgreSQL accepts
        struct.pack("!II", 8, 1234 << 16),  # a protocol version nobody speaks
        struct.pack("!II", 12, 196608) + b"user",  # parameters not NUL-terminated
        struct.pack("!II", 12, 80877102) + b"\0\0\0\1",  # a CancelRequest without its secret
    ],
)
def test_bad_startup_packets(proxy: ProxyServer, pg_dsn: str, bystander: psycopg.Connection, packet: bytes) -> None:
    sock = _connect(proxy)
    sock.sendall(packet)
    frames = _frames(_read_all(sock))
    assert all(f.type == b"E" for f in frames)  # an error or a plain close, nothing else
    _still_fine(bystander, proxy, pg_dsn)


def test_silent_client_is_dropped(proxy: ProxyServer, pg_dsn: str, bystander: psycopg.Connection) -> None:
    sock = _connect(proxy)
    sock.sendall(b"\0\0")  # half a length, then nothing
    frames = _frames(_read_all(sock))
    assert [wire.error_fields(f.body)["C"] for f in frames] == ["08P01"]
    _still_fine(bystander, proxy, pg_dsn)


def test_errors_are_counted(proxy: ProxyServer) -> None:
    assert proxy.metrics.snapshot()["errors"] >= 5
