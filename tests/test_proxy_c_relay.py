"""The C relay (`server/proxy/_relay.c`) on socket pairs: what it forwards, what it hands back, and the state
it hands back with, which must be exactly what the Python relay's fast mode would have reached."""

from __future__ import annotations

import contextlib
import select
import socket
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rlqopt.server.proxy import _relay, wire
from rlqopt.server.proxy.offload import REASONS, Handback
from tests.proxy_support import NOTED_REPLY, socketless_session

_MAX_MESSAGE = 1 << 20


@pytest.fixture
def engine() -> Iterator[_relay.Engine]:
    relay = _relay.Engine(_MAX_MESSAGE)
    thread = threading.Thread(target=relay.run, daemon=True)
    thread.start()
    yield relay
    relay.stop()
    thread.join(5)
    assert not thread.is_alive(), "the relay thread did not stop"


@dataclass
class _Wired:
    """A session attached to the relay: `client` and `server` are the far ends a test speaks from."""

    engine: _relay.Engine
    key: int
    client: socket.socket
    server: socket.socket
    kept: tuple[socket.socket, socket.socket]  # the relay's ends, kept open while it may use them

    def handback(self, *, detach: bool = False) -> Handback:
        if detach:
            self.engine.detach(self.key)
        ready, _, _ = select.select([self.engine.fileno()], [], [], 5)
        assert ready, "the relay handed nothing back within 5 s"
        items = self.engine.collect()
        assert len(items) == 1
        return Handback(*items[0])


_keys = iter(range(1, 1 << 30))


def _attach(engine: _relay.Engine, *, syncs_out: int = 0, status: str = "I") -> _Wired:
    client, client_relay = socket.socketpair()
    relay_up, server = socket.socketpair()
    for end in (client_relay, relay_up):
        end.setblocking(False)
    key = next(_keys)
    engine.attach(key, client_relay.fileno(), relay_up.fileno(), syncs_out, False, status)
    return _Wired(engine, key, client, server, (client_relay, relay_up))


def _receive(sock: socket.socket, n: int) -> bytes:
    sock.settimeout(5)
    data = bytearray()
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        assert chunk, f"closed after {len(data)} of {n} bytes"
        data += chunk
    return bytes(data)


def _nothing_more(sock: socket.socket) -> bool:
    return not select.select([sock], [], [], 0.05)[0]


def _query(sql: str) -> bytes:
    return wire.message(b"Q", sql.encode() + b"\0")


def test_harmless_traffic_is_forwarded_byte_exact_and_counted(engine: _relay.Engine) -> None:
    wired = _attach(engine)
    simple = _query("SELECT abalance FROM pgbench_accounts WHERE aid = 7;")
    # Commas without SELECT (an INSERT's values) cannot be a candidate: they stay in C.
    extended = (
        wire.parse("", "INSERT INTO t VALUES ($1, $2)")
        + wire.bind("", "")
        + wire.describe("P", "")
        + wire.execute("")
        + wire.SYNC
    )
    wired.client.sendall(simple + extended)
    assert _receive(wired.server, len(simple + extended)) == simple + extended
    reply = (
        wire.row_description([wire.Column("abalance", 23)])
        + wire.data_row([b"0"])
        + wire.command_complete("SELECT 1")
        + wire.ready_for_query("I")
        + wire.message(b"1")
        + wire.message(b"2")
        + wire.message(b"n")
        + wire.command_complete("INSERT 0 1")
        + wire.ready_for_query("T")
    )
    wired.server.sendall(reply)
    assert _receive(wired.client, len(reply)) == reply
    back = wired.handback(detach=True)
    assert REASONS[back.reason] == "detached"
    assert (back.syncs_out, back.unsynced, back.status, back.helpers_gone) == (0, False, "T", False)
    assert back.client_bytes == back.to_upstream == back.to_client == back.scan == b"" and back.skip == 0
    counters = engine.counters()
    assert counters["queries"] == 2 and counters["attached"] == 1  # the Query and the Execute


