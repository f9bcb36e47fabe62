"""Table and column names from requests, checked against the engine's catalog before any SQL is built.

A name is accepted only if the catalog lists it exactly; the caller then quotes it. An injection
attempt such as ``name"; DROP TABLE x; --`` is therefore rejected as an unknown column, never sent.
"""

from __future__ import annotations

from collections.abc import Sequence

from rlqopt.connectors.base import Connector, UnknownTableError
from rlqopt.server.api.problems import Problem


def require_table(connector: Connector, table: str, *, field: str) -> list[str]:
    """Return the table's column names, or a 422 naming `field` if the catalog has no such table."""
    if table not in connector.tables():
        raise Problem(422, "Unknown table", f"table {table!r} does not exist", field=field)
    try:
        return [name for name, _ in connector.columns(table)]
    except UnknownTableError:
        raise Problem(422, "Unknown table", f"table {table!r} does not exist", field=field) from None


def require_absent(connector: Connector, table: str, *, field: str) -> None:
    if table in connector.tables():
        raise Problem(409, "Table exists", f"table {table!r} already exists; choose another name", field=field)


def require_columns(known: Sequence[str], columns: Sequence[tuple[str, str]]) -> None:
    """`columns` are (name, field path) pairs; the first unknown one is reported by its field."""
    allowed = set(known)
    for name, field in columns:
        if name not in allowed:
            raise Problem(422, "Unknown column", f"column {name!r} does not exist in the table", field=field)
