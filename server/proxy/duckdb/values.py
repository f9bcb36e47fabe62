"""DuckDB values in PostgreSQL's text format, both ways: result cells out, bound parameters in.

The type mapping lives in `types`; `TEXT` and `type_oid` are re-exported here for the
modules that read them from this one. Pure functions, so each type's form can be checked value by value against what
PostgreSQL itself prints (`tests/test_proxy_duckdb_binary.py`). A parameter's text is
converted here only where PostgreSQL reads it differently from DuckDB's own cast (a date
with a zone, a PostgreSQL array literal, `\\x` hex bytea, `on`/`off`); anything else is
passed on as a string, which DuckDB casts to the type the statement gives it.
"""

from __future__ import annotations

import datetime as dt
import math
import re
import uuid
from collections.abc import Callable
from decimal import Decimal
from typing import Any

import numpy as np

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
    NUMERIC,
    OID,
    TIMESTAMP,
    TIMESTAMPTZ,
    UUID,
    PgType,
)
from rlqopt.server.proxy.duckdb.types import TEXT as TEXT
from rlqopt.server.proxy.duckdb.types import type_oid as type_oid

TextEncoder = Callable[[Any], bytes]

# The decimal exponent below which PostgreSQL's shortest float output switches to scientific notation.
_FIXED_BELOW = {FLOAT4: 6, FLOAT8: 15}


def _shortest(value: float, oid: int) -> str:
    """The shortest digits that read back as `value`, as PostgreSQL's Ryu picks them.

    Python's (and numpy's) shortest digits may lie exactly halfway to a neighbouring float
    (they read back by round-half-even); for integers past the mantissa's reach (2^53, float4
    2^24) PostgreSQL's Ryu does not take that bound, and prints the shortest digits strictly
    between the halfway points instead.
    """
    single = oid == FLOAT4
    if single:
        value = float(np.float32(value))
    text = str(np.float32(value)) if single else repr(value)
    if not value.is_integer() or abs(value) < (2**24 if single else 2**53):
        return text
    exact = Decimal(value)
    if single:
        sides = [float(np.nextafter(np.float32(value), np.float32(side))) for side in (math.inf, -math.inf)]
    else:
        sides = [math.nextafter(value, side) for side in (math.inf, -math.inf)]
    high, low = ((Decimal(side) - exact) / 2 for side in sides)
    if Decimal(text) - exact not in (high, low):
        return text
    for digits in range(1, 18):
        candidate = f"{exact:.{digits - 1}e}"
        if low < Decimal(candidate) - exact < high:
            return candidate
    return text


def pg_float(value: float, oid: int = FLOAT8) -> str:
    """A float as PostgreSQL 12+ prints it: the shortest exact digits, fixed for exponents -4 ... 5 / 14."""
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "Infinity" if value > 0 else "-Infinity"
    shortest = _shortest(value, oid)
    sign, body = ("-", shortest[1:]) if shortest.startswith("-") else ("", shortest)
    mantissa, _, exponent = body.partition("e")
    whole, _, fraction = mantissa.partition(".")
    digits = whole + fraction
    significant = digits.lstrip("0")
    if not significant:
        return sign + "0"
    exp10 = len(whole) + int(exponent or 0) - (len(digits) - len(significant)) - 1
    significant = significant.rstrip("0")
    if -4 <= exp10 < _FIXED_BELOW[oid]:
        if exp10 >= 0:
            head, tail = significant[: exp10 + 1].ljust(exp10 + 1, "0"), significant[exp10 + 1 :]
        else:
            head, tail = "0", "0" * (-exp10 - 1) + significant
        return sign + head + ("." + tail if tail else "")
    mant = significant[0] + ("." + significant[1:] if len(significant) > 1 else "")
    return f"{sign}{mant}e{'-' if exp10 < 0 else '+'}{abs(exp10):02d}"


def _fraction(microseconds: int) -> str:
    return f".{microseconds:06d}".rstrip("0") if microseconds else ""


def _clock(value: dt.time | dt.datetime) -> str:
    return f"{value.hour:02d}:{value.minute:02d}:{value.second:02d}{_fraction(value.microsecond)}"


def _offset(value: dt.timedelta | None) -> str:
    """A UTC offset as PostgreSQL prints it: +HH, +HH:MM or +HH:MM:SS."""
    seconds = int(value.total_seconds()) if value is not None else 0
    sign, seconds = ("-", -seconds) if seconds < 0 else ("+", seconds)
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{sign}{hours:02d}" + (f":{minutes:02d}" if minutes or secs else "") + (f":{secs:02d}" if secs else "")


def _date(value: dt.date) -> str:
    return f"{value.year:04d}-{value.month:02d}-{value.day:02d}"


def _timestamp(value: dt.datetime) -> str:
    return f"{_date(value)} {_clock(value)}"


def _timestamptz(value: dt.datetime) -> str:
    return _timestamp(value) + _offset(value.utcoffset())