@pytest.mark.parametrize(
    "message",
    [
        _query("SELECT * FROM a, b WHERE a.id = b.id"),
        _query("select 1 from a JOIN b on true"),
        _query("SET rlqopt.enabled = off"),
        wire.parse("s1", "SELECT $1::int FROM a, b"),
        wire.message(b"d", b"1\t2\n"),  # COPY data: Python's
        wire.message(b"X"),
        wire.message(b"?", b"junk"),  # unknown: Python words the error
    ],
    ids=["comma-select", "join", "session-switch", "parse-candidate", "copy-data", "terminate", "unknown"],
)
def test_a_message_that_needs_python_goes_back_with_everything_after_it(
    engine: _relay.Engine, message: bytes
) -> None:
    wired = _attach(engine)
    before, after = _query("SELECT 1"), _query("SELECT 2")
    wired.client.sendall(before + message + after)
    assert _receive(wired.server, len(before)) == before
    back = wired.handback()
    assert REASONS[back.reason] == "python"
    assert back.client_bytes == message + after
    assert back.syncs_out == 1  # the first Query's answer is still owed
    assert _nothing_more(wired.server)


def test_half_a_message_goes_back_with_its_bytes(engine: _relay.Engine) -> None:
    wired = _attach(engine)
    whole = _query("SELECT 1")
    half = _query("SELECT " + "x" * 80)[:20]
    wired.client.sendall(whole + half)
    assert _receive(wired.server, len(whole)) == whole
    back = wired.handback()
    assert (REASONS[back.reason], back.client_bytes) == ("partial", half)


def test_a_length_over_the_limit_goes_back_unforwarded(engine: _relay.Engine) -> None:
    wired = _attach(engine)
    oversized = b"Q" + (_MAX_MESSAGE + 1).to_bytes(4, "big") + b"SELECT"
    wired.client.sendall(oversized)
    back = wired.handback()
    assert (REASONS[back.reason], back.client_bytes) == ("python", oversized)
    assert _nothing_more(wired.server)


def test_a_closed_client_hands_the_session_back(engine: _relay.Engine) -> None:
    wired = _attach(engine)
    wired.client.close()
    assert REASONS[wired.handback().reason] == "closed"


@pytest.mark.parametrize("cut", range(0, len(NOTED_REPLY) + 1, 23))
def test_server_scan_state_matches_the_python_fast_mode(engine: _relay.Engine, cut: int) -> None:
    """Cut anywhere (twice), the relay hands back the state Python's `_scan_fast` reaches on the same reads."""
    for cut2 in range(cut, len(NOTED_REPLY) + 1, 37):
        parts = [p for p in (NOTED_REPLY[:cut], NOTED_REPLY[cut:cut2]) if p]  # stop before the rest: mid-message state
        python = socketless_session()
        python._syncs_out, python._helpers_ready = 2, True
        errors_before = engine.counters()["server_errors"]
        wired = _attach(engine, syncs_out=2)
        for part in parts:
            wired.server.sendall(part)  # one read each: the next part goes only after this one came through
            assert _receive(wired.client, len(part)) == part
            python._scan_fast(part)
        back = wired.handback(detach=True)
        assert (back.status, back.syncs_out, back.scan, back.skip, not back.helpers_gone) == (
            python.status,
            python._syncs_out,
            bytes(python._scan),
            python._skip,
            python._helpers_ready,
        ), (cut, cut2)
        assert engine.counters()["server_errors"] - errors_before == python._metrics.server_errors


def test_a_reply_bigger_than_the_socket_buffers_arrives_whole(engine: _relay.Engine) -> None:
    """The client reads nothing for a while: the relay must keep what the socket refuses, in order."""
    wired = _attach(engine)
    rows = b"".join(wire.data_row([bytes([65 + i % 26]) * 1000]) for i in range(8000))
    reply = rows + wire.command_complete("SELECT 8000") + wire.ready_for_query("I")
    sender = threading.Thread(target=wired.server.sendall, args=(reply,))
    sender.start()
    select.select([], [], [], 0.3)  # let the relay fill the client socket and hold the rest
    assert _receive(wired.client, len(reply)) == reply
    sender.join(5)
    back = wired.handback(detach=True)
    assert (back.status, back.to_client, back.scan, back.skip) == ("I", b"", b"", 0)


def _needs_python(sql: str) -> bool:
    """The lexical rule, restated from the docs: what may be a candidate or the session switch."""
    text = sql.lower()
    return "rlqopt" in text or ("select" in text and ("," in text or "join" in text))


_STATEMENTS = [
    "SELECT abalance FROM pgbench_accounts WHERE aid = 1",
    "INSERT INTO t VALUES ($1, $2)",
    "UPDATE t SET a = 1 WHERE b = 2",
    "SELECT * FROM a, b",
    "select x from a Join b on a.i = b.i",
    "WITH c AS (SELECT 1) SELECT * FROM c",
    "reset RLQOPT.enabled",
    "SELECT 'jOiN', 1",
    "BEGIN",
]


