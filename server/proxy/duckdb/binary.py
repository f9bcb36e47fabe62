"""PostgreSQL's binary format (the `*send`/`*recv` functions) for the values DuckDB returns and clients bind.

Pure functions: `encoder(pg_type)` gives the encoder of one result column's non-NULL
values, `decode(raw, oid)` reads one binary parameter. Each form is PostgreSQL's own:
integers and floats in network order, numeric as base-10000 digits with weight, sign and
display scale, dates as days and timestamps as microseconds since 2000-01-01 (a
timestamptz in UTC), an interval as (microseconds, days, months), arrays with their
dimensions, a NULL bitmap flag and the element OID. `tests/test_proxy_duckdb_binary.py`
compares them byte for byte with what PostgreSQL sends for the same values.

A type without a binary form of its own here (`text`, `json`, and everything sent as
text) is its text form in UTF-8, which is what PostgreSQL's `textsend` sends.
"""

from __future__ import annotations

import datetime as dt
import decimal
import functools
import struct
import uuid
from collections.abc import Callable
from decimal import Decimal
from math import prod
from typing import Any

from rlqopt.server.proxy.duckdb import values as duck_values
from rlqopt.server.proxy.duckdb.types import (
    BOOL,
    BYTEA,
    DATE,
    ELEMENT_OF,
    FLOAT4,
    FLOAT8,
    INT2,
    INT4,
    INT8,
    INTERVAL,
    JSON,
    NUMERIC,
    OID,
    TEXT,
    TIME,
    TIMESTAMP,
    TIMESTAMPTZ,
    TIMETZ,
    UUID,
    VARCHAR,
    PgType,
)

Encoder = Callable[[Any], bytes]

JSONB, UNKNOWN, NAME, BPCHAR = 3802, 705, 19, 1042
_STRUCTS = {oid: struct.Struct(f) for oid, f in ((INT2, "!h"), (INT4, "!i"), (INT8, "!q"), (OID, "!I"),
                                                  (FLOAT4, "!f"), (FLOAT8, "!d"))}  # fmt: skip
_INT32, _INT64, _NUMERIC_HEAD, _ARRAY_HEAD, _DIM = (struct.Struct(f) for f in ("!i", "!q", "!hhHh", "!iiI", "!ii"))
_TIMETZ, _INTERVAL, _BOOL = struct.Struct("!qi"), struct.Struct("!qii"), struct.Struct("!?")
_NULL = _INT32.pack(-1)
_EPOCH_DATE = dt.date(2000, 1, 1)
_EPOCH = dt.datetime(2000, 1, 1)
_EPOCH_UTC = dt.datetime(2000, 1, 1, tzinfo=dt.UTC)
_NUMERIC_POS, _NUMERIC_NEG, _NUMERIC_NAN, _NUMERIC_PINF, _NUMERIC_NINF = 0x0000, 0x4000, 0xC000, 0xD000, 0xF000
_INT32_MAX, _INT32_MIN = 2**31 - 1, -(2**31)
_INT64_MAX, _INT64_MIN = 2**63 - 1, -(2**63)
_TEXTUAL = frozenset({TEXT, VARCHAR, JSON, UNKNOWN, NAME, BPCHAR, 0})


def _micros(delta: dt.timedelta) -> int:
    return (delta.days * 86_400 + delta.seconds) * 1_000_000 + delta.microseconds


def _clock_micros(value: dt.time) -> int:
    return ((value.hour * 60 + value.minute) * 60 + value.second) * 1_000_000 + value.microsecond


# -- numeric ---------------------------------------------------------------------------------------


_WIDE = decimal.Context(prec=200_000)  # exact for any numeric PostgreSQL can hold
_GROUPS: dict[int, struct.Struct] = {}


