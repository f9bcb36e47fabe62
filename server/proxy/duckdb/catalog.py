"""PostgreSQL's system catalog over DuckDB's, for the clients that read it: psql's \\d commands, pgjdbc's
DatabaseMetaData, SQLAlchemy's inspector, GUI clients' start-up queries.

DuckDB ships a few ``pg_catalog`` views, but they are too thin for these clients (no
``pg_database.encoding``, every constraint index missing from ``pg_index``, ``indkey`` NULL,
foreign keys with no referenced table) and several functions they call do not exist
(``pg_encoding_to_char``, ``pg_get_indexdef``, ``pg_get_function_result`` ...). Two things
fill the gap, neither of which knows any client's query text:

* `install` creates, on each session's own cursor, TEMP views named as PostgreSQL's catalog
  tables and TEMP macros named as its functions, derived from ``duckdb_tables()``,
  ``duckdb_columns()``, ``duckdb_constraints()``, ``duckdb_indexes()`` and friends. Temporary
  objects are the session's alone, are never written to the database file, and are found
  before DuckDB's own views and functions of the same name.
* `rewrite` turns the parts of PostgreSQL's syntax DuckDB cannot take into forms that reach
  those objects: ``pg_catalog.`` qualifiers (DuckDB's ``pg_catalog`` schema is read-only, so
  the names are resolved unqualified), ``OPERATOR(pg_catalog.~)``, ``COLLATE pg_catalog.default``,
  and casts to ``regclass``/``regtype``/``regnamespace``/``regproc`` (an oid where it is compared,
  the name where it is shown). It runs only on statements that contain one of these, and
  its result is cached per text.

What is modelled: tables, views, sequences, explicit indexes, and the indexes DuckDB keeps
for PRIMARY KEY and UNIQUE constraints (listed with the names PostgreSQL would give them,
``<table>_pkey`` and ``<table>_<columns>_key``, as are foreign keys, ``<table>_<columns>_fkey``,
since DuckDB does not keep constraint names of its own). DuckDB's ART indexes are listed with
the access method ``btree``, which is what clients expect of an ordered index. Types are the
PostgreSQL types the proxy sends in RowDescription (`duck_values.type_oid`); ``VARCHAR(n)``
has no length in DuckDB, so it is ``text``. There is one database (the one the client named),
one role (the session's user) and no triggers, policies, publications, inheritance or
operator classes: those catalogs exist and are empty.
"""

from __future__ import annotations

import functools
import re

import duckdb
import sqlglot
from sqlglot import exp
from sqlglot.errors import SqlglotError

from rlqopt.connectors.quoting import quote_literal
from rlqopt.server.proxy.duckdb import settings as duck_settings
from rlqopt.server.proxy.duckdb import values as duck_values

CACHE_SIZE = 1024
# What version() says: PostgreSQL's shape (clients parse "PostgreSQL <major>.<minor>"), then what serves it.
VERSION = (
    f"PostgreSQL {duck_settings.SERVER_VERSION} on x86_64-pc-linux-gnu, rlqopt embedded DuckDB {duckdb.__version__}"
)
DATABASE_VARIABLE = "rlqopt_database"  # the database name the client asked for
USER_VARIABLE = "rlqopt_user"

# PostgreSQL's own oids for the types the proxy sends (pg_type.dat): name, format_type's name, typlen,
# typcategory, typinput.
_PG_TYPES = {
    16: ("bool", "boolean", 1, "B"),
    17: ("bytea", "bytea", -1, "U"),
    18: ("char", '"char"', 1, "Z"),
    19: ("name", "name", 64, "S"),
    20: ("int8", "bigint", 8, "N"),
    21: ("int2", "smallint", 2, "N"),
    23: ("int4", "integer", 4, "N"),
    25: ("text", "text", -1, "S"),
    26: ("oid", "oid", 4, "N"),
    114: ("json", "json", -1, "U"),
    700: ("float4", "real", 4, "N"),
    701: ("float8", "double precision", 8, "N"),
    1043: ("varchar", "character varying", -1, "S"),
    1082: ("date", "date", 4, "D"),
    1083: ("time", "time without time zone", 8, "D"),
    1114: ("timestamp", "timestamp without time zone", 8, "D"),
    1184: ("timestamptz", "timestamp with time zone", 8, "D"),
    1186: ("interval", "interval", 16, "T"),
    1700: ("numeric", "numeric", -1, "N"),
    2950: ("uuid", "uuid", 16, "U"),
}
# DuckDB's names of its column types; each is listed as the PostgreSQL type RowDescription gives it.
_DUCK_TYPES = (
    "BOOLEAN", "TINYINT", "SMALLINT", "UTINYINT", "INTEGER", "USMALLINT", "BIGINT", "UINTEGER", "UBIGINT",
    "HUGEINT", "UHUGEINT", "FLOAT", "DOUBLE", "VARCHAR", "BLOB", "DATE", "TIME", "TIMESTAMP", "TIMESTAMP_NS",
    "TIMESTAMP_MS", "TIMESTAMP_S", "TIMESTAMP WITH TIME ZONE", "INTERVAL", "UUID", "JSON",
)  # fmt: skip
# Catalog tables clients name in casts to regclass ('pg_class'::regclass is pg_description's classoid).
_CATALOG_OIDS = {
    "pg_type": 1247, "pg_attribute": 1249, "pg_proc": 1255, "pg_class": 1259, "pg_database": 1262,
    "pg_namespace": 2615, "pg_constraint": 2606, "pg_index": 2610, "pg_description": 2609,
}  # fmt: skip
PG_CATALOG_OID, INFORMATION_SCHEMA_OID, ROLE_OID, DATABASE_OID = 11, 13_000, 10, 16_384
HEAP_AM, BTREE_AM = 2, 403
CATALOG = "rlqopt_catalog"  # an in-memory database attached to the instance: nothing is written to the file
_USER_DATABASES = f"database_name NOT IN ('system', 'temp', '{CATALOG}')"


