"""asyncpg's type introspection, answered from the types the embedded backend sends.

asyncpg has codecs of its own for the scalar types, but learns an array type (`int4[]`,
`date[]` ...) from a recursive query over `pg_type`, `pg_range` and `pg_attribute`
(`asyncpg/introspection.py`) before it can read or send one. DuckDB has no such catalog,
so that one statement is replaced by a query over a table of the array types
`types` maps DuckDB lists to: each requested array with its element (`typelem`,
`typdelim`), the element below it, as PostgreSQL's answer has them.
"""

from __future__ import annotations

import re

from rlqopt.server.proxy.duckdb.types import ARRAY_OF, NAMES

_LOOKUP = re.compile(r"\s*WITH\s+RECURSIVE\s+typeinfo_tree\s*\(.*\$1::oid\[\]", re.S | re.I)
OID_ARRAY = ARRAY_OF[26]  # `$1`, the OIDs asked for, is an oid[]

_ROWS = ", ".join(
    f"({array}, '_{NAMES[element]}', {element}, '{NAMES[element]}')" for element, array in ARRAY_OF.items()
)
_COLUMNS = (
    "'pg_catalog' AS ns, {name} AS name, 'b' AS kind, NULL::INTEGER AS basetype, {elemtype} AS elemtype, "
    "',' AS elemdelim, NULL::INTEGER AS range_subtype, NULL::VARCHAR[] AS attrtypoids, NULL::VARCHAR[] AS attrnames, "
    "{depth} AS depth, NULL::VARCHAR AS basetype_name, {elemtype_name} AS elemtype_name, "
    "NULL::VARCHAR AS range_subtype_name"
)
ANSWER = (
    f"WITH arrays(oid, name, elemtype, elemtype_name) AS (VALUES {_ROWS}), "
    "asked AS (SELECT * FROM arrays WHERE list_contains(CAST($1 AS BIGINT[]), oid)) "
    "SELECT * FROM ("
    f"SELECT elemtype AS oid, {_COLUMNS.format(name='elemtype_name', elemtype='0', depth=1, elemtype_name='NULL')} "
    "FROM asked UNION ALL "
    f"SELECT oid, {_COLUMNS.format(name='name', elemtype='elemtype', depth=0, elemtype_name='elemtype_name')} "
    "FROM asked) ORDER BY depth DESC, oid"
)


def is_lookup(sql: str) -> bool:
    """Whether `sql` is asyncpg's type introspection statement (either of its versions)."""
    return _LOOKUP.match(sql) is not None