def _interval(value: dt.timedelta) -> str:
    """PostgreSQL's `postgres` IntervalStyle, for the days and time DuckDB's Python value keeps."""
    days, micros = value.days, value.seconds * 1_000_000 + value.microseconds
    parts = [f"{days} day{'' if days in (1, -1) else 's'}"] if days else []
    if micros or not days:
        hours, rest = divmod(micros, 3_600_000_000)
        minutes, rest = divmod(rest, 60_000_000)
        seconds, fraction = divmod(rest, 1_000_000)
        sign = "+" if days < 0 else ""  # time is never negative in a timedelta; after negative days PG writes +
        parts.append(f"{sign}{hours:02d}:{minutes:02d}:{seconds:02d}{_fraction(fraction)}")
    return " ".join(parts)


def _numeric(value: Decimal | int | str) -> str:
    if isinstance(value, Decimal):
        return "NaN" if value.is_nan() else format(value.copy_abs() if value.is_zero() else value, "f")
    return str(value)


def _array_element(text: str) -> str:
    """One element of an array literal, quoted as PostgreSQL's array_out quotes it."""
    if text == "" or text.upper() == "NULL" or any(c in text for c in '{}",\\ \t\n\r\v\f'):
        return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return text


def to_text(value: Any) -> bytes | None:
    """One cell in PostgreSQL's text output format, by its Python type (None is SQL NULL)."""
    if value is None:
        return None
    if isinstance(value, bool):
        return b"t" if value else b"f"
    if isinstance(value, float):
        return pg_float(value).encode()
    if isinstance(value, bytes | bytearray | memoryview):
        return b"\\x" + bytes(value).hex().encode()
    if isinstance(value, dt.datetime):
        return (_timestamp(value) if value.tzinfo is None else _timestamptz(value)).encode()
    if isinstance(value, dt.date):
        return _date(value).encode()
    if isinstance(value, dt.time):
        return (_clock(value) + ("" if value.tzinfo is None else _offset(value.utcoffset()))).encode()
    if isinstance(value, dt.timedelta):
        return _interval(value).encode()
    if isinstance(value, Decimal):
        return _numeric(value).encode()
    if isinstance(value, list | tuple):
        return _array(value, to_text)
    return str(value).encode()


def _array(values: list[Any] | tuple[Any, ...], element: Callable[[Any], bytes | None]) -> bytes:
    cells = ["NULL" if v is None else _array_element((element(v) or b"").decode()) for v in values]
    return ("{" + ",".join(cells) + "}").encode()


_ENCODERS: dict[int, TextEncoder] = {
    BOOL: lambda v: b"t" if v else b"f",
    INT2: lambda v: str(v).encode(),
    INT4: lambda v: str(v).encode(),
    INT8: lambda v: str(v).encode(),
    FLOAT4: lambda v: pg_float(v, FLOAT4).encode(),
    FLOAT8: lambda v: pg_float(v).encode(),
    NUMERIC: lambda v: _numeric(v).encode(),
    DATE: lambda v: v.isoformat().encode(),  # years are four digits, as in PostgreSQL's ISO style
    TIMESTAMP: lambda v: _timestamp(v).encode(),
    TIMESTAMPTZ: lambda v: _timestamptz(v).encode(),
}


def _text_cell(value: Any) -> bytes:
    return value.encode() if type(value) is str else to_text(value) or b""


def text_encoder(pg: PgType) -> TextEncoder:
    """The text-format encoder of one column's non-NULL values (a float4 column prints float4's digits)."""
    if pg.element:
        element = text_encoder(PgType(pg.element))
        return lambda v: _array(v, element)
    return _ENCODERS.get(pg.oid, _text_cell)


# -- parameters: PostgreSQL's text input where it differs from DuckDB's cast -----------------------

_DATE_PREFIX = re.compile(r"\s*(\d{4,})-(\d{1,2})-(\d{1,2})(?=$|[\sT+-])")
# A time and/or zone after a date, which PostgreSQL's date input ignores (pgjdbc's setDate sends `1994-01-01 +00`).
_AFTER_DATE = re.compile(
    r"(?:[\sT]+\d{1,2}:\d{2}(?::\d{2}(?:\.\d+)?)?)?\s*(?:[+-]\d{1,2}(?::?\d{2}(?::?\d{2})?)?|Z|UTC|GMT)?\s*",
    re.I,
)
_CLOCK = re.compile(r"[\sT]+(\d{1,2}):(\d{2})(?::(\d{2})(\.\d+)?)?")
_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


def _parse_bool(text: str) -> bool:
    """PostgreSQL's boolean input: any unambiguous prefix of true/false/yes/no, on/off, 1/0, in any case."""
    word = text.strip().lower()
    if word and word != "o":  # `o` could be on or off
        if any(w.startswith(word) for w in _TRUE):
            return True
        if any(w.startswith(word) for w in _FALSE):
            return False
    raise ValueError(f'invalid input syntax for type boolean: "{text}"')


