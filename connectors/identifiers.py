"""How each engine binds a name as written to a name it stores: the one place rlqopt spells the rules.

PostgreSQL folds the ASCII letters of an unquoted identifier to lower case and then compares exactly:
a table created as ``userBadges`` is stored as ``userbadges``, ``FROM UserBadges`` finds it, and only
``"UserBadges"`` finds a table created quoted as ``"UserBadges"``. DuckDB stores a name in the case it
was created with and compares ASCII letters without regard to case, quoted or not. Neither folds
non-ASCII letters (PostgreSQL in a UTF-8 database, DuckDB always), so neither does `fold`.

Folding an unquoted name to lower case is right on both engines (on DuckDB it changes nothing the
comparison sees), so a written name becomes one engine-independent string, the name a quoted identifier
would spell; only the comparison with stored names differs, and `Names` does that per engine.
"""

from __future__ import annotations

import string
from collections.abc import Iterable

from rlqopt.connectors.base import Dialect

_ASCII_LOWER = str.maketrans(string.ascii_uppercase, string.ascii_lowercase)


def fold(text: str, *, quoted: bool) -> str:
    """The name an identifier stands for, spelled as a quoted identifier would spell it."""
    return text if quoted else text.translate(_ASCII_LOWER)


def name_key(dialect: Dialect, name: str) -> str:
    """What `dialect` compares when it matches a name against the names it stores."""
    return name.translate(_ASCII_LOWER) if dialect == "duckdb" else name


class Names:
    """The stored names of one namespace (a schema's tables, a relation's columns), looked up as the engine binds.

    A lookup that two stored names answer equally (``"userId"`` and ``"userid"`` on DuckDB, or the output
    names of a derived table that repeats a column) finds nothing: the engine would reject it as ambiguous.
    """

    def __init__(self, dialect: Dialect, stored: Iterable[str]) -> None:
        self.dialect = dialect
        self._by_key: dict[str, list[str]] = {}
        for name in stored:
            self._by_key.setdefault(name_key(dialect, name), []).append(name)

    def find(self, text: str, *, quoted: bool = True) -> str | None:
        """The stored name an identifier binds to; a stored name given quoted finds itself."""
        hits = self._by_key.get(name_key(self.dialect, fold(text, quoted=quoted)), [])
        return hits[0] if len(hits) == 1 else None
