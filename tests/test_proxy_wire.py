"""Protocol framing and the proxy's text checks, as pure functions (no sockets, no engines)."""

from __future__ import annotations

import datetime as dt
import struct
from decimal import Decimal

import pytest

from rlqopt.optimizer.arms.hints import Arm, Proposal
from rlqopt.optimizer.templates import template_id
from rlqopt.server.proxy import wire
from rlqopt.server.proxy.duckdb import params as duck_params
from rlqopt.server.proxy.duckdb import types as duck_types
from rlqopt.server.proxy.duckdb import values as duck_values
from rlqopt.server.proxy.planning.interceptor import Decision
from rlqopt.server.proxy.planning.statement_text import is_candidate, session_switch
from rlqopt.server.proxy.wire import FrameBuffer, ProtocolViolation
from tests.proxy_support import NOTED_REPLY, socketless_session

# A prepared statement the interceptor decided to run as a rewrite (the state a rewritten Parse leaves).
REWRITTEN = Decision(Proposal(Arm("learned"), "SELECT 1", ()), None, False, "t", "db", "SELECT 1")


def _bind(portal: str, stmt: str, params: list[bytes | None]) -> bytes:
    body = portal.encode() + b"\0" + stmt.encode() + b"\0" + struct.pack("!hh", 1, 0) + struct.pack("!h", len(params))
    for p in params:
        body += struct.pack("!i", -1) if p is None else struct.pack("!I", len(p)) + p
    return wire.message(b"B", body + struct.pack("!hh", 1, 0))


def test_frames_survive_any_split_point() -> None:
    stream = wire.message(b"Q", b"SELECT 1\0") + _bind("", "s1", [b"42", None]) + wire.SYNC
    for cut in range(len(stream) + 1):
        buf = FrameBuffer(max_length=1024, allowed=wire.FRONTEND_TYPES)
        buf.feed(stream[:cut])
        frames = list(buf.frames())
        buf.feed(stream[cut:])
        frames += list(buf.frames())
        assert [f.type for f in frames] == [b"Q", b"B", b"S"]
        assert b"".join(f.raw for f in frames) == stream
        assert not buf.partial


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"Q\0\0\0\3", "invalid length 3"),
        (b"Q\xff\xff\xff\xff", "exceeds"),
        (b"y\0\0\0\4", "unknown message type"),
    ],
)
def test_bad_headers_are_rejected_at_once(data: bytes, message: str) -> None:
    buf = FrameBuffer(max_length=1024, allowed=wire.FRONTEND_TYPES)
    buf.feed(data)
    with pytest.raises(ProtocolViolation, match=message):
        list(buf.frames())


def test_bind_round_trip() -> None:
    msg = wire.parse_bind(_bind("p", "s1", [b"42", None, b""])[5:])
    assert (msg.portal, msg.statement, msg.params) == ("p", "s1", (b"42", None, b""))
    assert wire.bind_names(_bind("p", "s1", [])[5:]) == ("p", "s1")
    with pytest.raises(ProtocolViolation):
        wire.parse_bind(_bind("p", "s1", [b"42"])[5:-6])


def test_startup_params() -> None:
    raw = wire.startup_message({"user": "u", "database": "d"})
    assert wire.parse_startup_header(raw[:4]) == len(raw)
    assert wire.parse_startup_params(raw[8:]) == {"user": "u", "database": "d"}
    with pytest.raises(ProtocolViolation, match="without a value"):
        wire.parse_startup_params(b"user\0\0")
    with pytest.raises(ProtocolViolation, match="startup packet length"):
        wire.parse_startup_header(struct.pack("!I", 20000))


def test_error_response_fields() -> None:
    fields = wire.error_fields(wire.error_response("boom", code="42601")[5:])
    assert fields == {"S": "ERROR", "V": "ERROR", "C": "42601", "M": "boom"}


@pytest.mark.parametrize(
    ("sql", "params", "expected"),
    [
        ("SELECT * FROM a, b, c WHERE a.x = b.x", False, True),
        ("  /* hint */ -- c\n with q as (select 1) select * from a join b on true", False, True),
        ("SELECT abalance FROM pgbench_accounts WHERE aid = $1", True, False),
        ("SELECT * FROM a, b WHERE a.x = $1", False, False),
        ("SELECT * FROM a, b WHERE a.x = $1", True, True),
        ("SELECT 1, 2", False, False),
        ("SELECT abalance FROM pgbench_accounts WHERE aid = 7;", False, False),  # no comma, no join: rejected first
        ("SELECT a, b FROM t WHERE k = 1", False, False),  # a comma before FROM only
        ("SELECT * FROM A JOIN B USING (k)", False, True),
        ("UPDATE a SET x = 1 FROM b, c", False, False),
        ("SELECT * FROM a, b; SELECT 1", False, False),
        ("SELECT * FROM a, b;", False, True),
        ("SELECT n.nspname FROM pg_catalog.pg_class c LEFT JOIN pg_catalog.pg_namespace n ON true", False, False),
    ],
)
def test_candidate_filter(sql: str, params: bool, expected: bool) -> None:
    assert is_candidate(sql, allow_params=params) is expected


