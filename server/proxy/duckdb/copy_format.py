"""COPY's row formats, text and CSV, as PostgreSQL writes and reads them.

Out: one CopyData message per row, built from the cells' PostgreSQL text form, as
PostgreSQL sends them. In: the client's CopyData bytes are cut into batches of whole
rows (`Batcher`, on the event loop, cheap) and each batch becomes string columns
(`parse_batch`, on a worker thread), which DuckDB casts to the table's types on insert,
so `t`, `2020-01-01` or `1.50` are read by DuckDB's casts, as PostgreSQL's input
functions would read them.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

import pyarrow as pa
import pyarrow.csv as pa_csv

from rlqopt.server.proxy import wire
from rlqopt.server.proxy.duckdb.copy_command import CopyFormat
from rlqopt.server.proxy.duckdb.errors import SQLFailure

_TEXT_ESCAPES = {b"\\": b"\\\\", b"\t": b"\\t", b"\n": b"\\n", b"\r": b"\\r"}
_TEXT_UNESCAPE = re.compile(r"\\(x[0-9a-fA-F]{1,2}|[0-7]{1,3}|.)")
_TEXT_LETTERS = {"b": "\b", "f": "\f", "n": "\n", "r": "\r", "t": "\t", "v": "\v"}
_BATCH_BYTES = 1 << 20  # rows handed to DuckDB per insert: memory stays bounded, whatever the COPY's size
_END_OF_DATA = "\\."


def _in_format(count: int) -> bytes:
    return b"\x00" + count.to_bytes(2, "big") + b"\x00\x00" * count


def copy_in_response(columns: int) -> bytes:
    return wire.message(b"G", _in_format(columns))


def copy_out_response(columns: int) -> bytes:
    return wire.message(b"H", _in_format(columns))


COPY_DONE = wire.message(b"c")


class RowWriter:
    """Encodes rows of cells (PostgreSQL text form, None for NULL) as CopyData messages."""

    def __init__(self, spec: CopyFormat) -> None:
        self._delimiter = spec.delimiter.encode()
        self._null = spec.null.encode()
        self._csv = spec.csv
        self._quote = spec.quote.encode()
        self._escape = spec.escape.encode()
        specials = [re.escape(c) for c in {spec.delimiter, spec.quote, "\r", "\n"}]
        self._needs_quotes = re.compile("|".join(specials).encode())
        escaped = {self._delimiter: b"\\" + self._delimiter, **_TEXT_ESCAPES}  # a tab stays \t
        self._text_escape = re.compile(b"|".join(re.escape(c) for c in escaped))
        self._text_escapes = escaped

    def _cell(self, value: bytes | None) -> bytes:
        if value is None:
            return self._null
        if not self._csv:
            return self._text_escape.sub(lambda m: self._text_escapes[m.group()], value)
        if value == self._null or value == b"\\." or self._needs_quotes.search(value):
            inner = value.replace(self._escape, self._escape + self._escape) if self._escape != self._quote else value
            return self._quote + inner.replace(self._quote, self._escape + self._quote) + self._quote
        return value

    def row(self, cells: Iterable[bytes | None]) -> bytes:
        return wire.message(b"d", self._delimiter.join(self._cell(c) for c in cells) + b"\n")

    def header(self, names: Sequence[str]) -> bytes:
        return self.row(name.encode() for name in names)


class Batcher:
    """Cuts the client's CopyData stream into batches of whole rows, in order.

    A row ends at a newline; in CSV, at one outside quotes. With the escape character
    equal to the quote (the default) quotes pair up, so a newline is outside quotes
    exactly when an even number of quote characters precede it; with another escape
    character that count says nothing, and the data is kept whole until CopyDone.
    """

    def __init__(self, spec: CopyFormat) -> None:
        self._spec = spec
        self._pending = bytearray()
        self._quote = spec.quote.encode()
        self._whole = spec.csv and spec.escape != spec.quote

    def feed(self, data: bytes) -> bytes | None:
        """A batch once enough whole rows have arrived, else None."""
        self._pending += data
        if len(self._pending) < _BATCH_BYTES or self._whole:
            return None
        end = self._pending.rfind(b"\n")
        if self._spec.csv:
            while end >= 0 and self._pending.count(self._quote, 0, end) % 2:
                end = self._pending.rfind(b"\n", 0, end)
        if end < 0:
            return None
        batch = bytes(self._pending[: end + 1])
        del self._pending[: end + 1]
        return batch

    def finish(self) -> bytes:
        batch, self._pending = bytes(self._pending), bytearray()
        return batch


def parse_batch(spec: CopyFormat, data: bytes, columns: int, *, first: bool) -> tuple[pa.Table, bool]:
    """One batch of whole rows as `columns` string columns, and whether it held the end-of-data marker `\\.`.

    The header line is skipped in the `first` batch. SQLFailure 22P04 for a malformed row,
    as PostgreSQL reports it.
    """
    if spec.csv:
        return _parse_csv(spec, data, columns, first=first), False
    try:
        text = data.decode()
    except UnicodeDecodeError as exc:
        raise SQLFailure(f'invalid byte sequence for encoding "UTF8": {exc.reason}', "22021") from None
    cells: list[list[str | None]] = [[] for _ in range(columns)]
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    ended = False
    for number, line in enumerate(lines[1 if first and spec.header else 0 :], 1):
        line = line.removesuffix("\r")
        if line == _END_OF_DATA:
            ended = True
            break
        fields = line.split(spec.delimiter)
        if len(fields) != columns:
            what = "extra data after last expected column" if len(fields) > columns else "missing data for column"
            raise SQLFailure(f"{what} (line {number} of a batch)", "22P04")
        for column, field in zip(cells, fields, strict=True):
            column.append(None if field == spec.null else _unescape(field) if "\\" in field else field)
    return _table(cells), ended


def _unescape(field: str) -> str:
    def one(found: re.Match[str]) -> str:
        code = found.group(1)
        if code[0] == "x" and len(code) > 1:
            return chr(int(code[1:], 16))
        if code[0] in "01234567":
            return chr(int(code, 8))
        return _TEXT_LETTERS.get(code, code)

    return _TEXT_UNESCAPE.sub(one, field)


def _parse_csv(spec: CopyFormat, data: bytes, columns: int, *, first: bool) -> pa.Table:
    names = [f"c{i}" for i in range(columns)]
    if not data.strip(b"\r\n"):
        return _table([[] for _ in range(columns)])
    try:
        return pa_csv.read_csv(
            pa.BufferReader(data),
            read_options=pa_csv.ReadOptions(column_names=names, skip_rows=1 if first and spec.header else 0),
            parse_options=pa_csv.ParseOptions(
                delimiter=spec.delimiter,
                quote_char=spec.quote,
                double_quote=spec.escape == spec.quote,
                escape_char=spec.escape if spec.escape != spec.quote else False,
                newlines_in_values=True,
                ignore_empty_lines=False,
            ),
            convert_options=pa_csv.ConvertOptions(
                column_types=dict.fromkeys(names, pa.string()),
                null_values=[spec.null],
                strings_can_be_null=True,
                quoted_strings_can_be_null=False,
            ),
        )
    except pa.ArrowInvalid as exc:
        raise SQLFailure(f"invalid CSV data for COPY: {exc}", "22P04") from None


def _table(cells: list[list[str | None]]) -> pa.Table:
    return pa.table({f"c{i}": pa.array(column, pa.string()) for i, column in enumerate(cells)})
