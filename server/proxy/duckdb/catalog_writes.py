"""The emulated catalog belongs to the proxy: a client's statement that could write to it is refused.

`rlqopt_catalog` (duck_catalog.py) is one in-memory database attached to the served instance and shared
by every session; a client that dropped or replaced one of its views, added a table to it or detached it
would break psql, the drivers and every other session's catalog queries. DuckDB has no privileges to
grant, and an in-memory database cannot be attached read-only, so the proxy refuses, with PostgreSQL's
42501, a statement other than a SELECT that names the database (an identifier, in any case, quoted or
not), and any SET that names it (`SET search_path`/`schema` would make it where an unqualified CREATE
lands; `USE` too). A read of it is allowed. The check is on the client's own text: the catalog rewrite
adds the name only where a statement reads the emulation, never as a write's target
(`catalog`), so a write that reads the catalog (`INSERT ... VALUES (current_user)`) is untouched.
"""

from __future__ import annotations

import re

import duckdb

from rlqopt.server.proxy.duckdb.catalog import CATALOG
from rlqopt.server.proxy.duckdb.errors import SQLFailure

_NAMED = re.compile(CATALOG, re.I)
# A SET of where unqualified names land: its value must be names, never an expression that could spell the
# catalog's name without naming it (`concat('rlqopt', '_catalog')`, `getvariable('v')`).
_PATH_SET = re.compile(r"^\s*SET\s+(?:(?:SESSION|LOCAL|GLOBAL)\s+)?(?:schema|search_path)\b", re.I)
_NAME_PUNCTUATION = frozenset({"=", ",", "."})


def check(cursor: duckdb.DuckDBPyConnection, sql: str) -> None:
    """Raise 42501 if `sql` (the client's text, one or more statements) could write to the emulated catalog.

    Text DuckDB cannot parse (PostgreSQL syntax it translates later) counts as a write if it names the catalog.
    """
    named, path_set = _NAMED.search(sql) is not None, re.search(r"schema|search_path", sql, re.I) is not None
    if not named and not path_set:  # nearly every statement: two searches
        return
    try:
        statements = [(s.type.name, s.query) for s in cursor.extract_statements(sql)]
    except duckdb.Error:
        statements = [("?", sql)]
    for kind, text in statements:
        if kind != "SELECT" and named and _names_catalog(text, strings=kind in ("SET", "?")):
            raise SQLFailure(f"permission denied for database {CATALOG}", "42501")
        if kind in ("SET", "?") and _PATH_SET.match(text) and _computed(text):
            raise SQLFailure("permission denied: SET schema and search_path take names, not expressions", "42501")


def _computed(sql: str) -> bool:
    """Whether a SET's text holds an operator other than the punctuation of a list of (qualified) names."""
    tokens = duckdb.tokenize(sql)
    ends = [at for at, _ in tokens[1:]] + [len(sql)]
    return any(
        kind == duckdb.token_type.operator and sql[at:end].strip() not in _NAME_PUNCTUATION
        for (at, kind), end in zip(tokens, ends, strict=True)
    )


def _names_catalog(sql: str, *, strings: bool) -> bool:
    """Whether an identifier of `sql` is the catalog's name (`strings`: or a string constant mentions it)."""
    tokens = duckdb.tokenize(sql)
    ends = [at for at, _ in tokens[1:]] + [len(sql)]
    for (at, kind), end in zip(tokens, ends, strict=True):
        text = sql[at:end].strip()
        if kind == duckdb.token_type.identifier and text.strip('"').lower() == CATALOG:
            return True
        if strings and kind == duckdb.token_type.string_const and _NAMED.search(text):
            return True
    return False
