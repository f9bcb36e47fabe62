"""The I/O layer: one `Connector` protocol, implemented for PostgreSQL and DuckDB.

Everything above this package (optimizer, cleaning, server) talks to an engine
only through `Connector`, so the rest of rlqopt is engine-agnostic.
"""

from rlqopt.connectors.base import (
    ColumnStats,
    ConfigError,
    Connector,
    ConnectorError,
    ExplainResult,
    QueryError,
    QueryResult,
    QueryTimeout,
    TableStats,
    TimedRun,
    UnknownTableError,
)
from rlqopt.connectors.factory import connect
from rlqopt.connectors.quoting import quote_ident, quote_literal, quote_qualified
from rlqopt.connectors.settings import Settings, get_settings

__all__ = [
    "ColumnStats",
    "ConfigError",
    "Connector",
    "ConnectorError",
    "ExplainResult",
    "QueryError",
    "QueryResult",
    "QueryTimeout",
    "Settings",
    "TableStats",
    "TimedRun",
    "UnknownTableError",
    "connect",
    "get_settings",
    "quote_ident",
    "quote_literal",
    "quote_qualified",
]
