"""DuckDB values in PostgreSQL's text format, with the type OIDs PostgreSQL clients expect.

Pure functions, so the mapping can be checked value by value against what
PostgreSQL itself prints for the same type.
"""

from __future__ import annotations

import datetime as dt
import math
import re
import struct
import uuid
from decimal import Decimal
from typing import Any

# OIDs from PostgreSQL's pg_type.dat.
BOOL, BYTEA, INT8, INT2, INT4, TEXT, OID = 16, 17, 20, 21, 23, 25, 26
FLOAT4, FLOAT8, VARCHAR, DATE, TIME, TIMESTAMP, TIMESTAMPTZ, INTERVAL = 700, 701, 1043, 1082, 1083, 1114, 1184, 1186
NUMERIC, UUID, JSON = 1700, 2950, 114

_BY_NAME = {
    "BOOLEAN": BOOL,
    "TINYINT": INT2,
    "SMALLINT": INT2,
    "UTINYINT": INT2,
    "INTEGER": INT4,
    "USMALLINT": INT4,
    "BIGINT": INT8,
    "UINTEGER": INT8,
    "UBIGINT": NUMERIC,
    "HUGEINT": NUMERIC,
    "UHUGEINT": NUMERIC,
    "FLOAT": FLOAT4,
    "DOUBLE": FLOAT8,
    "VARCHAR": TEXT,
    "BLOB": BYTEA,
    "DATE": DATE,
    "TIME": TIME,
    "TIMESTAMP": TIMESTAMP,
    "TIMESTAMP_NS": TIMESTAMP,
    "TIMESTAMP_MS": TIMESTAMP,
    "TIMESTAMP_S": TIMESTAMP,
    "TIMESTAMP WITH TIME ZONE": TIMESTAMPTZ,
    "INTERVAL": INTERVAL,
    "UUID": UUID,
    "JSON": JSON,
}
# Array types by element type (pg_type.dat's typarray): a DuckDB LIST of one of these is sent as that array.
_ARRAYS = {BOOL: 1000, INT2: 1005, INT4: 1007, INT8: 1016, TEXT: 1009, VARCHAR: 1015, FLOAT4: 1021, FLOAT8: 1022,
           OID: 1028, NUMERIC: 1231, DATE: 1182, TIMESTAMP: 1115, TIMESTAMPTZ: 1185, UUID: 2951}  # fmt: skip
_SIZES = {BOOL: 1, INT2: 2, INT4: 4, INT8: 8, FLOAT4: 4, FLOAT8: 8, DATE: 4, TIME: 8, TIMESTAMP: 8, TIMESTAMPTZ: 8}


def type_oid(duck_type: object) -> int:
    """PostgreSQL OID for a DuckDB column type; anything without a counterpart is sent as text."""
    name = str(duck_type).upper()
    if name.endswith("[]") and not name.endswith("[][]"):
        return _ARRAYS.get(type_oid(name[:-2]), TEXT)
    if name.startswith("DECIMAL"):
        return NUMERIC
    return _BY_NAME.get(name, TEXT)


def type_size(oid: int) -> int:
    return _SIZES.get(oid, -1)


def _float(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "Infinity" if value > 0 else "-Infinity"
    text = repr(value)
    return text[:-2] if text.endswith(".0") else text


def _interval(value: dt.timedelta) -> str:
    days, seconds = value.days, value.seconds
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    clock = f"{hours:02d}:{minutes:02d}:{secs:02d}" + (f".{value.microseconds:06d}" if value.microseconds else "")
    return (f"{days} days " if days else "") + clock


def to_text(value: Any) -> bytes | None:
    """One cell in PostgreSQL's text output format (None is SQL NULL)."""
    if value is None:
        return None
    if isinstance(value, bool):
        return b"t" if value else b"f"
    if isinstance(value, float):
        return _float(value).encode()
    if isinstance(value, bytes | bytearray | memoryview):
        return b"\\x" + bytes(value).hex().encode()
    if isinstance(value, dt.datetime):
        return value.isoformat(sep=" ").encode()
    if isinstance(value, dt.date | dt.time):
        return value.isoformat().encode()
    if isinstance(value, dt.timedelta):
        return _interval(value).encode()
    if isinstance(value, list | tuple):
        return ("{" + ",".join(_element(v) for v in value) + "}").encode()
    return str(value).encode()


_PLAIN_ELEMENT = re.compile(r'[^{}",\\\s]+')


def _element(value: Any) -> str:
    """One array element as PostgreSQL's array output writes it: quoted when it could be misread."""
    if value is None:
        return "NULL"
    text = (to_text(value) or b"").decode()
    if _PLAIN_ELEMENT.fullmatch(text) and text.upper() != "NULL":
        return text
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def from_param(raw: bytes | None, oid: int, binary: bool) -> Any:
    """A bound parameter as a Python value DuckDB can compare with the column it meets."""
    if raw is None:
        return None
    if binary:
        return _from_binary(raw, oid)
    text = raw.decode()
    if oid in (INT2, INT4, INT8, OID):
        return int(text)
    if oid in (FLOAT4, FLOAT8):
        return float(text)
    if oid == NUMERIC:
        return Decimal(text)
    if oid == BOOL:
        return text.lower() in ("t", "true", "1", "yes", "on")
    if oid == DATE:
        return dt.date.fromisoformat(text)
    if oid == BYTEA and text.startswith("\\x"):
        return bytes.fromhex(text[2:])
    return text


_BINARY = {INT2: "!h", INT4: "!i", INT8: "!q", OID: "!I", FLOAT4: "!f", FLOAT8: "!d"}


def _from_binary(raw: bytes, oid: int) -> Any:
    if oid in _BINARY:
        return struct.unpack(_BINARY[oid], raw)[0]
    if oid == BOOL:
        return raw != b"\0"
    if oid == BYTEA:
        return raw
    if oid == UUID:
        return uuid.UUID(bytes=raw)
    if oid in (TEXT, VARCHAR, 0):
        return raw.decode()
    raise ValueError(f"binary parameter format for type OID {oid} is not supported by the DuckDB backend")
