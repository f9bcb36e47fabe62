"""PostgreSQL's COPY statement, read as far as the embedded backend needs to serve it over the wire.

DuckDB would run `COPY ... FROM STDIN` / `TO STDOUT` on the proxy process's own stdin
and stdout, so the proxy answers those itself (CopyInResponse / CopyOutResponse); COPY
to or from a file is DuckDB's to run, and refused here while external access is off,
with PostgreSQL's wording (DuckDB's parser refuses `PROGRAM` itself). sqlglot reads
neither PostgreSQL's old option syntax
(`WITH CSV HEADER`) nor an option list without WITH, so this is a small parser of
PostgreSQL's own grammar. Names are kept as names and quoted again with the connectors'
quoting when the proxy builds its own SQL from them; a `COPY (query)` keeps the query's text.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from rlqopt.connectors.quoting import quote_ident
from rlqopt.server.proxy.duckdb.errors import SQLFailure

_TOKEN = re.compile(
    r"""\s+|--[^\n]*|/\*.*?\*/"""
    r"""|(?P<ident>"(?:[^"]|"")*")|(?P<string>[Ee]?'(?:[^'\\]|''|\\.)*')"""
    r"""|(?P<word>[A-Za-z_][A-Za-z0-9_$]*)|(?P<punct>[(),.;])|(?P<other>.)""",
    re.S,
)
_E_ESCAPES = {"t": "\t", "n": "\n", "r": "\r", "b": "\b", "f": "\f", "\\": "\\", "'": "'"}
# The options implemented here; PostgreSQL's others (FORCE_QUOTE, ENCODING, ...) are refused, not ignored.
# FREEZE is read and has no effect: it is a hint for PostgreSQL's vacuum (rows written frozen), DuckDB has none.
_KNOWN = frozenset({"format", "delimiter", "null", "header", "quote", "escape", "freeze"})
_BOOLEAN = ("true", "on", "1", "false", "off", "0")


@dataclass(frozen=True)
class _Token:
    kind: str  # ident, string, word, punct, other
    text: str  # an identifier's name or a string's value; a word lower-cased
    start: int
    end: int


@dataclass(frozen=True)
class CopyFormat:
    """How rows are written as text: PostgreSQL's `text` or `csv` format and their options."""

    csv: bool = False
    delimiter: str = "\t"
    null: str = "\\N"
    header: bool = False
    quote: str = '"'
    escape: str = '"'


@dataclass(frozen=True)
class CopyCommand:
    """One COPY: `rows_sql` reads what TO sends; `table` and `columns` (quoted) are where FROM inserts."""

    into: bool  # FROM: rows go into `table`
    stdio: bool  # STDIN/STDOUT; else a file on the server (DuckDB's parser has no PROGRAM)
    format: CopyFormat
    table: str | None = None  # quoted, possibly qualified; None for COPY (query) TO
    columns: tuple[str, ...] = ()  # quoted; empty: all of the table's
    rows_sql: str = ""


def _tokens(sql: str) -> list[_Token]:
    out = []
    for found in _TOKEN.finditer(sql):
        kind = found.lastgroup
        if kind is None:
            continue
        text = found.group()
        if kind == "ident":
            text = text[1:-1].replace('""', '"')
        elif kind == "string":
            text = _string_value(text)
        elif kind == "word":
            text = text.lower()
        out.append(_Token(kind, text, found.start(), found.end()))
    return out


def _string_value(literal: str) -> str:
    if literal[0] in "Ee":
        body = literal[2:-1]
        return re.sub(r"\\(.)|''", lambda m: _E_ESCAPES.get(m.group(1), m.group(1)) if m.group(1) else "'", body)
    return literal[1:-1].replace("''", "'")


class _Reader:
    def __init__(self, sql: str) -> None:
        self.sql = sql
        self._tokens = _tokens(sql)
        self._at = 0

    def peek(self) -> _Token | None:
        return self._tokens[self._at] if self._at < len(self._tokens) else None

    def next(self) -> _Token:
        token = self.peek()
        if token is None:
            raise _syntax(self.sql, "at end of input")
        self._at += 1
        return token

    def accept(self, *words: str) -> str | None:
        token = self.peek()
        if token is not None and token.kind in ("word", "punct") and token.text in words:
            self._at += 1
            return token.text
        return None

    def expect(self, *words: str) -> str:
        found = self.accept(*words)
        if found is None:
            token = self.peek()
            raise _syntax(self.sql, f'at or near "{token.text}"' if token else "at end of input")
        return found

    def name(self) -> str:
        token = self.next()
        if token.kind not in ("ident", "word"):
            raise _syntax(self.sql, f'at or near "{token.text}"')
        return token.text

    def value(self) -> str:
        """An option's argument: a string, a word or a number, as text."""
        token = self.next()
        if token.kind == "punct":
            raise _syntax(self.sql, f'at or near "{token.text}"')
        return token.text

    def parenthesised(self) -> str:
        """The text between an opening parenthesis (already read) and its match."""
        depth, start = 1, self._at
        while True:
            token = self.next()
            if token.kind == "punct" and token.text in "()":
                depth += 1 if token.text == "(" else -1
                if depth == 0:
                    first, last = self._tokens[start], token
                    return self.sql[first.start : last.start] if start < self._at - 1 else ""