def _case(subject: str, cases: dict[str, str], default: str) -> str:
    return f"CASE {subject} " + " ".join(f"WHEN {k} THEN {v}" for k, v in cases.items()) + f" ELSE {default} END"


_TYPE_OID = (
    "CASE WHEN data_type LIKE 'DECIMAL%' THEN 1700 "
    + " ".join(f"WHEN data_type = {quote_literal(t)} THEN {duck_values.type_oid(t)}" for t in _DUCK_TYPES)
    + f" ELSE {duck_values.TEXT} END"
)
_TYPE_ROWS = ", ".join(
    f"({oid}, {quote_literal(name)}, {length}, {quote_literal(category)}, {quote_literal(name + 'in')})"
    for oid, (name, _, length, category) in _PG_TYPES.items()
)
_FORMAT_NAMES = {str(oid): quote_literal(shown) for oid, (_, shown, _, _) in _PG_TYPES.items()}

# Columns of the constraint-backed indexes and of explicit ones, one row per key column: an explicit index's
# element is a column (attnum > 0) or an expression (attnum 0), as in pg_index.indkey.
_INDEX_PARTS = f"""
CREATE OR REPLACE VIEW __rlqopt_index_parts AS
WITH cols AS (SELECT table_oid, column_name, column_index FROM duckdb_columns() WHERE {_USER_DATABASES}),
explicit AS (
  SELECT i.index_oid, i.table_oid, trim(e.part, '''') AS part, e.ord
  FROM duckdb_indexes() i,
       unnest(string_split(trim(i.expressions, '[]'), ', ')) WITH ORDINALITY AS e(part, ord)
  WHERE i.{_USER_DATABASES})
SELECT x.index_oid, x.table_oid, x.ord, coalesce(c.column_index, 0) AS attnum,
       coalesce(c.column_name, x.part) AS element
FROM explicit x LEFT JOIN cols c ON c.table_oid = x.table_oid AND lower(c.column_name) = lower(trim(x.part, '"'))
UNION ALL
SELECT k.table_oid * 1000000 + k.constraint_index, k.table_oid, g.ord, k.constraint_column_indexes[g.ord] + 1,
       k.constraint_column_names[g.ord]
FROM duckdb_constraints() k, generate_series(1, len(k.constraint_column_indexes)) AS g(ord)
WHERE k.constraint_type IN ('PRIMARY KEY', 'UNIQUE') AND k.{_USER_DATABASES}
"""

_INDEXES = f"""
CREATE OR REPLACE VIEW __rlqopt_indexes AS
SELECT i.index_oid AS oid, i.index_name AS relname, i.schema_oid AS relnamespace, i.schema_name, i.table_oid,
       i.table_name, i.is_unique, false AS is_primary
FROM duckdb_indexes() i WHERE i.{_USER_DATABASES}
UNION ALL
SELECT k.table_oid * 1000000 + k.constraint_index, k.table_name || CASE k.constraint_type WHEN 'PRIMARY KEY'
         THEN '_pkey' ELSE '_' || array_to_string(k.constraint_column_names, '_') || '_key' END,
       k.schema_oid, k.schema_name, k.table_oid, k.table_name, true, k.constraint_type = 'PRIMARY KEY'
FROM duckdb_constraints() k
WHERE k.constraint_type IN ('PRIMARY KEY', 'UNIQUE') AND k.{_USER_DATABASES}
"""

_CONSTRAINTS = f"""
CREATE OR REPLACE VIEW __rlqopt_constraints AS
WITH cols AS (
  SELECT table_oid, list(column_name ORDER BY column_index) AS names FROM duckdb_columns()
  WHERE {_USER_DATABASES} GROUP BY table_oid)
SELECT k.table_oid * 1000000 + k.constraint_index AS oid,
       k.table_name || CASE k.constraint_type WHEN 'PRIMARY KEY' THEN '_pkey'
         ELSE '_' || array_to_string(k.constraint_column_names, '_') || CASE k.constraint_type
           WHEN 'UNIQUE' THEN '_key' WHEN 'FOREIGN KEY' THEN '_fkey' ELSE '_check' END END AS conname,
       k.schema_oid AS connamespace,
       CASE k.constraint_type WHEN 'PRIMARY KEY' THEN 'p' WHEN 'UNIQUE' THEN 'u' WHEN 'FOREIGN KEY' THEN 'f'
         ELSE 'c' END AS contype,
       k.table_oid AS conrelid,
       CASE WHEN k.constraint_type IN ('PRIMARY KEY', 'UNIQUE') THEN k.table_oid * 1000000 + k.constraint_index
         ELSE 0 END AS conindid,
       coalesce(r.table_oid, 0) AS confrelid,
       list_transform(k.constraint_column_indexes, lambda i: i + 1) AS conkey,
       CASE WHEN r.table_oid IS NOT NULL
         THEN list_transform(k.referenced_column_names, lambda n: list_position(rc.names, n)) END AS confkey,
       CASE k.constraint_type
         WHEN 'PRIMARY KEY' THEN 'PRIMARY KEY (' || array_to_string(k.constraint_column_names, ', ') || ')'
         WHEN 'UNIQUE' THEN 'UNIQUE (' || array_to_string(k.constraint_column_names, ', ') || ')'
         WHEN 'FOREIGN KEY' THEN 'FOREIGN KEY (' || array_to_string(k.constraint_column_names, ', ')
           || ') REFERENCES ' || k.referenced_table || '(' || array_to_string(k.referenced_column_names, ', ') || ')'
         ELSE 'CHECK (' || coalesce(k.expression, k.constraint_text) || ')' END AS condef
FROM duckdb_constraints() k
LEFT JOIN duckdb_tables() r ON k.constraint_type = 'FOREIGN KEY' AND r.database_name = k.database_name
  AND r.schema_name = k.schema_name AND lower(r.table_name) = lower(k.referenced_table)
LEFT JOIN cols rc ON rc.table_oid = r.table_oid
WHERE k.constraint_type IN ('PRIMARY KEY', 'UNIQUE', 'FOREIGN KEY', 'CHECK') AND k.{_USER_DATABASES}
"""

