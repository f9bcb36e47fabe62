"""PostgreSQL statement forms DuckDB refuses and sqlglot does not translate, one rule per construct.

Each rule reads one statement and gives the DuckDB statements that do what PostgreSQL would, or
None when the statement is not its construct. They are tried, like the sqlglot translation in
`dialect`, only on a statement DuckDB refused, so a statement DuckDB runs is never changed:

- `DROP TABLE|VIEW|SEQUENCE|INDEX [IF EXISTS] a, b, ...` (DuckDB drops one object at a time):
  one DROP per object, run in one transaction (the session runs a Query's statements as one).
- `TRUNCATE [TABLE] a, b, ...`: one TRUNCATE per table, the same way.
- `CREATE TABLE ... WITH (storage_parameter = value, ...)` (fillfactor, autovacuum_*): the list
  is dropped. Storage parameters tune PostgreSQL's heap pages and vacuum; DuckDB has neither.
- COPY's `FREEZE` option: dropped, as the hint it is (rows written frozen, for PostgreSQL's vacuum);
  `copy_command` ignores it too where DuckDB's parser takes it (`freeze true`).
- `PREPARE name (type, ...) AS statement` (DuckDB has no type list): the list is dropped and
  each `$n` of the statement cast to its declared type, which is what the list means.

Names, strings and comments are read by one tokenizer, so a `,` or a `$1` inside a quoted name or
a string literal is never taken for syntax.
"""

from __future__ import annotations

import re
from collections.abc import Callable

_TOKEN = re.compile(
    r"""(?P<space>\s+|--[^\n]*|/\*.*?\*/)|(?P<ident>"(?:[^"]|"")*")|(?P<string>[Ee]?'(?:[^'\\]|''|\\.)*')"""
    r"""|(?P<quoted>\$(?P<tag>[A-Za-z_][A-Za-z0-9_]*)?\$.*?\$(?P=tag)?\$)|(?P<dollar>\$\d+)|(?P<word>[A-Za-z_][A-Za-z0-9_$]*)|(?P<punct>[(),;=.])|(?P<other>.)""",
    re.S,
)
_DROPPABLE = frozenset({"table", "view", "sequence", "index"})


class _Tokens:
    """A statement's tokens without whitespace and comments: (kind, text) with the text as written."""

    def __init__(self, sql: str) -> None:
        found = [(m.lastgroup or "", m.group(), m.start(), m.end()) for m in _TOKEN.finditer(sql)]
        self.sql = sql
        self.items = [t for t in found if t[0] != "space"]
        while self.items and self.items[-1][1] == ";":
            self.items.pop()

    def words(self, at: int, *expected: str) -> bool:
        """Whether the tokens from `at` are the keywords `expected` (case-insensitive)."""
        got = [t[1].lower() for t in self.items[at : at + len(expected)]]
        return got == list(expected)

    def text(self, start: int, end: int | None = None) -> str:
        """The statement's own text from token `start` up to token `end` (exclusive; None: to the end)."""
        if start >= len(self.items):
            return ""
        stop = self.items[end - 1][3] if end is not None else self.items[-1][3]
        return self.sql[self.items[start][2] : stop]

    def closing(self, at: int) -> int:
        """The index of the `)` that closes the `(` at `at`; -1 when there is none."""
        depth = 0
        for i in range(at, len(self.items)):
            depth += {"(": 1, ")": -1}.get(self.items[i][1], 0)
            if depth == 0:
                return i
        return -1

    def split(self, start: int, end: int) -> list[tuple[int, int]]:
        """Tokens `start`..`end` as comma-separated (start, end) spans, commas inside parentheses kept."""
        spans, depth, first = [], 0, start
        for i in range(start, end):
            text = self.items[i][1]
            depth += {"(": 1, ")": -1}.get(text, 0)
            if text == "," and depth == 0:
                spans.append((first, i))
                first = i + 1
        spans.append((first, end))
        return spans


def split(sql: str) -> list[str]:
    """A Query's text as its statements, cut at the semicolons outside strings, quoted names and comments.

    For a Query DuckDB cannot parse whole because one statement in it needs a rule or the proxy's own answer.
    """
    pieces, start, depth = [], 0, 0
    for m in _TOKEN.finditer(sql):
        text = m.group()
        if m.lastgroup == "punct":
            depth += {"(": 1, ")": -1}.get(text, 0)
            if text == ";" and depth == 0:
                pieces.append(sql[start : m.start()])
                start = m.end()
    pieces.append(sql[start:])
    return [piece.strip() for piece in pieces if piece.strip()]


def _names(tokens: _Tokens, start: int, end: int) -> list[str] | None:
    """Comma-separated (possibly qualified) names, as written; None when anything else is there."""
    names = []
    for first, last in tokens.split(start, end):
        parts = tokens.items[first:last]  # name, ".", name, ...: an odd count, names at the even places
        shaped = all(p[0] in ("word", "ident") if i % 2 == 0 else p[1] == "." for i, p in enumerate(parts))
        if not shaped or len(parts) % 2 == 0:
            return None
        names.append(tokens.text(first, last))
    return names


