"""Per-table facts from the engine (columns, row counts, NDVs, indexes), fetched once and cached.

The catalog lives as long as the estimator that owns it, so a long-running
proxy pays for `Connector.stats` once per table, not once per query. It does
not notice later data changes; build a new estimator after a bulk load.
"""

from __future__ import annotations

from typing import Protocol

from connectors import Connector, TableStats, UnknownTableError


class TableFacts(Protocol):
    """What estimators and cost models ask about base tables."""

    def columns(self, table: str) -> list[str] | None: ...

    def rows(self, table: str) -> int: ...

    def ndv(self, table: str, column: str) -> int: ...

    def indexed(self, table: str) -> frozenset[str]: ...


class Catalog:
    def __init__(self, connector: Connector) -> None:
        self.connector = connector
        self._columns: dict[str, list[str] | None] = {}
        self._stats: dict[str, TableStats] = {}

    def columns(self, table: str) -> list[str] | None:
        """Column names of `table`, or None when the engine has no such table."""
        if table not in self._columns:
            try:
                self._columns[table] = [name for name, _ in self.connector.columns(table)]
            except UnknownTableError:
                self._columns[table] = None
        return self._columns[table]

    def stats(self, table: str) -> TableStats:
        if table not in self._stats:
            self._stats[table] = self.connector.stats(table)
        return self._stats[table]

    def rows(self, table: str) -> int:
        return self.stats(table).rows

    def ndv(self, table: str, column: str) -> int:
        cols = self.stats(table).columns
        hit = cols.get(column) or next((c for name, c in cols.items() if name.lower() == column.lower()), None)
        return max(1, hit.ndv) if hit else max(1, self.rows(table))

    def indexed(self, table: str) -> frozenset[str]:
        return frozenset(c.lower() for c in self.stats(table).indexed_columns)
