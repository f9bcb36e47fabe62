"""PostgreSQL's SQL dialect as DuckDB's, for the statements DuckDB does not take as they are.

DuckDB reads most PostgreSQL SQL itself, so a statement is sent as the client wrote it
and translated only when DuckDB refuses it: its parser rejects the text (a reserved
word used as an alias, `FROM aka_title at`), or its binder or catalog rejects a name
(a PostgreSQL function spelled differently in DuckDB, `to_char`). A statement DuckDB
already runs is never translated, so a translation cannot change what a working
statement returns, and statements DuckDB takes cost no sqlglot parse. sqlglot keeps
`/` as DuckDB's division (it does not turn integer division into PostgreSQL's).

Before sqlglot, the rules of `pg_syntax` are tried: PostgreSQL statement forms sqlglot
passes through unchanged (a DROP of several tables, a PREPARE with a type list, ...).

Translations are cached per statement text in a bounded LRU: drivers repeat their
texts, and a sqlglot parse costs a millisecond or more.
"""

from __future__ import annotations

import functools

import sqlglot
from sqlglot.errors import SqlglotError

from rlqopt.server.proxy.duckdb import pg_syntax as duck_pg_syntax

CACHE_SIZE = 1024


@functools.lru_cache(maxsize=CACHE_SIZE)
def to_duckdb(sql: str) -> tuple[str, ...] | None:
    """The statements of `sql` in DuckDB's dialect, or None when sqlglot cannot read it or changes nothing."""
    rewritten = duck_pg_syntax.rewrite(sql)
    if rewritten is not None:
        return rewritten
    try:
        translated = tuple(sqlglot.transpile(sql, read="postgres", write="duckdb"))
    except SqlglotError:
        return None
    if not translated or translated == (sql.strip().rstrip(";").strip(),):
        return None
    return translated


def to_duckdb_one(sql: str) -> str | None:
    """`sql`, one statement, in DuckDB's dialect; None when that gives nothing else to try."""
    translated = to_duckdb(sql)
    return translated[0] if translated is not None and len(translated) == 1 else None