_CLASS_COLUMNS = (
    "oid, relname, relnamespace, relkind, relam, reltuples, relhasindex, relnatts, relchecks, relpersistence, "
    f"0 AS reltype, 0 AS reloftype, {ROLE_OID} AS relowner, 0 AS relfilenode, 0 AS reltablespace, 1 AS relpages, "
    "0 AS relallvisible, 0 AS reltoastrelid, false AS relisshared, false AS relhasrules, relhastriggers, "
    "false AS relhassubclass, false AS relrowsecurity, false AS relforcerowsecurity, true AS relispopulated, "
    "'d' AS relreplident, false AS relispartition, 0 AS relrewrite, 0 AS relfrozenxid, 0 AS relminmxid, "
    "CAST(NULL AS VARCHAR[]) AS relacl, CAST(NULL AS VARCHAR[]) AS reloptions, CAST(NULL AS VARCHAR) AS relpartbound"
)

_CLASS = f"""
CREATE OR REPLACE VIEW pg_class AS SELECT {_CLASS_COLUMNS} FROM (
  SELECT table_oid AS oid, table_name AS relname, schema_oid AS relnamespace, 'r' AS relkind, {HEAP_AM} AS relam,
         CAST(estimated_size AS FLOAT) AS reltuples,
         index_count > 0 OR has_primary_key OR EXISTS (SELECT 1 FROM __rlqopt_indexes x WHERE x.table_oid = t.table_oid)
           AS relhasindex,
         column_count AS relnatts, check_constraint_count AS relchecks,
         CASE WHEN temporary THEN 't' ELSE 'p' END AS relpersistence,
         EXISTS (SELECT 1 FROM __rlqopt_constraints k WHERE k.contype = 'f'
                 AND t.table_oid IN (k.conrelid, k.confrelid)) AS relhastriggers  -- PostgreSQL's FK triggers
  FROM duckdb_tables() t WHERE {_USER_DATABASES}
  UNION ALL
  SELECT view_oid, view_name, schema_oid, 'v', 0, 0, false, column_count, 0,
         CASE WHEN temporary THEN 't' ELSE 'p' END, false
  FROM duckdb_views() WHERE {_USER_DATABASES} AND NOT internal
  UNION ALL
  SELECT sequence_oid, sequence_name, schema_oid, 'S', 0, 1, false, 3, 0,
         CASE WHEN temporary THEN 't' ELSE 'p' END, false
  FROM duckdb_sequences() WHERE {_USER_DATABASES}
  UNION ALL
  SELECT oid, relname, relnamespace, 'i', {BTREE_AM}, 0, false,
         (SELECT count(*) FROM __rlqopt_index_parts p WHERE p.index_oid = x.oid), 0, 'p', false
  FROM __rlqopt_indexes x)
"""

_INDEX = """
CREATE OR REPLACE VIEW pg_index AS
SELECT x.oid AS indexrelid, x.table_oid AS indrelid, CAST(len(p.indkey) AS SMALLINT) AS indnatts,
       CAST(len(p.indkey) AS SMALLINT) AS indnkeyatts, x.is_unique AS indisunique, x.is_primary AS indisprimary,
       false AS indnullsnotdistinct, false AS indisexclusion, true AS indimmediate, false AS indisclustered,
       true AS indisvalid, false AS indcheckxmin, true AS indisready, true AS indislive, false AS indisreplident,
       p.indkey, list_transform(p.indkey, lambda k: 0) AS indcollation,
       list_transform(p.indkey, lambda k: 0) AS indclass,
       list_transform(p.indkey, lambda k: 0) AS indoption,
       CASE WHEN list_contains(p.indkey, 0) THEN p.elements END AS indexprs, CAST(NULL AS VARCHAR) AS indpred
FROM __rlqopt_indexes x JOIN (
  SELECT index_oid, list(attnum ORDER BY ord) AS indkey, array_to_string(list(element ORDER BY ord), ', ') AS elements
  FROM __rlqopt_index_parts GROUP BY index_oid) p ON p.index_oid = x.oid
"""

_CONSTRAINT = """
CREATE OR REPLACE VIEW pg_constraint AS
SELECT oid, conname, connamespace, contype, false AS condeferrable, false AS condeferred, true AS convalidated,
       conrelid, 0 AS contypid, conindid, 0 AS conparentid, confrelid, 'a' AS confupdtype, 'a' AS confdeltype,
       's' AS confmatchtype, true AS conislocal, 0 AS coninhcount, false AS connoinherit, conkey, confkey,
       CAST(NULL AS INTEGER[]) AS conpfeqop, CAST(NULL AS INTEGER[]) AS conppeqop, CAST(NULL AS INTEGER[]) AS conffeqop,
       CAST(NULL AS INTEGER[]) AS conexclop, CAST(NULL AS VARCHAR) AS conbin
FROM __rlqopt_constraints
"""

_ATTRIBUTE = f"""
CREATE OR REPLACE VIEW pg_attribute AS
SELECT table_oid AS attrelid, column_name AS attname, {_TYPE_OID} AS atttypid, -1 AS attstattarget,
       CAST(-1 AS SMALLINT) AS attlen, CAST(column_index AS SMALLINT) AS attnum, 0 AS attndims, -1 AS attcacheoff,
       CASE WHEN data_type LIKE 'DECIMAL%' THEN ((numeric_precision << 16) | numeric_scale) + 4 ELSE -1 END
         AS atttypmod,
       false AS attbyval, 'p' AS attstorage, 'i' AS attalign, NOT is_nullable AS attnotnull,
       column_default IS NOT NULL AS atthasdef, false AS atthasmissing, '' AS attidentity,
       CASE WHEN is_generated THEN 's' ELSE '' END AS attgenerated, false AS attisdropped, true AS attislocal,
       0 AS attinhcount, 0 AS attcollation, '' AS attcompression, CAST(NULL AS VARCHAR[]) AS attacl,
       CAST(NULL AS VARCHAR[]) AS attoptions, CAST(NULL AS VARCHAR[]) AS attfdwoptions,
       CAST(NULL AS VARCHAR) AS attmissingval
FROM duckdb_columns() WHERE {_USER_DATABASES}
"""