@pytest.mark.parametrize(
    ("sql", "value"),
    [
        ("SET rlqopt.enabled = off", False),
        ("set session rlqopt.enabled to 'on';", True),
        ("RESET rlqopt.enabled", True),
        ("SET rlqopt.enabled TO DEFAULT", True),
        ("SET rlqopt.enabled = maybe", None),
        ("SET work_mem = '4MB'", None),
    ],
)
def test_session_switch(sql: str, value: bool | None) -> None:
    assert session_switch(sql) is value


def test_fingerprint_ignores_literals_and_spacing_only() -> None:
    a = template_id("SELECT * FROM t WHERE x = 1 AND y = 'a'")
    assert a == template_id("select *  from t\nwhere x = 27 and y = 'it''s'")
    assert a != template_id("SELECT * FROM t WHERE z = 1 AND y = 'a'")


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (True, b"t"),
        (1.5, b"1.5"),
        (2.0, b"2"),
        (float("inf"), b"Infinity"),
        (Decimal("3.10"), b"3.10"),
        (dt.date(2020, 1, 2), b"2020-01-02"),
        (dt.datetime(2020, 1, 2, 3, 4, 5), b"2020-01-02 03:04:05"),
        (dt.timedelta(days=2, seconds=3661), b"2 days 01:01:01"),
        (b"\x01\xff", b"\\x01ff"),
        ([1, None, 3], b"{1,NULL,3}"),
        (None, None),
    ],
)
def test_duck_text_format(value: object, text: bytes | None) -> None:
    assert duck_values.to_text(value) == text


def test_duck_params_and_oids() -> None:
    assert duck_params.from_param(b"42", duck_types.INT8, False) == 42
    assert duck_params.from_param(struct.pack("!i", -7), duck_types.INT4, True) == -7
    assert duck_params.from_param(b"2.50", duck_types.NUMERIC, False) == Decimal("2.50")
    assert duck_params.from_param(b"x", 0, False) == "x"
    assert duck_params.from_param(b"\0\0\0\0", duck_types.DATE, True) == dt.date(2000, 1, 1)
    with pytest.raises(ValueError, match="OID 600"):  # point: no binary form here
        duck_params.from_param(b"\0" * 16, 600, True)
    assert duck_types.type_oid("DECIMAL(15,2)") == duck_types.NUMERIC
    assert duck_types.type_oid("INTEGER") == duck_types.INT4
    assert duck_types.type_oid("STRUCT(a INTEGER)") == duck_types.TEXT


def test_fast_mode_scan_survives_any_split() -> None:
    """The relay's fast mode reads only headers; replies cut anywhere must still update status and counters."""
    reply = NOTED_REPLY
    errors = 0
    for cut in range(len(reply) + 1):
        for cut2 in range(cut, len(reply) + 1, 13):
            session = socketless_session()
            session._syncs_out, session._helpers_ready = 2, True
            session._forced["s1"] = REWRITTEN
            for part in (reply[:cut], reply[cut:cut2], reply[cut2:]):
                if part:
                    session._scan_fast(part)
            assert (session.status, session._syncs_out, session._helpers_ready, session._forced) == (
                "I",
                0,
                False,
                {},
            )
            assert not session._scan and session._skip == 0
            errors += session._metrics.server_errors
    assert errors == sum(1 for c in range(len(reply) + 1) for _ in range(c, len(reply) + 1, 13))


def _reply(value: bytes, status: str = "I", error: bool = False) -> bytes:
    rows = wire.row_description([wire.Column("abalance", 23)]) + wire.data_row([value])
    body = wire.error_response("boom") if error else rows + wire.command_complete("SELECT 1")
    return body + wire.ready_for_query(status)