@st.composite
def _stream(draw: st.DrawFn) -> tuple[bytes, list[tuple[bytes, bool, int, bool | None]]]:
    """Client messages, each with (bytes, needs Python, answers owed after it, unsynced after it or None)."""
    out = []
    for _ in range(draw(st.integers(1, 12))):
        kind = draw(st.sampled_from("QPBDESHCFXd"))
        sql = draw(st.sampled_from(_STATEMENTS))
        message = {
            "Q": _query(sql),
            "P": wire.parse(draw(st.sampled_from(["", "s1"])), sql),
            "B": wire.bind("", ""),
            "D": wire.describe("P", ""),
            "E": wire.execute(""),
            "S": wire.SYNC,
            "H": wire.message(b"H"),
            "C": wire.close("S", "s1"),
            "F": wire.message(b"F", b"\0\0\0\1\0\0\0\0\0\0"),
            "X": wire.message(b"X"),
            "d": wire.message(b"d", b"row\n"),
        }[kind]
        needs = kind in "Xd" or (kind in "QP" and _needs_python(sql))
        out.append((message, needs, int(kind in "QSF"), {"S": False, "Q": None, "F": None, "H": None}.get(kind, True)))
    return b"".join(m for m, *_ in out), out


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(_stream())
def test_any_client_stream_is_split_at_the_first_message_python_must_see(
    engine: _relay.Engine, stream: tuple[bytes, list[tuple[bytes, bool, int, bool | None]]]
) -> None:
    """What goes upstream is whole messages Python need not see, up to the first one it must; the rest comes back
    (from the hand-back, or still unread in the socket if the relay read the stream in parts), and the answers
    owed and the unsynced flag are those of the messages forwarded."""
    data, messages = stream
    wired = _attach(engine)
    wired.client.sendall(data)
    harmless = next((i for i, m in enumerate(messages) if m[1]), len(messages))  # messages before the first
    expected = b"".join(m[0] for m in messages[:harmless])
    got = bytearray()
    while len(got) < len(expected):  # until all of it came through, or the relay handed the session back early
        ready, _, _ = select.select([wired.server.fileno(), engine.fileno()], [], [], 5)
        assert ready, "neither forwarded nor handed back within 5 s"
        if wired.server.fileno() not in ready:
            break
        got += wired.server.recv(1 << 20)
    back = wired.handback(detach=harmless == len(messages) and len(got) == len(expected))
    wired.server.setblocking(False)
    with contextlib.suppress(BlockingIOError):
        got += wired.server.recv(1 << 20)
    client_relay = wired.kept[0]
    unread = b""
    with contextlib.suppress(BlockingIOError):
        unread = client_relay.recv(1 << 20)
    assert bytes(got) + back.client_bytes + unread == data
    sent = 0
    while sent < harmless and len(b"".join(m[0] for m in messages[: sent + 1])) <= len(got):
        sent += 1
    assert bytes(got) == b"".join(m[0] for m in messages[:sent]), "only whole messages go upstream"
    assert sent == harmless or REASONS[back.reason] == "partial"
    if sent < len(messages):
        assert REASONS[back.reason] in ("python", "partial")
    unsynced = False
    for _, _, _, after in messages[:sent]:
        unsynced = unsynced if after is None else after
    assert back.syncs_out == sum(m[2] for m in messages[:sent])
    assert back.unsynced == unsynced


def test_a_server_message_shorter_than_its_header_is_stepped_over(engine: _relay.Engine) -> None:
    """PostgreSQL never sends one; a broken server must not make the scan read past what it received."""
    wired = _attach(engine, syncs_out=1)
    broken = b"C\0\0\0\2" + b"Z\0\0\0\4" + wire.ready_for_query("I")
    wired.server.sendall(broken)
    assert _receive(wired.client, len(broken)) == broken
    back = wired.handback(detach=True)
    assert (back.status, back.syncs_out, back.scan, back.skip) == ("I", 0, b"", 0)


def test_a_stopped_engine_refuses_sessions_and_hands_back_those_it_had() -> None:
    relay = _relay.Engine(_MAX_MESSAGE)
    thread = threading.Thread(target=relay.run, daemon=True)
    thread.start()
    wired = _attach(relay)
    relay.stop()
    thread.join(5)
    assert REASONS[wired.handback().reason] == "detached"
    with pytest.raises(RuntimeError, match="stopped"):
        _attach(relay)