_INDEXDEF = (  # pg_get_indexdef: the whole definition (column 0) or one key column
    "CASE WHEN {column} = 0 THEN (SELECT 'CREATE ' || CASE WHEN x.is_unique THEN 'UNIQUE ' ELSE '' END || 'INDEX '"
    " || x.relname || ' ON ' || x.schema_name || '.' || x.table_name || ' USING btree (' || (SELECT"
    " array_to_string(list(p.element ORDER BY p.ord), ', ') FROM __rlqopt_index_parts p WHERE p.index_oid = x.oid)"
    " || ')' FROM __rlqopt_indexes x WHERE x.oid = m_index)"
    " ELSE (SELECT p.element FROM __rlqopt_index_parts p WHERE p.index_oid = m_index AND p.ord = {column}) END"
)
# Functions (TEMP macros): DuckDB's own of the same name are shadowed for this session only.
_MACROS = (
    f"version() AS {quote_literal(VERSION)}",
    f"current_database() AS getvariable('{DATABASE_VARIABLE}')",
    f"current_catalog() AS getvariable('{DATABASE_VARIABLE}')",
    f"current_user() AS getvariable('{USER_VARIABLE}')",
    f"session_user() AS getvariable('{USER_VARIABLE}')",
    f"pg_get_userbyid(m_role) AS getvariable('{USER_VARIABLE}')",
    "pg_encoding_to_char(m_encoding) AS CASE m_encoding WHEN 6 THEN 'UTF8' WHEN 0 THEN 'SQL_ASCII' ELSE '' END",
    "pg_char_to_encoding(m_name) AS CASE upper(m_name) WHEN 'UTF8' THEN 6 WHEN 'SQL_ASCII' THEN 0 ELSE -1 END",
    "format_type(m_type, m_mod) AS CASE "
    "WHEN m_type = 1700 AND m_mod >= 4 THEN 'numeric(' || ((m_mod - 4) >> 16) || ',' || ((m_mod - 4) & 65535) || ')' "
    "WHEN m_type = 1043 AND m_mod >= 4 THEN 'character varying(' || (m_mod - 4) || ')' "
    "ELSE " + _case("m_type", _FORMAT_NAMES, "NULL") + " END",
    "pg_get_expr(m_expr, m_rel) AS m_expr, (m_expr, m_rel, m_pretty) AS m_expr",
    "pg_get_constraintdef(m_constraint) AS (SELECT condef FROM __rlqopt_constraints WHERE oid = m_constraint), "
    "(m_constraint, m_pretty) AS (SELECT condef FROM __rlqopt_constraints WHERE oid = m_constraint)",
    f"pg_get_indexdef(m_index) AS {_INDEXDEF.format(column='0')}, "
    f"(m_index, m_column, m_pretty) AS {_INDEXDEF.format(column='m_column')}",
    "pg_get_viewdef(m_view) AS (SELECT sql FROM duckdb_views() WHERE view_oid = m_view), "
    "(m_view, m_pretty) AS (SELECT sql FROM duckdb_views() WHERE view_oid = m_view)",
    "pg_get_function_result(m_function) AS "
    "(SELECT coalesce(lower(prorettype), 'unknown') FROM pg_proc WHERE oid = m_function)",
    "pg_get_function_arguments(m_function) AS (SELECT array_to_string(list_transform(list_zip(proargnames, "
    "coalesce(proargtypes, [])), lambda a: trim(a[1] || ' ' || coalesce(lower(a[2]), ''))), ', ') FROM pg_proc "
    "WHERE oid = m_function)",
    "pg_get_function_identity_arguments(m_function) AS pg_get_function_arguments(m_function)",
    "obj_description(m_object) AS (SELECT description FROM pg_description WHERE objoid = m_object AND objsubid = 0)",
    "obj_description(m_object, m_catalog) AS "
    "(SELECT description FROM pg_description WHERE objoid = m_object AND objsubid = 0)",
    "col_description(m_table, m_column) AS "
    "(SELECT description FROM pg_description WHERE objoid = m_table AND objsubid = m_column)",
    "shobj_description(m_object, m_catalog) AS CAST(NULL AS VARCHAR)",
    "pg_table_is_visible(m_rel) AS true",
    "pg_type_is_visible(m_type) AS true",
    "pg_function_is_visible(m_function) AS true",
    "pg_get_serial_sequence(m_table, m_column) AS CAST(NULL AS VARCHAR)",
    "pg_relation_is_publishable(m_rel) AS false",
    "pg_get_statisticsobjdef_columns(m_stat) AS CAST(NULL AS VARCHAR)",
    "pg_get_triggerdef(m_trigger) AS CAST(NULL AS VARCHAR), (m_trigger, m_pretty) AS CAST(NULL AS VARCHAR)",
    "array_upper(m_array, m_dimension) AS len(m_array)",
    "array_lower(m_array, m_dimension) AS CASE WHEN len(m_array) > 0 THEN 1 END",
    # information_schema._pg_expandarray: the elements of an array with their 1-based positions, one row each.
    "_pg_expandarray(m_array) AS "
    "unnest(list_transform(generate_series(1, len(m_array)), lambda i: {'x': m_array[i], 'n': i}))",
    # regclass/regtype/... as `rewrite` spells them: the name of an oid, or the oid of a name.
    "__rlqopt_relname(m_rel) AS (SELECT relname FROM pg_class WHERE oid = m_rel)",
    "__rlqopt_relation_oid(m_relation) AS CASE WHEN regexp_full_match(m_relation, '\\d+') "
    "THEN CAST(m_relation AS BIGINT) "
    "ELSE coalesce("
    + _case("lower(m_relation)", {quote_literal(k): str(v) for k, v in _CATALOG_OIDS.items()}, "NULL")
    + ", (SELECT min(oid) FROM pg_class WHERE relname = trim(regexp_replace(m_relation, '^.*\\.', ''), '\"'))) END",
    "__rlqopt_typname(m_type) AS format_type(m_type, NULL)",
    # A type's oid by its name (`int4`, `integer`, `pg_catalog.hstore`), NULL for none: psycopg's TypeInfo.fetch.
    "to_regtype(m_type) AS (SELECT min(oid) FROM pg_type WHERE typname = lower(regexp_replace(m_type, '^.*\\.', '')) "
    "OR format_type(oid, NULL) = lower(m_type))",
    "__rlqopt_nspname(m_namespace) AS (SELECT nspname FROM pg_namespace WHERE oid = m_namespace)",
    "__rlqopt_proname(m_function) AS (SELECT proname FROM pg_proc WHERE oid = m_function)",
    "pg_partition_ancestors(m_rel) AS __rlqopt_relation_oid(CAST(m_rel AS VARCHAR))",
    # ... and in FROM, with its depth (a table macro numbers no rows WITH ORDINALITY): a relation is its own ancestor.
    "__rlqopt_partition_ancestors(m_rel) AS TABLE SELECT m_rel AS relid, 1 AS depth",
)

