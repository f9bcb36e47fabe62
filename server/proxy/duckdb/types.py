"""DuckDB column types as PostgreSQL types: the OID, type modifier and size a client reads in RowDescription.

Pure, so the mapping can be checked type by type. A DuckDB type without a PostgreSQL
counterpart (STRUCT, MAP, ENUM, a nested list ...) is sent as `text`, in both formats,
because every client can read text.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

# OIDs from PostgreSQL's pg_type.dat.
BOOL, BYTEA, INT8, INT2, INT4, TEXT, OID, JSON = 16, 17, 20, 21, 23, 25, 26, 114
FLOAT4, FLOAT8, VARCHAR, DATE, TIME, TIMESTAMP, TIMESTAMPTZ, INTERVAL = 700, 701, 1043, 1082, 1083, 1114, 1184, 1186
TIMETZ, NUMERIC, UUID = 1266, 1700, 2950

# Each scalar type's array type (typarray in pg_type.dat).
ARRAY_OF = {
    BOOL: 1000, BYTEA: 1001, INT2: 1005, INT4: 1007, TEXT: 1009, INT8: 1016, FLOAT4: 1021, FLOAT8: 1022,
    VARCHAR: 1015, JSON: 199, OID: 1028, DATE: 1182, TIME: 1183, TIMESTAMP: 1115, TIMESTAMPTZ: 1185,
    INTERVAL: 1187, TIMETZ: 1270, NUMERIC: 1231, UUID: 2951,
}  # fmt: skip
ELEMENT_OF = {array: element for element, array in ARRAY_OF.items()}
# pg_type.typname of each scalar type (an array type's is `_` and its element's).
NAMES = {
    BOOL: "bool", BYTEA: "bytea", INT8: "int8", INT2: "int2", INT4: "int4", TEXT: "text", OID: "oid", JSON: "json",
    FLOAT4: "float4", FLOAT8: "float8", VARCHAR: "varchar", DATE: "date", TIME: "time", TIMESTAMP: "timestamp",
    TIMESTAMPTZ: "timestamptz", INTERVAL: "interval", TIMETZ: "timetz", NUMERIC: "numeric", UUID: "uuid",
}  # fmt: skip

_BY_NAME = {
    "BOOLEAN": BOOL,
    "TINYINT": INT2,
    "SMALLINT": INT2,
    "UTINYINT": INT2,
    "INTEGER": INT4,
    "USMALLINT": INT4,
    "BIGINT": INT8,
    "UINTEGER": INT8,
    "UBIGINT": NUMERIC,
    "HUGEINT": NUMERIC,
    "UHUGEINT": NUMERIC,
    "BIGNUM": NUMERIC,
    "VARINT": NUMERIC,
    "FLOAT": FLOAT4,
    "DOUBLE": FLOAT8,
    "VARCHAR": TEXT,
    "BLOB": BYTEA,
    "DATE": DATE,
    "TIME": TIME,
    "TIME WITH TIME ZONE": TIMETZ,
    "TIMESTAMP": TIMESTAMP,
    "TIMESTAMP_NS": TIMESTAMP,
    "TIMESTAMP_MS": TIMESTAMP,
    "TIMESTAMP_S": TIMESTAMP,
    "TIMESTAMP WITH TIME ZONE": TIMESTAMPTZ,
    "INTERVAL": INTERVAL,
    "UUID": UUID,
    "JSON": JSON,
}
# PostgreSQL's typmod for timestamp(p): DuckDB's coarser timestamps are timestamp(3) and timestamp(0).
_TIMESTAMP_PRECISION = {"TIMESTAMP_MS": 3, "TIMESTAMP_S": 0}
_SIZES = {
    BOOL: 1, INT2: 2, INT4: 4, INT8: 8, OID: 4, FLOAT4: 4, FLOAT8: 8, DATE: 4, TIME: 8, TIMETZ: 12,
    TIMESTAMP: 8, TIMESTAMPTZ: 8, INTERVAL: 16, UUID: 16,
}  # fmt: skip
_DECIMAL = re.compile(r"DECIMAL\((\d+),\s*(\d+)\)")
_LIST = re.compile(r"(.+)\[\d*\]")  # LIST (`INTEGER[]`) and fixed-size ARRAY (`INTEGER[3]`)
_VARHDRSZ = 4


@dataclass(frozen=True)
class PgType:
    """What RowDescription says of a column: `element` is the element's OID for an array type, else 0."""

    oid: int
    typmod: int = -1
    element: int = 0

    @property
    def size(self) -> int:
        return _SIZES.get(self.oid, -1)


TEXT_TYPE = PgType(TEXT)


def pg_type(duck_type: object) -> PgType:
    """The PostgreSQL type a DuckDB type (a `DuckDBPyType` or its name, as DESCRIBE prints it) is sent as."""
    name = str(duck_type).strip().upper()
    listed = _LIST.fullmatch(name)
    if listed is not None:
        element = pg_type(listed.group(1))
        if element.element or element.oid not in ARRAY_OF:  # a nested list is not a PostgreSQL array here
            return TEXT_TYPE
        return PgType(ARRAY_OF[element.oid], element.typmod, element.oid)  # an array's typmod is its element's
    decimal = _DECIMAL.fullmatch(name)
    if decimal is not None:
        return PgType(NUMERIC, ((int(decimal.group(1)) << 16) | int(decimal.group(2))) + _VARHDRSZ)
    if name in _TIMESTAMP_PRECISION:
        return PgType(TIMESTAMP, _TIMESTAMP_PRECISION[name])
    return PgType(_BY_NAME.get(name, TEXT))


def type_oid(duck_type: object) -> int:
    return pg_type(duck_type).oid
