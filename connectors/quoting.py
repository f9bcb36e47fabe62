"""Quoting for identifiers and literals, shared by both engines.

PostgreSQL and DuckDB agree on the standard rules: identifiers in double
quotes with embedded quotes doubled, string literals in single quotes likewise.
Prefer bound parameters for values; these exist for the places SQL syntax does
not accept a parameter (table names, DDL, COPY targets, generated programs).
"""

from __future__ import annotations

import math
from datetime import date, datetime
from decimal import Decimal
from typing import Any

from rlqopt.connectors.base import ConnectorError


def quote_ident(name: str) -> str:
    if not isinstance(name, str) or name == "":
        raise ConnectorError(f"identifier must be a non-empty string, got {name!r}")
    if "\x00" in name:
        raise ConnectorError("identifier contains a NUL byte")
    return '"' + name.replace('"', '""') + '"'


def quote_qualified(name: str) -> str:
    """Quote a possibly schema-qualified name (``schema.table``) part by part."""
    return ".".join(quote_ident(part) for part in name.split("."))


def quote_literal(value: Any) -> str:
    if value is None:
        return "NULL"
    if isinstance(value, bool):
        return "TRUE" if value else "FALSE"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConnectorError(f"non-finite float literal {value!r}")
        return repr(value)
    if isinstance(value, Decimal):
        return str(value)
    if isinstance(value, datetime):
        return f"TIMESTAMP '{value.isoformat(sep=' ')}'"
    if isinstance(value, date):
        return f"DATE '{value.isoformat()}'"
    if isinstance(value, str):
        if "\x00" in value:
            raise ConnectorError("string literal contains a NUL byte")
        return "'" + value.replace("'", "''") + "'"
    raise ConnectorError(f"cannot quote a literal of type {type(value).__name__}")