_EMPTY = {  # catalogs that have no rows here, with the columns clients select from them
    "pg_policy": "0 AS oid, '' AS polname, 0 AS polrelid, 'r' AS polcmd, true AS polpermissive, "
    "CAST([] AS BIGINT[]) AS polroles, CAST(NULL AS VARCHAR) AS polqual, CAST(NULL AS VARCHAR) AS polwithcheck",
    "pg_statistic_ext": "0 AS oid, 0 AS stxrelid, '' AS stxname, 0 AS stxnamespace, 0 AS stxowner, "
    "-1 AS stxstattarget, CAST([] AS SMALLINT[]) AS stxkeys, CAST([] AS VARCHAR[]) AS stxkind",
    "pg_publication": "0 AS oid, '' AS pubname, 0 AS pubowner, false AS puballtables, false AS pubinsert, "
    "false AS pubupdate, false AS pubdelete, false AS pubtruncate, false AS pubviaroot",
    "pg_publication_namespace": "0 AS oid, 0 AS pnpubid, 0 AS pnnspid",
    "pg_publication_rel": "0 AS oid, 0 AS prpubid, 0 AS prrelid, CAST(NULL AS VARCHAR) AS prqual, "
    "CAST(NULL AS SMALLINT[]) AS prattrs",
    "pg_trigger": "0 AS oid, 0 AS tgrelid, 0 AS tgparentid, '' AS tgname, 0 AS tgfoid, 0 AS tgtype, "
    "'O' AS tgenabled, false AS tgisinternal, 0 AS tgconstrrelid, 0 AS tgconstrindid, 0 AS tgconstraint, "
    "false AS tgdeferrable, false AS tginitdeferred, 0 AS tgnargs",
    "pg_inherits": "0 AS inhrelid, 0 AS inhparent, 0 AS inhseqno, false AS inhdetachpending",
    "pg_opclass": "0 AS oid, 0 AS opcmethod, '' AS opcname, 0 AS opcnamespace, 0 AS opcowner, 0 AS opcfamily, "
    "0 AS opcintype, true AS opcdefault, 0 AS opckeytype",
    "pg_collation": "0 AS oid, '' AS collname, 0 AS collnamespace, 0 AS collowner, 'c' AS collprovider, "
    "true AS collisdeterministic, -1 AS collencoding, '' AS collcollate, '' AS collctype",
    "pg_rewrite": "0 AS oid, '' AS rulename, 0 AS ev_class, '1' AS ev_type, 'O' AS ev_enabled, false AS is_instead",
    "pg_extension": "0 AS oid, '' AS extname, 0 AS extowner, 0 AS extnamespace, false AS extrelocatable, "
    "'' AS extversion",
    "pg_foreign_table": "0 AS ftrelid, 0 AS ftserver",
    "pg_partitioned_table": "0 AS partrelid, 'r' AS partstrat, 0 AS partnatts",
    "pg_depend": "0 AS classid, 0 AS objid, 0 AS objsubid, 0 AS refclassid, 0 AS refobjid, 0 AS refobjsubid, "
    "'n' AS deptype",
}

