"""How a DuckDB result becomes RowDescription and DataRow messages, in the formats the client asked for.

Bind's result format codes follow PostgreSQL's rule: none means text for every column,
one code holds for every column, otherwise there is one per column. Each column gets one
encoder, chosen once from its type and format, so a row costs one call per cell.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from rlqopt.server.proxy import wire
from rlqopt.server.proxy.duckdb import binary as duck_binary
from rlqopt.server.proxy.duckdb import values as duck_values
from rlqopt.server.proxy.duckdb.errors import SQLFailure
from rlqopt.server.proxy.duckdb.types import pg_type
from rlqopt.server.proxy.wire import Column, ProtocolViolation

# What DuckDB describes a result with: `cursor.description` rows, (name, type, ...) with the type as DuckDB names it.
Description = Sequence[tuple[Any, ...]]
# Builds a result's columns and its encoded rows from DuckDB's description and fetched rows.
ResultEncoder = Callable[[Description, list[tuple[Any, ...]]], tuple[list[Column], list[bytes]]]


def formats(codes: Sequence[int], n: int, what: str = "result formats", of: str = "columns") -> list[int]:
    """Bind's format codes for `n` values, as PostgreSQL reads them (0 text, 1 binary)."""
    if any(code not in (0, 1) for code in codes):
        raise SQLFailure(f"unsupported format code: {next(c for c in codes if c not in (0, 1))}", "22023")
    if not codes:
        return [0] * n
    if len(codes) == 1:
        return [codes[0]] * n
    if len(codes) != n:
        raise ProtocolViolation(f"bind message has {len(codes)} {what} but query has {n} {of}")
    return list(codes)


def columns(description: Description, codes: Sequence[int] = ()) -> list[Column]:
    """RowDescription's columns: PostgreSQL type, type modifier and size, and the format each is sent in."""
    out = []
    for (name, duck_type, *_), code in zip(description, formats(codes, len(description)), strict=True):
        pg = pg_type(duck_type)
        out.append(Column(str(name), pg.oid, pg.size, pg.typmod, code))
    return out


@dataclass(frozen=True)
class Encoding:
    """A result's format codes and the message each row becomes (DataRow, or CopyData for COPY TO)."""

    codes: tuple[int, ...] = ()
    cells: Callable[[Iterable[bytes | None]], bytes] = wire.data_row

    def __call__(self, description: Description, rows: list[tuple[Any, ...]]) -> tuple[list[Column], list[bytes]]:
        cols = columns(description, self.codes)
        encoders = [
            (duck_binary.encoder if c.format else duck_values.text_encoder)(pg_type(d[1]))
            for c, d in zip(cols, description, strict=True)
        ]
        cells = self.cells
        return cols, [
            cells([None if v is None else encode(v) for encode, v in zip(encoders, row, strict=True)]) for row in rows
        ]


TEXT = Encoding()