def test_fast_mode_learnt_layouts_note_what_a_walk_notes() -> None:
    """A reply layout seen twice is checked with one unpack afterwards; every note must equal the walk's.

    Replies of the same length but other message boundaries, other types, an error or another
    status must each be noted as a walk notes them, whichever layout was learnt first.
    """
    same_length = [
        _reply(b"0"),
        _reply(b"7"),  # same layout, other value: the learnt layout applies
        _reply(b"1", "T"),  # same layout, other status: read from the chunk
        # the same length with other boundaries: a shorter RowDescription, a longer DataRow
        wire.row_description([wire.Column("abalanc", 23)])
        + wire.data_row([b"00"])
        + wire.command_complete("SELECT 1")
        + wire.ready_for_query("I"),
        wire.row_description([wire.Column("abalance", 23)])
        + wire.data_row([b"000"])
        + wire.message(b"C", b"SELECT\0")
        + wire.ready_for_query("E"),
        wire.error_response("b" * (len(_reply(b"0")) - len(wire.error_response("")) - 6)) + wire.ready_for_query("E"),
    ]
    assert len({len(r) for r in same_length}) == 1
    for order in (same_length, same_length[::-1], same_length[1:] + same_length[:1]):
        quick, walked = socketless_session(), socketless_session()
        for reply in [order[0]] * 3 + order + order:
            quick._syncs_out = walked._syncs_out = 1
            quick._on_upstream_data(reply)
            walked._shapes.clear()
            walked._on_upstream_data(reply)
            assert (quick.status, quick._syncs_out, quick._skip, bytes(quick._scan)) == (
                walked.status,
                walked._syncs_out,
                0,
                b"",
            )
            assert quick._metrics.server_errors == walked._metrics.server_errors
        assert quick._shapes, "a repeated layout must be learnt"


def test_fast_mode_learnt_layout_is_not_used_while_tags_matter() -> None:
    """With a rewritten statement around, a DEALLOCATE must reach the tag check even in a learnt layout."""
    session = socketless_session()
    deallocate = wire.command_complete("DEALLOCATE ALL") + wire.ready_for_query("I")
    other = wire.command_complete("SELECT 1234567") + wire.ready_for_query("I")
    assert len(deallocate) == len(other)
    for _ in range(3):
        session._on_upstream_data(other)
    assert session._shapes
    session._forced["s1"] = REWRITTEN
    session._helpers_ready = True
    session._on_upstream_data(deallocate)
    assert (session._forced, session._helpers_ready) == ({}, False)


def test_hot_path_leaves_candidates_and_switches_to_the_general_way() -> None:
    """Only a Query with no comma, no join and no rlqopt in any case skips the framing."""
    session = socketless_session()
    sink = _Capture()
    session._up.transport = sink  # type: ignore[assignment]
    general: list[list[bytes]] = []
    session._process = lambda frames: general.append([f.raw for f in frames])  # type: ignore[method-assign]
    plain = wire.message(b"Q", b"SELECT abalance FROM pgbench_accounts WHERE aid = 7;\0")
    session._on_client_data(plain)
    assert bytes(sink.sent) == plain and not general
    for text in (b"SELECT * FROM a, b", b"SELECT * FROM a JOIN b ON true", b"SET RLQOPT.Enabled = off"):
        session._on_client_data(wire.message(b"Q", text + b"\0"))
    assert [len(g) for g in general] == [1, 1, 1] and bytes(sink.sent) == plain


class _Capture:
    """A transport that keeps what the session sends upstream."""

    def __init__(self) -> None:
        self.sent = bytearray()

    def write(self, data: bytes) -> None:
        self.sent += data

    def is_closing(self) -> bool:
        return False


def test_client_queries_cut_anywhere_reach_upstream_whole() -> None:
    """The one-Query hot path must leave a Query cut at any byte (even "Q\\0\\0") to the general framing."""
    import asyncio

    stream = wire.message(b"Q", b"SELECT 1\0") + wire.message(b"Q", b"SELECT abalance FROM t WHERE aid = 7\0")

    async def feed(cut: int) -> tuple[bytes, object, int]:
        session = socketless_session()
        sink = _Capture()
        session._up.transport = sink  # type: ignore[assignment]
        session._ended = asyncio.get_running_loop().create_future()
        for part in (stream[:cut], stream[cut:]):
            if part:
                session._on_client_data(part)
        failure = session._ended.result() if session._ended.done() else None
        if session._stall is not None:
            session._stall.cancel()
        return bytes(sink.sent), failure, session._syncs_out

    for cut in range(len(stream) + 1):
        assert asyncio.run(feed(cut)) == (stream, None, 2), f"cut at byte {cut}"