def drop_each(sql: str) -> tuple[str, ...] | None:
    """`DROP TABLE [IF EXISTS] a, b [CASCADE|RESTRICT]` as one DROP per object."""
    t = _Tokens(sql)
    if not (t.words(0, "drop") and len(t.items) > 2 and t.items[1][1].lower() in _DROPPABLE):
        return None
    head = 4 if t.words(2, "if", "exists") else 2
    end = len(t.items)
    tail = ""
    if end > head and t.items[-1][1].lower() in ("cascade", "restrict"):
        end, tail = end - 1, " " + t.items[-1][1].upper()
    names = _names(t, head, end)
    if names is None or len(names) < 2:
        return None
    verb = t.text(0, head)
    return tuple(f"{verb} {name}{tail}" for name in names)


def truncate_each(sql: str) -> tuple[str, ...] | None:
    """`TRUNCATE [TABLE] a, b [CONTINUE IDENTITY] [RESTRICT]` as one TRUNCATE per table."""
    t = _Tokens(sql)
    if not t.words(0, "truncate"):
        return None
    head = 2 if t.words(1, "table") else 1
    end = len(t.items)
    if end > head and t.items[end - 1][1].lower() == "restrict":  # the default: no foreign keys are followed
        end -= 1
    if t.words(end - 2, "continue", "identity"):  # the default too: sequences are left as they are
        end -= 2
    names = _names(t, head, end)
    if names is None or len(names) < 2:
        return None
    return tuple(f"TRUNCATE TABLE {name}" for name in names)


def without_storage_parameters(sql: str) -> tuple[str, ...] | None:
    """`CREATE TABLE name (columns) WITH (fillfactor = 100, ...) ...` without the storage parameter list."""
    t = _Tokens(sql)
    if not t.words(0, "create") or not any(t.words(i, "table") for i in range(1, 4)):
        return None
    opening = next((i for i, item in enumerate(t.items) if item[1] == "("), -1)
    columns_end = t.closing(opening) if opening >= 0 else -1
    if any(t.words(i, "as") for i in range(max(opening, 0))):  # CREATE TABLE ... AS: no column list first
        return None
    if columns_end < 0 or not t.words(columns_end + 1, "with", "("):
        return None
    params_end = t.closing(columns_end + 2)
    if params_end < 0:
        return None
    for first, last in t.split(columns_end + 3, params_end):  # name [= value]: parameters, not a CTE or OIDS
        if t.items[first][0] != "word" or (last - first > 1 and t.items[first + 1][1] not in ("=", ".")):
            return None
    rest = t.text(params_end + 1) if params_end + 1 < len(t.items) else ""
    return ((t.text(0, columns_end + 1) + (" " + rest if rest else "")),)


def copy_without_freeze(sql: str) -> tuple[str, ...] | None:
    """`COPY ... FROM|TO source [WITH] (..., FREEZE [boolean], ...)` without the FREEZE option."""
    t = _Tokens(sql)
    if not t.words(0, "copy"):
        return None
    depth, direction = 0, -1
    for i, (_, text, _, _) in enumerate(t.items):  # FROM or TO outside `COPY (query)`'s parentheses
        depth += {"(": 1, ")": -1}.get(text, 0)
        if depth == 0 and text.lower() in ("from", "to"):
            direction = i
            break
    opening = direction + 2 + (1 if t.words(direction + 2, "with") else 0)
    if direction < 0 or not t.words(opening, "("):
        return None
    closing = t.closing(opening)
    if closing < 0:
        return None
    options = t.split(opening + 1, closing)
    kept = [t.text(a, b) for a, b in options if not t.words(a, "freeze")]
    if len(kept) == len(options):
        return None
    listed = f" ({', '.join(kept)})" if kept else ""
    rest = t.text(closing + 1) if closing + 1 < len(t.items) else ""
    return (t.text(0, direction + 2) + listed + (" " + rest if rest else ""),)


def prepare_with_types(sql: str) -> tuple[str, ...] | None:
    """`PREPARE name (type, ...) AS statement` as `PREPARE name AS statement`, each `$n` cast to its type."""
    t = _Tokens(sql)
    if not (t.words(0, "prepare") and len(t.items) > 3 and t.items[2][1] == "("):
        return None
    closing = t.closing(2)
    if closing < 0 or not t.words(closing + 1, "as") or closing + 2 >= len(t.items):
        return None
    types = [t.text(a, b) for a, b in t.split(3, closing)]
    body_start = t.items[closing + 2][2]
    pieces, at = [], body_start
    for kind, text, start, end in t.items[closing + 2 :]:
        n = int(text[1:]) if kind == "dollar" else 0
        if 0 < n <= len(types):
            pieces += [sql[at:start], f"CAST({text} AS {types[n - 1]})"]
            at = end
    pieces.append(sql[at : t.items[-1][3]])
    return (f"PREPARE {t.items[1][1]} AS {''.join(pieces)}",)


RULES: tuple[Callable[[str], tuple[str, ...] | None], ...] = (
    drop_each,
    truncate_each,
    without_storage_parameters,
    copy_without_freeze,
    prepare_with_types,
)


def rewrite(sql: str) -> tuple[str, ...] | None:
    """`sql` (one statement) as the first rule that applies gives it; None when none does."""
    for rule in RULES:
        rewritten = rule(sql)
        if rewritten is not None:
            return rewritten
    return None
