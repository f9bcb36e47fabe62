"""DuckDB's errors as PostgreSQL reports them: the SQLSTATE a PostgreSQL client checks for the same mistake.

Drivers and applications branch on SQLSTATE (psycopg's exception classes, pgjdbc's
`getSQLState`, an ORM retrying on 57014), never on message text. DuckDB's exception
class names a family (a `CatalogException` may be a missing table or a missing
function), so the class picks a default and the message the exact code.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import duckdb

# Per exception class: (pattern in DuckDB's message, SQLSTATE) tried in order, then the class's default.
_BY_MESSAGE: dict[str, tuple[tuple[re.Pattern[str], str], ...]] = {
    "CatalogException": (
        (re.compile(r"\b(Scalar|Table|Aggregate|Macro|Pragma) Function with name .* does not exist", re.I), "42883"),
        (re.compile(r"\bSchema with name .* does not exist", re.I), "3F000"),
        (re.compile(r"\bColumn with name .* does not exist", re.I), "42703"),
        (re.compile(r"\bType with name .* does not exist", re.I), "42704"),
        (re.compile(r"\balready exists", re.I), "42P07"),
        (re.compile(r"\bunrecognized configuration parameter", re.I), "42704"),
    ),
    "BinderException": (
        (re.compile(r"\bReferenced column .* not found|\bcolumn .* (not found|does not exist)", re.I), "42703"),
        (re.compile(r"\bReferenced table .* not found", re.I), "42P01"),  # PostgreSQL: missing FROM-clause entry
        (re.compile(r"\bNo function matches the given name and argument types", re.I), "42883"),
        (re.compile(r"\bCould not choose a best candidate function", re.I), "42725"),
        (re.compile(r"\bmust appear in the GROUP BY clause", re.I), "42803"),
        (re.compile(r"\bambiguous", re.I), "42702"),
    ),
    "ConstraintException": (
        (re.compile(r"\bNOT NULL constraint", re.I), "23502"),
        (re.compile(r"\bforeign key", re.I), "23503"),
        (re.compile(r"\bCHECK constraint", re.I), "23514"),
    ),
    "InvalidInputException": ((re.compile(r"\bDivision by zero", re.I), "22012"),),
    "ConversionException": ((re.compile(r"\bout of range|overflow", re.I), "22003"),),
    "TransactionException": ((re.compile(r"\btransaction is aborted", re.I), "25P02"),),
}
_DEFAULT = {
    "ParserException": "42601",
    "CatalogException": "42P01",
    "BinderException": "42000",
    "ConstraintException": "23505",
    "ConversionException": "22P02",
    "InvalidInputException": "22023",
    "InterruptException": "57014",
    "TransactionException": "25000",
    "OutOfRangeException": "22003",
    "PermissionException": "42501",
    "NotImplementedException": "0A000",
    "OutOfMemoryException": "53200",
    "IOException": "58030",
}
# PostgreSQL's own wording where clients or people match on it.
_MESSAGE = {"22012": "division by zero"}


class SQLFailure(Exception):
    """An error to send the client as an ErrorResponse with this SQLSTATE; the session goes on."""

    def __init__(self, message: str, code: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class PgError:
    message: str
    code: str


def pg_error(exc: duckdb.Error) -> PgError:
    """The SQLSTATE and message a PostgreSQL client should see for `exc`; XX000 when nothing fits."""
    name, text = type(exc).__name__, str(exc).strip()
    for pattern, code in _BY_MESSAGE.get(name, ()):
        if pattern.search(text):
            return PgError(_MESSAGE.get(code, text), code)
    code = _DEFAULT.get(name, "XX000")
    return PgError(_MESSAGE.get(code, text), code)