def _parse_date(text: str) -> dt.date | str:
    """A date, with any time of day or zone after it dropped, as PostgreSQL does; other forms go to DuckDB."""
    found = _DATE_PREFIX.match(text)
    if found is None or _AFTER_DATE.fullmatch(text, found.end()) is None:
        return text  # infinity, epoch, BC ...: DuckDB's cast decides
    return dt.date(int(found.group(1)), int(found.group(2)), int(found.group(3)))


def _parse_timestamp(text: str) -> dt.datetime | str:
    """A timestamp without time zone: a zone in the text is ignored, as PostgreSQL ignores it."""
    found = _DATE_PREFIX.match(text)
    if found is None or _AFTER_DATE.fullmatch(text, found.end()) is None:
        return text
    day = dt.date(int(found.group(1)), int(found.group(2)), int(found.group(3)))
    clock = _CLOCK.match(text, found.end())
    if clock is None:
        return dt.datetime(day.year, day.month, day.day)
    hour, minute, second = int(clock.group(1)), int(clock.group(2)), int(clock.group(3) or 0)
    micros = round(float(clock.group(4) or 0) * 1_000_000)  # rounded to microseconds as PostgreSQL's rint()
    return dt.datetime(day.year, day.month, day.day, hour, minute, second) + dt.timedelta(microseconds=micros)


def _parse_bytea(text: str) -> bytes:
    """bytea input: `\\x` hex, else the escape format (`\\\\` and `\\ooo` octal)."""
    if text.startswith("\\x"):
        return bytes.fromhex(text[2:])
    out, i = bytearray(), 0
    raw = text.encode()
    while i < len(raw):
        if raw[i : i + 1] == b"\\":
            if raw[i + 1 : i + 2] == b"\\":
                out.append(0x5C)
                i += 2
                continue
            octal = raw[i + 1 : i + 4]
            if len(octal) != 3 or any(c not in b"01234567" for c in octal):
                raise ValueError("invalid input syntax for type bytea")
            out.append(int(octal, 8))
            i += 4
        else:
            out.append(raw[i])
            i += 1
    return bytes(out)


def parse_array(text: str) -> list[Any]:
    """A PostgreSQL array literal (`{1,2,"a b",NULL}`, nested for several dimensions) as lists of strings/None."""
    pos = 0

    def skip() -> None:
        nonlocal pos
        while pos < len(text) and text[pos].isspace():
            pos += 1

    def value() -> list[Any] | str | None:
        nonlocal pos
        skip()
        if text.startswith("{", pos):
            pos += 1
            items: list[Any] = []
            skip()
            if text.startswith("}", pos):
                pos += 1
                return items
            while True:
                items.append(value())
                skip()
                if text.startswith(",", pos):
                    pos += 1
                elif text.startswith("}", pos):
                    pos += 1
                    return items
                else:
                    raise ValueError(f'malformed array literal: "{text}"')
        if text.startswith('"', pos):
            pos += 1
            chars: list[str] = []
            while pos < len(text) and text[pos] != '"':
                if text[pos] == "\\":
                    pos += 1
                if pos < len(text):
                    chars.append(text[pos])
                    pos += 1
            if pos >= len(text):
                raise ValueError(f'malformed array literal: "{text}"')
            pos += 1
            return "".join(chars)
        start = pos
        while pos < len(text) and text[pos] not in ",}":
            if text[pos] in '{"':
                raise ValueError(f'malformed array literal: "{text}"')
            pos += 1
        word = text[start:pos].strip()
        if not word:
            raise ValueError(f'malformed array literal: "{text}"')
        return None if word.upper() == "NULL" else word

    skip()
    if not text.startswith("{", pos):
        raise ValueError(f'malformed array literal: "{text}"')
    parsed = value()
    skip()
    if pos != len(text) or not isinstance(parsed, list):
        raise ValueError(f'malformed array literal: "{text}"')
    return parsed


def _elements(parsed: list[Any], oid: int) -> list[Any]:
    return [_elements(v, oid) if isinstance(v, list) else None if v is None else from_text(v, oid) for v in parsed]


_PARSERS: dict[int, Callable[[str], Any]] = {
    INT2: int,
    INT4: int,
    INT8: int,
    OID: int,
    FLOAT4: float,
    FLOAT8: float,
    NUMERIC: Decimal,
    BOOL: _parse_bool,
    DATE: _parse_date,
    TIMESTAMP: _parse_timestamp,
    BYTEA: _parse_bytea,
    UUID: uuid.UUID,
}


def from_text(text: str, oid: int) -> Any:
    """A text-format parameter of type `oid` as the Python value DuckDB is given (a string where DuckDB casts alike)."""
    if oid in ELEMENT_OF:
        return _elements(parse_array(text), ELEMENT_OF[oid])
    parse = _PARSERS.get(oid)
    return text if parse is None else parse(text)