_VIEWS = (
    _INDEX_PARTS,
    _INDEXES,
    _CONSTRAINTS,
    _CLASS,
    _INDEX,
    _CONSTRAINT,
    _ATTRIBUTE,
    f"""CREATE OR REPLACE VIEW pg_namespace AS
        SELECT oid, schema_name AS nspname, {ROLE_OID} AS nspowner, CAST(NULL AS VARCHAR[]) AS nspacl
        FROM duckdb_schemas() WHERE {_USER_DATABASES}
        UNION ALL SELECT {PG_CATALOG_OID}, 'pg_catalog', {ROLE_OID}, NULL
        UNION ALL SELECT {INFORMATION_SCHEMA_OID}, 'information_schema', {ROLE_OID}, NULL""",
    f"""CREATE OR REPLACE VIEW pg_type AS
        SELECT oid, typname, {PG_CATALOG_OID} AS typnamespace, {ROLE_OID} AS typowner,
               CAST(typlen AS SMALLINT) AS typlen,
               typlen > 0 AS typbyval, 'b' AS typtype, typcategory, false AS typispreferred, true AS typisdefined,
               ',' AS typdelim, 0 AS typrelid, 0 AS typsubscript, 0 AS typelem, 0 AS typarray, typinput,
               replace(typinput, 'in', 'out') AS typoutput, replace(typinput, 'in', 'recv') AS typreceive,
               replace(typinput, 'in', 'send') AS typsend, 0 AS typmodin, 0 AS typmodout, 0 AS typanalyze,
               'i' AS typalign, 'p' AS typstorage, false AS typnotnull, 0 AS typbasetype, -1 AS typtypmod,
               0 AS typndims, 0 AS typcollation, CAST(NULL AS VARCHAR) AS typdefaultbin,
               CAST(NULL AS VARCHAR) AS typdefault, CAST(NULL AS VARCHAR[]) AS typacl
        FROM (VALUES {_TYPE_ROWS}) t(oid, typname, typlen, typcategory, typinput)""",
    f"""CREATE OR REPLACE VIEW pg_database AS
        SELECT {DATABASE_OID} AS oid, getvariable('{DATABASE_VARIABLE}') AS datname, {ROLE_OID} AS datdba,
               6 AS encoding,
               'c' AS datlocprovider, false AS datistemplate, true AS datallowconn, -1 AS datconnlimit,
               0 AS datfrozenxid, 0 AS datminmxid, 1663 AS dattablespace, 'C' AS datcollate, 'C' AS datctype,
               CAST(NULL AS VARCHAR) AS daticulocale, CAST(NULL AS VARCHAR) AS datcollversion,
               CAST(NULL AS VARCHAR[]) AS datacl""",
    f"""CREATE OR REPLACE VIEW pg_roles AS
        SELECT {ROLE_OID} AS oid, getvariable('{USER_VARIABLE}') AS rolname, true AS rolsuper, true AS rolinherit,
               true AS rolcreaterole, true AS rolcreatedb, true AS rolcanlogin, false AS rolreplication,
               -1 AS rolconnlimit, '********' AS rolpassword, CAST(NULL AS TIMESTAMP) AS rolvaliduntil,
               true AS rolbypassrls, CAST(NULL AS VARCHAR[]) AS rolconfig""",
    f"""CREATE OR REPLACE VIEW pg_user AS
        SELECT getvariable('{USER_VARIABLE}') AS usename, {ROLE_OID} AS usesysid, true AS usecreatedb, true AS usesuper,
               false AS userepl, true AS usebypassrls, '********' AS passwd, CAST(NULL AS TIMESTAMP) AS valuntil,
               CAST(NULL AS VARCHAR[]) AS useconfig""",
    f"""CREATE OR REPLACE VIEW pg_am AS
        SELECT * FROM (VALUES ({HEAP_AM}, 'heap', 't'), ({BTREE_AM}, 'btree', 'i')) a(oid, amname, amtype)""",
    f"""CREATE OR REPLACE VIEW pg_attrdef AS
        SELECT table_oid * 1000 + column_index AS oid, table_oid AS adrelid, CAST(column_index AS SMALLINT) AS adnum,
               column_default AS adbin
        FROM duckdb_columns() WHERE {_USER_DATABASES} AND column_default IS NOT NULL""",
    f"""CREATE OR REPLACE VIEW pg_description AS
        SELECT table_oid AS objoid, {_CATALOG_OIDS['pg_class']} AS classoid, 0 AS objsubid, comment AS description
        FROM duckdb_tables() WHERE {_USER_DATABASES} AND comment IS NOT NULL
        UNION ALL SELECT view_oid, {_CATALOG_OIDS['pg_class']}, 0, comment
        FROM duckdb_views() WHERE {_USER_DATABASES} AND comment IS NOT NULL
        UNION ALL SELECT table_oid, {_CATALOG_OIDS['pg_class']}, column_index, comment
        FROM duckdb_columns() WHERE {_USER_DATABASES} AND comment IS NOT NULL""",
    f"""CREATE OR REPLACE VIEW pg_proc AS
        SELECT f.function_oid AS oid, f.function_name AS proname, s.oid AS pronamespace, {ROLE_OID} AS proowner,
               0 AS prolang, 0 AS procost, 0 AS prorows, 0 AS provariadic, 0 AS prosupport,
               CASE WHEN f.function_type = 'aggregate' THEN 'a' ELSE 'f' END AS prokind, false AS prosecdef,
               false AS proleakproof, false AS proisstrict, f.function_type LIKE '%table%' AS proretset,
               'v' AS provolatile, 'u' AS proparallel, len(f.parameters) AS pronargs, 0 AS pronargdefaults,
               f.return_type AS prorettype, f.parameter_types AS proargtypes, f.parameters AS proargnames,
               f.macro_definition AS prosrc, CAST(NULL AS VARCHAR[]) AS proacl
        FROM duckdb_functions() f JOIN duckdb_schemas() s USING (database_name, schema_name)
        WHERE f.{_USER_DATABASES} AND NOT f.internal""",
    f"""CREATE OR REPLACE VIEW pg_sequence AS
        SELECT sequence_oid AS seqrelid, 20 AS seqtypid, start_value AS seqstart, increment_by AS seqincrement,
               max_value AS seqmax, min_value AS seqmin, 1 AS seqcache, cycle AS seqcycle
        FROM duckdb_sequences() WHERE {_USER_DATABASES}""",
    *(f"CREATE OR REPLACE VIEW {name} AS SELECT * FROM (SELECT {columns}) WHERE false"
      for name, columns in _EMPTY.items()),
)  # fmt: skip

_OWN = re.compile(r"(?<![\w.'])(__rlqopt_\w+|pg_[a-z_]+|format_type)(?![\w.'])")


def _qualified(sql: str) -> str:
    """`sql` with its references to the emulated catalog spelled in full (DuckDB's own views have the same names)."""
    return _OWN.sub(lambda m: f"{CATALOG}.main.{m.group(1)}" if m.group(1) in _NAMES else m.group(1), sql)


_VIEW_NAMES = tuple(re.search(r"VIEW (\w+)", v).group(1) for v in _VIEWS)  # type: ignore[union-attr]
_MACRO_NAMES = tuple(m.split("(", 1)[0] for m in _MACROS)
_NAMES = frozenset(_VIEW_NAMES + _MACRO_NAMES)
TABLES = frozenset(n for n in _VIEW_NAMES if not n.startswith("__"))
FUNCTIONS = frozenset(n for n in _MACRO_NAMES if not n.startswith("__"))
DDL = (
    f"ATTACH IF NOT EXISTS ':memory:' AS {CATALOG}",
    *(_qualified(v) for v in _VIEWS),
    *(
        f"CREATE OR REPLACE MACRO {CATALOG}.main.{name}{_qualified(m[len(name) :])}"
        for name, m in zip(_MACRO_NAMES, _MACROS, strict=True)
    ),
)