def _syntax(sql: str, where: str) -> SQLFailure:
    return SQLFailure(f"syntax error {where}", "42601")


def is_copy(sql: str) -> bool:
    tokens = _tokens(sql[:64])
    return bool(tokens) and tokens[0].kind == "word" and tokens[0].text == "copy"


def parse_copy(sql: str) -> CopyCommand:
    """Read one COPY statement (`is_copy`); SQLFailure for a syntax error or an option not implemented here."""
    r = _Reader(sql)
    r.expect("copy")
    table: str | None = None
    columns: tuple[str, ...] = ()
    query = ""
    if r.accept("("):
        query = r.parenthesised()
    else:
        parts = [r.name()]
        while r.accept("."):
            parts.append(r.name())
        table = ".".join(quote_ident(p) for p in parts)
        if r.accept("("):
            names = [r.name()]
            while r.accept(","):
                names.append(r.name())
            r.expect(")")
            columns = tuple(quote_ident(n) for n in names)
    into = r.expect("from", "to") == "from"
    if query and into:
        raise _syntax(sql, 'at or near "FROM"')
    token = r.next()
    stdio = token.kind == "word" and token.text == ("stdin" if into else "stdout")
    if not stdio and token.kind != "string":
        raise _syntax(sql, f'at or near "{token.text}"')
    copy_format = _options(r)
    r.accept(";")
    if r.peek() is not None:
        raise _syntax(sql, f'at or near "{r.next().text}"')
    rows_sql = f"SELECT {', '.join(columns) or '*'} FROM {table}" if table is not None else query
    return CopyCommand(into, stdio, copy_format, table, columns, rows_sql)


def _options(r: _Reader) -> CopyFormat:
    """`[WITH] (option value, ...)` or PostgreSQL's older `[WITH] [BINARY] [DELIMITER [AS] 'c'] [CSV [HEADER] ...]`."""
    r.accept("with")
    given: dict[str, str] = {}
    if r.accept("("):
        while True:
            name = r.name().lower()
            token = r.peek()
            given[name] = "true" if token is None or token.text in (",", ")") else r.value()
            if r.expect(",", ")") == ")":
                break
    else:
        while (token := r.peek()) is not None and token.kind == "word":
            word = r.next().text
            if word in ("binary", "csv", "header"):
                given["format" if word != "header" else "header"] = "true" if word == "header" else word
            elif word in ("delimiter", "null", "quote", "escape"):
                r.accept("as")
                given[word] = r.value()
            else:
                given[word] = ""
    return _format(given)


def _format(given: dict[str, str]) -> CopyFormat:
    unsupported = sorted(set(given) - _KNOWN)
    if unsupported:
        raise SQLFailure(f'COPY option "{unsupported[0]}" is not supported by the embedded DuckDB backend', "0A000")
    kind = given.get("format", "text").lower()
    if kind not in ("text", "csv"):
        raise SQLFailure(f'COPY format "{kind}" is not supported by the embedded DuckDB backend', "0A000")
    csv = kind == "csv"
    delimiter = given.get("delimiter", "," if csv else "\t")
    quote = given.get("quote", '"')
    header = given.get("header", "false").lower()
    if header not in _BOOLEAN:
        raise SQLFailure(f'header requires a Boolean value or "match" (got "{header}")', "22023")
    if given.get("freeze", "true").lower() not in _BOOLEAN:
        raise SQLFailure(f'freeze requires a Boolean value (got "{given["freeze"]}")', "22023")
    if len(delimiter) != 1 or len(quote) != 1 or len(given.get("escape", quote)) != 1:
        raise SQLFailure("COPY delimiter, quote and escape must be a single one-byte character", "0A000")
    if not csv and ("quote" in given or "escape" in given):
        raise SQLFailure("COPY quote and escape are available only in CSV mode", "0A000")
    return CopyFormat(
        csv=csv,
        delimiter=delimiter,
        null=given.get("null", "" if csv else "\\N"),
        header=header in ("true", "on", "1"),
        quote=quote,
        escape=given.get("escape", quote),
    )
