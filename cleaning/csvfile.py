"""A CSV file as `rlqopt clean` reads and writes it: strictly parsed, and written back byte for byte.

Reading is strict because a file that does not parse as one table (ragged
rows, no header, bytes that are not in the given encoding) would otherwise be
"repaired": a short row padded with empty cells looks like missing values to
the search. Every such file is refused with a `CsvError` naming the file and
the line, before anything is loaded or written.

Each record keeps the exact text it was read from, so the cleaned file gives
back the original bytes everywhere except in the cells the program changed:
a changed cell's text is replaced where it lies in its record, quoted only
if it must be. An empty cell is a missing value (SQL NULL in the engine).

Type inference (`frame(infer_types=True)`) turns a column into integers only
when every present value is written as Python writes that integer, and into
floats only when every present value is a plain decimal number without
padding zeros; zero-padded codes such as ``007`` stay text. Whatever the
type, an untouched cell is written back as it was read.
"""

from __future__ import annotations

import codecs
import csv
import io
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from rlqopt.cleaning.errors import CleaningError
from rlqopt.connectors import Connector, quote_ident, quote_qualified

_FLOAT = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_PADDED = re.compile(r"[+-]?0[0-9]")
_INT64 = 2**63


class CsvError(CleaningError):
    """A CSV file that cannot be read as one table; the message names the file and, where known, the line."""

    def __init__(self, path: Path, line: int | None, message: str) -> None:
        where = f"{path} line {line}" if line is not None else str(path)
        super().__init__(f"{where}: {message}")
        self.path = path
        self.line = line


@dataclass(frozen=True)
class CsvFile:
    """The parsed file. `raw[i]` is the exact text of record `i` (0 = the header) with its line ending;
    `trailer` is whatever follows the last record (blank lines)."""

    path: Path
    encoding: str
    columns: tuple[str, ...]
    cells: tuple[tuple[str, ...], ...]
    raw: tuple[str, ...]
    trailer: str

    def frame(self, *, infer_types: bool) -> pd.DataFrame:
        """The rows as a DataFrame, empty cells as missing; text columns unless `infer_types` finds numbers."""
        data: dict[str, pd.api.extensions.ExtensionArray | list[float]] = {}
        for j, name in enumerate(self.columns):
            texts = [row[j] for row in self.cells]
            data[name] = _typed(texts) if infer_types else _text(texts)
        return pd.DataFrame(data)


def field_spans(raw: str) -> list[tuple[int, int]]:
    """Where each field of one record lies in the record's text, quotes included.

    The record has already been parsed strictly in the csv module's default
    dialect, so a field is either quoted (to its closing quote, ``""`` being
    an escaped quote) or runs to the next comma.
    """
    body = raw.rstrip("\r\n")
    spans: list[tuple[int, int]] = []
    i, n = 0, len(body)
    while True:
        start = i
        if i < n and body[i] == '"':
            i += 1
            while True:
                j = body.index('"', i)
                if body.startswith('""', j):
                    i = j + 2
                    continue
                i = j + 1
                break
        else:
            comma = body.find(",", i)
            i = n if comma < 0 else comma
        spans.append((start, i))
        if i >= n:
            return spans
        i += 1


def _quoted(text: str, alone: bool) -> str:
    """`text` as one field, quoted only when it must be (an empty field alone on its line would be a blank line)."""
    if any(c in text for c in ',"\r\n') or (alone and not text):
        return '"' + text.replace('"', '""') + '"'
    return text


def _rewritten(raw: str, changes: dict[int, str]) -> str:
    """`raw` with the fields at the positions in `changes` replaced, every other byte kept."""
    spans = field_spans(raw)
    out = raw
    for j in sorted(changes, reverse=True):
        start, end = spans[j]
        out = out[:start] + _quoted(changes[j], len(spans) == 1) + out[end:]
    return out


def _text(texts: list[str]) -> pd.api.extensions.ExtensionArray:
    return pd.array([t if t else None for t in texts], dtype="string")


def _typed(texts: list[str]) -> pd.api.extensions.ExtensionArray | list[float]:
    present = [t for t in texts if t]
    if not present:
        return _text(texts)
    if all(_is_int(t) for t in present):
        return pd.array([int(t) if t else None for t in texts], dtype="Int64")
    if all(_FLOAT.fullmatch(t) and not _PADDED.match(t) for t in present):
        return [float(t) if t else float("nan") for t in texts]
    return _text(texts)


def _is_int(text: str) -> bool:
    """Whether `text` is exactly how an int64 is written (no sign, padding, spaces or underscores)."""
    if not _FLOAT.fullmatch(text):
        return False
    try:
        value = int(text)
    except ValueError:
        return False
    return str(value) == text and -_INT64 <= value < _INT64


def _decode(path: Path, encoding: str) -> str:
    try:
        codecs.lookup(encoding)
    except LookupError:
        raise CsvError(path, None, f"unknown encoding {encoding!r}") from None
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CsvError(path, None, f"cannot read the file: {exc.strerror}") from None
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise CsvError(
            path, line, f"byte 0x{data[exc.start]:02x} is not valid {encoding}: give the file's encoding (--encoding)"
        ) from None