def install(conn: duckdb.DuckDBPyConnection) -> None:
    """Create the catalog once per database instance, in an attached in-memory database every cursor sees."""
    for statement in DDL:
        conn.execute(statement)


def begin_session(cursor: duckdb.DuckDBPyConnection, *, database: str, user: str, settings: dict[str, str]) -> None:
    """What the catalog says of one session: the database name the client asked for, its user, and the settings
    its start-up packet gave (`duck_settings.initial`); the values are the client's, so they are bound."""
    for variable, value in {DATABASE_VARIABLE: database, USER_VARIABLE: user, **settings}.items():
        cursor.execute(f"SET VARIABLE {variable} = $1", [value])


# -- rewriting a statement's text --------------------------------------------------

# SQL's user keywords that sqlglot reads as a column (DuckDB's own answer "duckdb"): PostgreSQL's current_user.
_USER_KEYWORDS = frozenset({"current_role", "user"})
# A statement is rewritten when it names something emulated here, or spells PostgreSQL syntax DuckDB lacks.
_NEEDS = re.compile(
    r"\b(?:"
    + "|".join(sorted(TABLES | FUNCTIONS | _USER_KEYWORDS | {"current_setting"}))
    + r")\b|\bjson_build_object\b|pg_catalog\s*\.|\bOPERATOR\s*\(|\bCOLLATE\b|\breg(?:class|type|namespace|proc)\b",
    re.I,
)
_OPERATORS = frozenset(
    {"~", "!~", "~*", "!~*", "~~", "!~~", "~~*", "!~~*", "=", "<>", "!=", "<", ">", "<=", ">=", "||"}
)
_REG_TYPES = {"regclass": ("__rlqopt_relname", "__rlqopt_relation_oid"), "regtype": ("__rlqopt_typname", None),
              "regnamespace": ("__rlqopt_nspname", None), "regproc": ("__rlqopt_proname", None)}  # fmt: skip
_SCHEMAS = frozenset({"pg_catalog", "information_schema"})
_TABLE_FUNCTIONS = {"pg_partition_ancestors": "__rlqopt_partition_ancestors"}
# int2vector and oidvector columns: PostgreSQL prints them as numbers separated by spaces, and drivers parse that.
_VECTORS = frozenset({"indkey", "indclass", "indcollation", "indoption", "proargtypes"})
_RENAMED = {"json_build_object": "json_object"}  # PostgreSQL's functions DuckDB has under another name
_TYPED_FUNCTIONS = {  # what sqlglot reads into a node of its own rather than a call by name
    exp.CurrentVersion: "version",
    exp.CurrentUser: "current_user",
    exp.SessionUser: "session_user",
    exp.CurrentDatabase: "current_database",
    exp.CurrentCatalog: "current_catalog",
}


def _call(name: str, args: list[exp.Expr]) -> exp.Expr:
    """A call of the emulation's function `name`, its arguments rewritten too."""
    return exp.Anonymous(this=f"{CATALOG}.main.{name}", expressions=[_fixed(a) for a in args])


def _fixed(node: exp.Expr) -> exp.Expr:
    """`node` (a copy) rewritten: what replaces a node is not visited by the transform that put it there."""
    return node.transform(_transform)


def _type_name(to: exp.DataType) -> str:
    """A cast's target as PostgreSQL names it, lower case, without a ``pg_catalog.`` qualifier."""
    kind = to.args.get("kind")
    if to.this == exp.DataType.Type.USERDEFINED and isinstance(kind, exp.Dot):
        return kind.name.lower()
    return to.sql("postgres").lower().removeprefix("pg_catalog.")


def _unqualified_type(to: exp.DataType) -> exp.DataType:
    """``pg_catalog.int2`` (sqlglot keeps a qualified type as user-defined) as the plain type."""
    if to.this == exp.DataType.Type.ARRAY and to.expressions:
        return exp.DataType(this=exp.DataType.Type.ARRAY, expressions=[_unqualified_type(to.expressions[0])],
                            nested=True)  # fmt: skip
    kind = to.args.get("kind")
    if to.this == exp.DataType.Type.USERDEFINED and isinstance(kind, exp.Dot):
        name = kind.name.lower()
        return exp.DataType.build("BIGINT" if name == "oid" else "VARCHAR" if name in ("char", "name") else name,
                                  dialect="postgres")  # fmt: skip
    return to


def _shown(node: exp.Expr) -> bool:
    """Whether a value is shown rather than compared: a select item (aliased or not) or cast on to text."""
    parent = node.parent
    if isinstance(parent, exp.Alias):
        parent = parent.parent
    if isinstance(parent, exp.Select) and node.arg_key != "where":
        return node in parent.expressions or node.parent in parent.expressions
    return isinstance(parent, exp.Cast) and _type_name(parent.to) in ("text", "varchar", "name")


def _top_level_item(node: exp.Expr) -> bool:
    """Whether `node` is (the value of) an item of the statement's outermost select list: what the client reads."""
    item = node.parent if isinstance(node.parent, exp.Alias) else node
    select = item.parent
    if not isinstance(select, exp.Select) or item.arg_key != "expressions":
        return False
    while isinstance(select.parent, exp.Union):
        select = select.parent
    return select.parent is None


def _reg_cast(node: exp.Cast) -> exp.Expr | None:
    """A cast to regclass and its kin: the name where the value is shown, the oid of a quoted name (or number)."""
    kind = node.to
    name = kind.this.lower() if isinstance(kind, exp.ObjectIdentifier) else _type_name(kind)
    if name not in _REG_TYPES:
        return None
    to_name, to_oid = _REG_TYPES[name]
    value = node.this
    if isinstance(value, exp.Literal) and value.is_string:
        if to_oid is not None:
            return _call(to_oid, [value])
        return exp.Literal.string(value.name.rsplit(".", 1)[-1])  # 'pg_catalog.array_in'::regproc is its name
    if _shown(node):
        return _call(to_name, [value])
    return exp.cast(_fixed(value), "BIGINT")


