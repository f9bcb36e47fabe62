"""PostgreSQL protocol v3 framing: splitting byte streams into messages, and building the messages the proxy sends.

Everything here is pure (bytes in, bytes or values out) so the framing rules can be
tested without sockets, and both backends (relay to PostgreSQL, embedded DuckDB)
share one definition of what a well-formed message is.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

PROTOCOL_V3 = 196608
SSL_REQUEST = 80877103
GSSENC_REQUEST = 80877104
CANCEL_REQUEST = 80877102
# PostgreSQL's own cap on a startup packet (MAX_STARTUP_PACKET_LENGTH).
MAX_STARTUP_LENGTH = 10000

# Every message type a v3 frontend may send once the session is set up.
FRONTEND_TYPES = frozenset(b"BCdcfDEHFpPQSX")

_HEADER = struct.Struct("!cI")
_INT32 = struct.Struct("!I")
_INT16 = struct.Struct("!h")


class ProtocolViolation(Exception):
    """The peer broke the framing rules; the session must answer with an error and close."""


class Frame(NamedTuple):
    """One typed message: `raw` is the exact bytes received, so a relay can forward it untouched.

    A NamedTuple rather than a dataclass: one is built per message on the relay's hot path.
    """

    type: bytes
    body: bytes
    raw: bytes


class FrameBuffer:
    """Accumulates received bytes and yields complete typed messages.

    A bad length is rejected as soon as the 5-byte header arrives, so an oversized or
    negative length never makes the proxy wait for (or buffer) bytes that will not come.
    """

    def __init__(self, *, max_length: int | None, allowed: frozenset[int] | None = None) -> None:
        self._buf = bytearray()
        self._max = max_length
        self._allowed = allowed

    def feed(self, data: bytes) -> None:
        self._buf += data

    @property
    def partial(self) -> bool:
        """True while part of a message has arrived but not all of it."""
        return len(self._buf) > 0

    def frames(self) -> list[Frame]:
        """Every complete message received so far, removed from the buffer; a partial one stays."""
        buf = self._buf
        out: list[Frame] = []
        pos = 0
        try:
            while len(buf) - pos >= 5:
                kind, length = _HEADER.unpack_from(buf, pos)
                if self._allowed is not None and kind[0] not in self._allowed:
                    raise ProtocolViolation(f"unknown message type {kind!r}")
                if length < 4:
                    raise ProtocolViolation(f"invalid length {length} in message {kind!r}")
                if self._max is not None and length > self._max:
                    raise ProtocolViolation(f"message {kind!r} of {length} bytes exceeds the {self._max}-byte limit")
                end = pos + 1 + length
                if end > len(buf):
                    break
                raw = bytes(buf[pos:end])
                out.append(Frame(kind, raw[5:], raw))
                pos = end
        finally:
            del buf[:pos]
        return out


def parse_startup_header(header: bytes) -> int:
    """The declared length of a startup packet; raises on a length PostgreSQL would reject."""
    (length,) = _INT32.unpack(header)
    if length < 8 or length > MAX_STARTUP_LENGTH:
        raise ProtocolViolation(f"invalid startup packet length {length}")
    return length


def parse_startup_params(body: bytes) -> dict[str, str]:
    """Key/value pairs of a StartupMessage body (after the protocol code)."""
    parts = body.split(b"\0")
    if len(parts) < 2 or parts[-1] != b"" or parts[-2] != b"":
        raise ProtocolViolation("startup packet parameters are not NUL-terminated")
    items = parts[:-2]
    if len(items) % 2:
        raise ProtocolViolation("startup packet has a parameter name without a value")
    try:
        decoded = [p.decode() for p in items]
    except UnicodeDecodeError as exc:
        raise ProtocolViolation(f"startup packet is not valid UTF-8: {exc}") from None
    return dict(zip(decoded[::2], decoded[1::2], strict=True))


def startup_message(params: dict[str, str]) -> bytes:
    body = struct.pack("!I", PROTOCOL_V3) + b"".join(k.encode() + b"\0" + v.encode() + b"\0" for k, v in params.items())
    return _INT32.pack(len(body) + 5) + body + b"\0"


def cancel_request(pid: int, secret: int) -> bytes:
    return struct.pack("!IIII", 16, CANCEL_REQUEST, pid, secret)


# -- reading message bodies ----------------------------------------------


class _Reader:
    def __init__(self, body: bytes) -> None:
        self.body = body
        self.pos = 0

    def cstring(self) -> str:
        end = self.body.find(b"\0", self.pos)
        if end < 0:
            raise ProtocolViolation("string field is not NUL-terminated")
        value = self.body[self.pos : end]
        self.pos = end + 1
        try:
            return value.decode()
        except UnicodeDecodeError as exc:
            raise ProtocolViolation(f"string field is not valid UTF-8: {exc}") from None

    def int16(self) -> int:
        if self.pos + 2 > len(self.body):
            raise ProtocolViolation("message ends inside an Int16 field")
        (value,) = _INT16.unpack_from(self.body, self.pos)
        self.pos += 2
        return int(value)

    def int32(self) -> int:
        if self.pos + 4 > len(self.body):
            raise ProtocolViolation("message ends inside an Int32 field")
        (value,) = struct.unpack_from("!i", self.body, self.pos)
        self.pos += 4
        return int(value)

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.body):
            raise ProtocolViolation("message ends inside a value")
        value = self.body[self.pos : self.pos + n]
        self.pos += n
        return value


def query_text(body: bytes) -> str:
    return _Reader(body).cstring()


@dataclass(frozen=True)
class ParseMsg:
    name: str
    sql: str
    param_oids: tuple[int, ...]


def parse_parse(body: bytes) -> ParseMsg:
    r = _Reader(body)
    name, sql = r.cstring(), r.cstring()
    count = r.int16()
    return ParseMsg(name, sql, tuple(r.int32() & 0xFFFFFFFF for _ in range(max(count, 0))))


@dataclass(frozen=True)
class BindMsg:
    portal: str
    statement: str
    param_formats: tuple[int, ...]
    params: tuple[bytes | None, ...]
    result_formats: tuple[int, ...]


def bind_names(body: bytes) -> tuple[str, str]:
    """Portal and statement of a Bind, without decoding its parameters (the relay's hot path)."""
    r = _Reader(body)
    return r.cstring(), r.cstring()


def parse_bind(body: bytes) -> BindMsg:
    r = _Reader(body)
    portal, statement = r.cstring(), r.cstring()
    formats = tuple(r.int16() for _ in range(r.int16()))
    values: list[bytes | None] = []
    for _ in range(r.int16()):
        n = r.int32()
        values.append(None if n == -1 else r.take(n))
    results = tuple(r.int16() for _ in range(r.int16()))
    return BindMsg(portal, statement, formats, tuple(values), results)


def parse_target(body: bytes) -> tuple[str, str]:
    """(kind, name) of a Describe or Close: kind is 'S' (statement) or 'P' (portal)."""
    r = _Reader(body)
    kind = r.take(1).decode(errors="replace")
    if kind not in ("S", "P"):
        raise ProtocolViolation(f"Describe/Close target must be 'S' or 'P', got {kind!r}")
    return kind, r.cstring()


def parse_execute(body: bytes) -> tuple[str, int]:
    r = _Reader(body)
    return r.cstring(), r.int32()


def error_fields(body: bytes) -> dict[str, str]:
    """Fields of an ErrorResponse/NoticeResponse keyed by their one-letter code (S, C, M, ...)."""
    fields: dict[str, str] = {}
    for part in body.split(b"\0"):
        if part:
            fields[chr(part[0])] = part[1:].decode(errors="replace")
    return fields


def command_tag(body: bytes) -> str:
    return body.rstrip(b"\0").decode(errors="replace")


# -- building messages ------------------------------------------------------


def message(kind: bytes, body: bytes = b"") -> bytes:
    return kind + _INT32.pack(len(body) + 4) + body


def _cstr(text: str) -> bytes:
    return text.encode() + b"\0"


def error_response(message_text: str, *, code: str = "08P01", severity: str = "ERROR") -> bytes:
    body = b"S" + _cstr(severity) + b"V" + _cstr(severity) + b"C" + _cstr(code) + b"M" + _cstr(message_text) + b"\0"
    return message(b"E", body)


def notice_response(message_text: str, *, detail: str = "", code: str = "00000") -> bytes:
    """A NoticeResponse of severity NOTICE, as PostgreSQL sends one (psql prints it as ``NOTICE:`` and ``DETAIL:``)."""
    body = b"SNOTICE\0VNOTICE\0C" + _cstr(code) + b"M" + _cstr(message_text)
    return message(b"N", body + (b"D" + _cstr(detail) if detail else b"") + b"\0")


def ready_for_query(status: str) -> bytes:
    return message(b"Z", status.encode())


def authentication_ok() -> bytes:
    return message(b"R", _INT32.pack(0))


def parameter_status(name: str, value: str) -> bytes:
    return message(b"S", _cstr(name) + _cstr(value))


def backend_key_data(pid: int, secret: int) -> bytes:
    return message(b"K", struct.pack("!II", pid, secret))


@dataclass(frozen=True)
class Column:
    name: str
    type_oid: int
    type_size: int = -1
    type_modifier: int = -1
    format: int = 0  # 0 text, 1 binary


def row_description(columns: Sequence[Column]) -> bytes:
    body = struct.pack("!h", len(columns)) + b"".join(
        _cstr(c.name) + struct.pack("!IhIhih", 0, 0, c.type_oid, c.type_size, c.type_modifier, c.format)
        for c in columns
    )
    return message(b"T", body)


def data_row(values: Iterable[bytes | None]) -> bytes:
    cells = list(values)
    parts = [struct.pack("!h", len(cells))]
    for v in cells:
        parts.append(struct.pack("!i", -1) if v is None else _INT32.pack(len(v)) + v)
    return message(b"D", b"".join(parts))


def parameter_description(oids: Sequence[int]) -> bytes:
    return message(b"t", struct.pack("!h", len(oids)) + b"".join(_INT32.pack(o) for o in oids))


def command_complete(tag: str) -> bytes:
    return message(b"C", _cstr(tag))


EMPTY_QUERY = message(b"I")
PARSE_COMPLETE = message(b"1")
BIND_COMPLETE = message(b"2")
CLOSE_COMPLETE = message(b"3")
NO_DATA = message(b"n")
PORTAL_SUSPENDED = message(b"s")
SYNC = message(b"S")


def parse(name: str, sql: str, param_oids: Sequence[int] = ()) -> bytes:
    oids = struct.pack("!h", len(param_oids)) + b"".join(_INT32.pack(o) for o in param_oids)
    return message(b"P", _cstr(name) + _cstr(sql) + oids)


def bind(portal: str, statement: str, params: Sequence[str | None] = ()) -> bytes:
    """A Bind with text parameters (None: NULL) and text results (all the proxy's own statements need)."""
    values = b"".join(_INT32.pack(0xFFFFFFFF) if v is None else _INT32.pack(len(b := v.encode())) + b for v in params)
    return message(b"B", _cstr(portal) + _cstr(statement) + struct.pack("!hh", 0, len(params)) + values
                   + struct.pack("!h", 0))  # fmt: skip


def execute(portal: str, max_rows: int = 0) -> bytes:
    return message(b"E", _cstr(portal) + struct.pack("!i", max_rows))


def describe(kind: str, name: str) -> bytes:
    return message(b"D", kind.encode() + _cstr(name))


def close(kind: str, name: str) -> bytes:
    return message(b"C", kind.encode() + _cstr(name))
