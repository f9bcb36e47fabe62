"""The emulated catalog belongs to the proxy: a client's statement that could write to it is refused.

`rlqopt_catalog` (duck_catalog.py) is one in-memory database attached to the served instance and shared
by every session; a client that dropped or replaced one of its views, added a table to it or detached it
would break psql, the drivers and every other session's catalog queries. DuckDB has no privileges to
grant, and an in-memory database cannot be attached read-only, so the proxy refuses, with PostgreSQL's
42501, a statement other than a SELECT that names the database (an identifier, in any case, quoted or
not), and any SET that names it (`SET search_path`/`schema` would make it where an unqualified CREATE
lands; `USE` too). A read of it is allowed. The check is on the client's own text: the catalog rewrite
adds the name only where a statement reads the emulation, never as a write's target
(`duck_catalog`), so a write that reads the catalog (`INSERT ... VALUES (current_user)`) is untouched.
"""

from __future__ import annotations

import re

import duckdb

from server.proxy.duck_catalog import CATALOG
from server.proxy.duck_errors import SQLFailure

_NAMED = re.compile(CATALOG, re.I)


def check(cursor: duckdb.DuckDBPyConnection, sql: str) -> None:
    """Raise 42501 if `sql` (the client's text, one or more statements) could write to the emulated catalog.

    Text DuckDB cannot parse (PostgreSQL syntax it translates later) counts as a write if it names the catalog.
    """
    if _NAMED.search(sql) is None:  # nearly every statement: one search
        return
    try:
        statements = [(s.type.name, s.query) for s in cursor.extract_statements(sql)]
    except duckdb.Error:
        statements = [("?", sql)]
    for kind, text in statements:
        if kind != "SELECT" and _names_catalog(text, strings=kind in ("SET", "?")):
            raise SQLFailure(f"permission denied for database {CATALOG}", "42501")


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