def _operator(node: exp.Operator) -> exp.Expr:
    """``a OPERATOR(pg_catalog.~) b`` as ``a ~ b``."""
    op = str(node.args.get("operator", "")).replace(" ", "").rsplit(".", 1)[-1]
    if op not in _OPERATORS:
        raise SqlglotError(f"operator {op} is not supported")
    template = sqlglot.parse_one(f"__l {op} __r", read="postgres")
    for column in list(template.find_all(exp.Column)):
        column.replace(_fixed(node.this if column.name == "__l" else node.expression))
    return template


def _function(node: exp.Func, at: exp.Expr) -> exp.Expr | None:
    """A call of an emulated function (qualified by pg_catalog or not) as a call of the emulation's.

    `at` is the node it replaces (the call, or its pg_catalog-qualified Dot): a select item keeps the column name
    PostgreSQL gives it, the function's name.
    """
    name = node.name.lower() if isinstance(node, exp.Anonymous) else _TYPED_FUNCTIONS.get(type(node))
    replaced: exp.Expr | None = None
    if name in _RENAMED:
        replaced = exp.Anonymous(this=_RENAMED[name], expressions=[_fixed(a) for a in node.expressions])
    elif name == "current_setting" and node.expressions and isinstance(node.expressions[0], exp.Literal):
        replaced = duck_settings.current_setting(node.expressions[0].name)
    elif name in FUNCTIONS:
        replaced = _call(name, node.expressions if isinstance(node, exp.Anonymous) else [])
    if replaced is not None and isinstance(at.parent, exp.Select) and at.arg_key == "expressions":
        return exp.alias_(replaced, str(name), quoted=True)
    return replaced


# Statements that write to their target table (`this`, or `tables` / `expressions` for DROP and TRUNCATE).
_WRITES = (exp.Insert, exp.Update, exp.Delete, exp.Merge, exp.Create, exp.Drop, exp.Alter, exp.TruncateTable,
           exp.Comment)  # fmt: skip


def _written(table: exp.Table) -> bool:
    """Whether `table` is what its statement writes to: never redirected to the emulation, which is only read
    (DuckDB's own pg_catalog views refuse the write; `catalog_writes` refuses one that names the emulation)."""
    target = table.parent if isinstance(table.parent, exp.Schema) else table
    statement = target.parent
    if isinstance(statement, exp.Copy):
        return bool(statement.args.get("kind"))  # COPY ... FROM
    return isinstance(statement, _WRITES) and target.arg_key in ("this", "tables", "expressions")


def _user_keyword(column: exp.Column) -> bool:
    """``user`` or ``current_role`` (unqualified, unquoted): in PostgreSQL the session's user, never a column."""
    return not column.table and not column.this.quoted and column.name.lower() in _USER_KEYWORDS


def _transform(node: exp.Expr) -> exp.Expr:
    if isinstance(node, exp.Table) and isinstance(node.this, exp.Anonymous) and node.this.name in _TABLE_FUNCTIONS:
        node.set("this", _call(_TABLE_FUNCTIONS[node.this.name], node.this.expressions))
        node.set("db", None)
        node.set("ordinality", None)
    elif isinstance(node, exp.Table) and not node.args.get("catalog") and not _written(node):
        schema = node.db.lower()
        if schema in ("", "pg_catalog") and node.name.lower() in TABLES:
            node.set("catalog", exp.to_identifier(CATALOG))
            node.set("db", exp.to_identifier("main"))
        elif schema == "pg_catalog":  # DuckDB's own table function (generate_series) or view of the same name
            node.set("db", None)
    elif isinstance(node, exp.Column) and _user_keyword(node):
        user = _call("current_user", [])
        item = isinstance(node.parent, exp.Select) and node.arg_key == "expressions"  # PostgreSQL's column name
        return exp.alias_(user, node.name.lower(), quoted=True) if item else user
    elif isinstance(node, exp.Column):
        if node.args.get("db") is not None and node.db.lower() == "pg_catalog":
            node.set("db", None)
        if node.name.lower() in _VECTORS and _top_level_item(node):
            shown = exp.func("array_to_string", node.copy(), exp.Literal.string(" "))
            return shown if isinstance(node.parent, exp.Alias) else exp.alias_(shown, node.name)
    elif (
        isinstance(node, exp.Dot)
        and isinstance(node.this, exp.Identifier)
        and node.this.name.lower() in _SCHEMAS
        and isinstance(node.expression, exp.Func)
    ):
        return _function(node.expression, node) or _fixed(node.expression)
    elif isinstance(node, exp.Func) and not isinstance(node.parent, exp.Dot):
        replaced = _function(node, node)
        if replaced is not None:
            return replaced
    if isinstance(node, exp.Collate):
        return _fixed(node.this)
    if isinstance(node, exp.Operator):
        return _operator(node)
    if isinstance(node, exp.Cast):
        replaced = _reg_cast(node)
        if replaced is not None:
            return replaced
        node.set("to", _unqualified_type(node.to))
    return node


@functools.lru_cache(maxsize=CACHE_SIZE)
def rewrite(sql: str) -> str | None:
    """`sql` in a form DuckDB runs against the emulated catalog; None when it needs nothing of the kind.

    A statement sqlglot cannot read is left to DuckDB (None), which then words the error.
    """
    if _NEEDS.search(sql) is None or CATALOG in sql.lower():  # the latter: rewritten already
        return None
    try:
        statements = sqlglot.parse(sql, read="postgres")
        out = [s.transform(_transform).sql("duckdb") for s in statements if s is not None]
    except SqlglotError:
        return None
    return ";\n".join(out)


_CATALOG_NAMES = re.compile(r"\bpg_[a-z_]+|\binformation_schema\b|\bduckdb_[a-z_]+\s*\(", re.I)


def reads_catalog(sql: str) -> bool:
    """Whether a statement reads the catalog (never worth a join-order rewrite: the interceptor skips it)."""
    return _CATALOG_NAMES.search(sql) is not None