def encode_numeric(value: Decimal | int | str, scale: int | None = None) -> bytes:
    """numeric_send: base-10000 digits, no leading or trailing zero groups, and the value's display scale.

    `scale`: the column's (numeric(p,s)), which every value of a DuckDB DECIMAL column has, so
    it need not be read off each value.
    """
    if isinstance(value, int):
        whole, negative, scale, aligned = abs(value), value < 0, 0, 0
    else:
        number = value if isinstance(value, Decimal) else Decimal(value)
        if not number.is_finite():
            if number.is_nan():
                return _NUMERIC_HEAD.pack(0, 0, _NUMERIC_NAN, 0)
            # PostgreSQL sends 32 as the scale of ±Infinity (its header's bits read as a scale)
            return _NUMERIC_HEAD.pack(0, 0, _NUMERIC_PINF if number > 0 else _NUMERIC_NINF, 32)
        if scale is None:
            exponent = number.as_tuple().exponent
            assert isinstance(exponent, int)
            scale = max(-exponent, 0)
        aligned = -(-scale // 4) * 4  # the fraction padded to whole base-10000 digits
        whole, negative = abs(int(_WIDE.scaleb(number, aligned))), number.is_signed()  # value x 10^aligned
    groups: list[int] = []
    while whole:
        whole, group = divmod(whole, 10_000)
        groups.append(group)
    if not groups:
        return _NUMERIC_HEAD.pack(0, 0, _NUMERIC_POS, scale)
    weight = len(groups) - 1 - aligned // 4
    trailing = next(i for i, g in enumerate(groups) if g)
    groups = groups[: trailing - 1 : -1] if trailing else groups[::-1]
    packer = _GROUPS.get(len(groups)) or _GROUPS.setdefault(len(groups), struct.Struct(f"!{len(groups)}H"))
    sign = _NUMERIC_NEG if negative else _NUMERIC_POS
    return _NUMERIC_HEAD.pack(len(groups), weight, sign, scale) + packer.pack(*groups)


def decode_numeric(raw: bytes) -> Decimal:
    """numeric_recv, exactly: the digits and the display scale become a Decimal with that many decimals."""
    count, weight, sign, scale = _NUMERIC_HEAD.unpack_from(raw)
    if len(raw) != 8 + 2 * count or count < 0 or scale < 0:
        raise ValueError("invalid length in external numeric value")
    if sign in (_NUMERIC_NAN, _NUMERIC_PINF, _NUMERIC_NINF):
        return Decimal({_NUMERIC_NAN: "NaN", _NUMERIC_PINF: "Infinity", _NUMERIC_NINF: "-Infinity"}[sign])
    if sign not in (_NUMERIC_POS, _NUMERIC_NEG):
        raise ValueError("invalid sign in external numeric value")
    groups = struct.unpack_from(f"!{count}H", raw, 8)
    if any(g > 9999 for g in groups):
        raise ValueError("invalid digit in external numeric value")
    digits = [int(c) for c in "".join(f"{g:04d}" for g in groups)] or [0]
    exponent = 4 * (weight - count + 1)
    if exponent > -scale:
        digits += [0] * (exponent + scale)
        exponent = -scale
    while exponent < -scale and len(digits) > 1 and digits[-1] == 0:
        digits.pop()
        exponent += 1
    return Decimal((1 if sign == _NUMERIC_NEG else 0, tuple(digits), exponent))


# -- arrays ----------------------------------------------------------------------------------------


def _array_encoder(pg: PgType) -> Encoder:
    element = encoder(PgType(pg.element, pg.typmod))

    def encode(values: list[Any]) -> bytes:
        if not values:
            return _ARRAY_HEAD.pack(0, 0, pg.element)
        cells, nulls = [], False
        for value in values:
            if value is None:
                cells.append(_NULL)
                nulls = True
            else:
                cell = element(value)
                cells += (_INT32.pack(len(cell)), cell)
        return _ARRAY_HEAD.pack(1, int(nulls), pg.element) + _DIM.pack(len(values), 1) + b"".join(cells)

    return encode


def _decode_array(raw: bytes, element: int) -> list[Any]:
    dims, flags, sent = _ARRAY_HEAD.unpack_from(raw)
    if not 0 <= dims <= 6 or flags not in (0, 1):
        raise ValueError("invalid array header")
    if dims and sent != element:
        raise ValueError(f"binary data has array element type {sent} instead of expected {element}")
    sizes = [_DIM.unpack_from(raw, 12 + 8 * i)[0] for i in range(dims)]
    pos = 12 + 8 * dims
    items: list[Any] = []
    for _ in range(prod(sizes) if dims else 0):
        (length,) = _INT32.unpack_from(raw, pos)
        pos += 4
        if length == -1:
            items.append(None)
            continue
        items.append(decode(raw[pos : pos + length], element))
        pos += length
    if pos != len(raw):
        raise ValueError("incorrect binary data format in array")
    for size in reversed(sizes[1:]):  # several dimensions: nested lists, innermost first
        items = [items[i : i + size] for i in range(0, len(items), size)]
    return items


# -- encoders (results) ----------------------------------------------------------------------------


def _timestamp(value: dt.datetime) -> bytes:
    return _INT64.pack(_micros(value.replace(tzinfo=None) - _EPOCH))


def _timestamptz(value: dt.datetime) -> bytes:
    aware = value if value.tzinfo is not None else value.replace(tzinfo=dt.UTC)
    return _INT64.pack(_micros(aware - _EPOCH_UTC))


def _timetz(value: dt.time) -> bytes:
    offset = value.utcoffset()
    return _TIMETZ.pack(_clock_micros(value), -int(offset.total_seconds()) if offset is not None else 0)


def _interval(value: dt.timedelta) -> bytes:
    return _INTERVAL.pack(value.seconds * 1_000_000 + value.microseconds, value.days, 0)


def _uuid(value: uuid.UUID | str) -> bytes:
    return (value if isinstance(value, uuid.UUID) else uuid.UUID(str(value))).bytes


_ENCODERS: dict[int, Encoder] = {
    BOOL: lambda v: b"\x01" if v else b"\x00",
    **{oid: s.pack for oid, s in _STRUCTS.items()},
    NUMERIC: encode_numeric,
    DATE: lambda v: _INT32.pack((v - _EPOCH_DATE).days),
    TIME: lambda v: _INT64.pack(_clock_micros(v)),
    TIMETZ: _timetz,
    TIMESTAMP: _timestamp,
    TIMESTAMPTZ: _timestamptz,
    INTERVAL: _interval,
    UUID: _uuid,
    BYTEA: bytes,
}


def encoder(pg: PgType) -> Encoder:
    """The binary encoder of one column's non-NULL values; a type sent as text is its text form."""
    if pg.element:
        return _array_encoder(pg)
    if pg.oid == NUMERIC and pg.typmod >= 4:  # numeric(p,s): typmod is ((p << 16) | s) + 4
        return functools.partial(encode_numeric, scale=(pg.typmod - 4) & 0xFFFF)
    return _ENCODERS.get(pg.oid) or duck_values.text_encoder(pg)


# -- decoders (parameters) -------------------------------------------------------------------------


def _unpack(fmt: struct.Struct, raw: bytes) -> Any:
    if len(raw) != fmt.size:
        raise ValueError(f"insufficient data left in message: {len(raw)} bytes for a {fmt.size}-byte value")
    return fmt.unpack(raw)[0]


def _decode_date(raw: bytes) -> dt.date | str:
    days = _unpack(_INT32, raw)
    if days in (_INT32_MAX, _INT32_MIN):
        return "infinity" if days > 0 else "-infinity"  # DuckDB's cast of the string keeps them
    return _EPOCH_DATE + dt.timedelta(days=days)


def _decode_timestamp(raw: bytes, tz: dt.tzinfo | None) -> dt.datetime | str:
    micros = _unpack(_INT64, raw)
    if micros in (_INT64_MAX, _INT64_MIN):
        return "infinity" if micros > 0 else "-infinity"
    return (_EPOCH_UTC if tz else _EPOCH) + dt.timedelta(microseconds=micros)


def _decode_time(raw: bytes) -> dt.time:
    micros = _unpack(_INT64, raw)
    seconds, fraction = divmod(micros, 1_000_000)
    return dt.time(seconds // 3600, seconds // 60 % 60, seconds % 60, fraction)


def _decode_timetz(raw: bytes) -> dt.time:
    if len(raw) != _TIMETZ.size:
        raise ValueError("insufficient data left in message")
    micros, zone = _TIMETZ.unpack(raw)
    clock = _decode_time(_INT64.pack(micros))
    return clock.replace(tzinfo=dt.timezone(dt.timedelta(seconds=-zone)))


def _decode_interval(raw: bytes) -> dt.timedelta | str:
    """A timedelta when it has no months (exact); else DuckDB's interval text, which keeps the months."""
    if len(raw) != _INTERVAL.size:
        raise ValueError("insufficient data left in message")
    micros, days, months = _INTERVAL.unpack(raw)
    if months:
        return f"{months} months {days} days {micros} microseconds"
    return dt.timedelta(days=days, microseconds=micros)


def _decode_jsonb(raw: bytes) -> str:
    if raw[:1] != b"\x01":
        raise ValueError("unsupported jsonb version number")
    return raw[1:].decode()


_DECODERS: dict[int, Callable[[bytes], Any]] = {
    **{oid: functools.partial(_unpack, fmt) for oid, fmt in _STRUCTS.items()},
    BOOL: lambda raw: _unpack(_BOOL, raw),
    NUMERIC: decode_numeric,
    DATE: _decode_date,
    TIME: _decode_time,
    TIMETZ: _decode_timetz,
    TIMESTAMP: lambda raw: _decode_timestamp(raw, None),
    TIMESTAMPTZ: lambda raw: _decode_timestamp(raw, dt.UTC),
    INTERVAL: _decode_interval,
    UUID: lambda raw: uuid.UUID(bytes=raw),
    BYTEA: bytes,
    JSONB: _decode_jsonb,
}


def decode(raw: bytes, oid: int) -> Any:
    """One binary-format parameter of type `oid` as the Python value DuckDB is given."""
    if oid in ELEMENT_OF:
        return _decode_array(raw, ELEMENT_OF[oid])
    if oid in _TEXTUAL:
        return raw.decode()
    decoder = _DECODERS.get(oid)
    if decoder is None:
        raise ValueError(f"binary parameter format for type OID {oid} is not supported by the DuckDB backend")
    try:
        return decoder(raw)
    except (struct.error, OverflowError) as exc:
        raise ValueError(f"invalid binary value for type OID {oid}: {exc}") from None