def _records(path: Path, text: str) -> list[tuple[int, list[str], str]]:
    """(first line number, fields, exact text) of every record, the csv module's strict dialect."""
    consumed: list[str] = []

    def lines() -> Iterator[str]:
        for line in io.StringIO(text, newline=""):
            consumed.append(line)
            yield line

    reader = csv.reader(lines(), strict=True)
    out: list[tuple[int, list[str], str]] = []
    start = 1
    try:
        for fields in reader:
            out.append((start, fields, "".join(consumed)))
            consumed.clear()
            start = reader.line_num + 1
    except csv.Error as exc:
        raise CsvError(path, start, f"malformed CSV: {exc}") from None
    return out


def _unused(name: str, taken: set[str]) -> str:
    while name.lower() in taken:
        name += "_"
    return name


def read_csv(path: Path, encoding: str = "utf-8") -> CsvFile:
    """Parse `path` strictly: one header, then rows of exactly as many fields (CsvError otherwise).

    A file with a header and no rows is a table with no rows, not an error. A header field with no name
    names its column ``column<i>`` (0-based, as DuckDB names it); the header is written back as it was.
    Blank lines after the last row are kept as they are; a blank line between
    rows is a row with no fields, and refused like any short row (in a
    one-column file it is an empty cell).
    """
    path = Path(path)
    if not path.is_file():
        raise CsvError(path, None, "file not found")
    records = _records(path, _decode(path, encoding))
    end = len(records)
    while end > 1 and not records[end - 1][1]:
        end -= 1
    trailer = "".join(raw for _, _, raw in records[end:])
    records = records[:end]
    if not records or not records[0][1]:
        raise CsvError(path, 1, "empty file: no header row")
    header = list(records[0][1])
    header[0] = header[0].removeprefix("\ufeff")
    seen: set[str] = set()
    named = {name.lower() for name in header}
    for number, name in enumerate(header, 1):
        if not name:  # an exported index often has no name (pandas' to_csv): DuckDB calls such a column columnN
            name = header[number - 1] = _unused(f"column{number - 1}", named)
            named.add(name.lower())
        if name.lower() in seen:
            raise CsvError(path, 1, f"column name {name!r} appears twice (names are compared ignoring case)")
        seen.add(name.lower())
    width = len(header)
    cells: list[tuple[str, ...]] = []
    for line, fields, _ in records[1:]:
        if not fields and width == 1:
            fields = [""]
        if len(fields) != width:
            kind = "short" if len(fields) < width else "long"
            raise CsvError(path, line, f"{kind} row: {len(fields)} fields where the header has {width}")
        cells.append(tuple(fields))
    return CsvFile(path, encoding, tuple(header), tuple(cells), tuple(raw for _, _, raw in records), trailer)


Snapshot = dict[int, tuple[str | None, ...]]
"""Each row's cells as the engine prints them, by the row's position in the file."""


@dataclass(frozen=True)
class LoadedCsv:
    """A CSV loaded into a DuckDB table, with the table's cells as loaded, to tell which ones a program changed.

    Rows are matched through DuckDB's `rowid`, which is the row's position in
    the file for a table created in one statement and stays put under UPDATE
    and DELETE in an in-memory database.
    """

    source: CsvFile
    table: str
    before: Snapshot

    @staticmethod
    def load(conn: Connector, table: str, source: CsvFile, *, infer_types: bool) -> LoadedCsv:
        if any(c.lower() == "rowid" for c in source.columns):
            raise CsvError(source.path, 1, "a column named 'rowid' cannot be cleaned from a CSV (DuckDB reserves it)")
        conn.load_df(table, source.frame(infer_types=infer_types))
        return LoadedCsv(source, table, _snapshot(conn, table, source.columns))

    def write(self, conn: Connector, target: Path) -> None:
        """Write the table as it is now to `target`: changed cells as the engine prints them, the rest as read."""
        src = self.source
        after = _snapshot(conn, self.table, src.columns)
        parts = [src.raw[0]]
        for pos in sorted(after):
            now, was, raw = after[pos], self.before[pos], src.raw[pos + 1]
            changes = {
                j: "" if new is None else new for j, (old, new) in enumerate(zip(was, now, strict=True)) if new != old
            }
            parts.append(_rewritten(raw, changes) if changes else raw)
        parts.append(src.trailer)
        try:
            data = "".join(parts).encode(src.encoding)
        except UnicodeEncodeError as exc:
            raise CleaningError(
                f"{target}: a cleaned value cannot be written in {src.encoding}: {exc.reason}"
            ) from None
        partial = target.with_name(target.name + ".partial")
        partial.write_bytes(data)
        os.replace(partial, target)


def _snapshot(conn: Connector, table: str, columns: Sequence[str]) -> Snapshot:
    cells = ", ".join(f"CAST({quote_ident(c)} AS VARCHAR)" for c in columns)
    rows = conn.fetch(f"SELECT rowid, {cells} FROM {quote_qualified(table)}").rows
    return {int(row[0]): tuple(row[1:]) for row in rows}
