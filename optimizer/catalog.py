"""Per-table facts from the engine (names, columns, row counts, NDVs, indexes), cached and kept current.

The catalog lives as long as the estimator that owns it, so a long-running proxy pays for
`Connector.stats` once per table, not once per query. It notices a table changing: at most every
`refresh_s` seconds per table it compares the table's `Connector.table_version` (one catalog query,
never a scan) with the one its statistics were read at, and reads them again when they differ.
`warm` reads every table's statistics in the background, so a proxy's first query on a new
connection does not wait for them.

Names are bound the way the engine binds them (`connectors.identifiers`): `columns(name)` takes a
table's name as a quoted identifier would spell it and answers with the names the engine stores, and
every other method takes those stored names.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

from rlqopt.connectors import Connector, TableStats, UnknownTableError, get_settings
from rlqopt.connectors.base import Dialect

log = logging.getLogger("rlqopt.optimizer")

ColumnsOf = Callable[[str], Sequence[str] | None]
"""Column names of a base table, or None when the table is unknown.

The extractor calls it with a table's name folded as `connectors.identifiers.fold` folds it. A
`TableColumns` (what `Catalog.columns` is) also tells it the engine's dialect and stored table
names; any other callable is taken to store names exactly as folded (PostgreSQL's rules).
"""


class TableFacts(Protocol):
    """What estimators and cost models ask about base tables."""

    @property
    def columns(self) -> ColumnsOf: ...

    def rows(self, table: str) -> int: ...

    def ndv(self, table: str, column: str) -> int: ...

    def indexed(self, table: str) -> frozenset[str]: ...


class TableColumns:
    """`Catalog.columns`: a table's stored column names, from its name as a quoted identifier spells it.

    An object rather than a method because callers hand `catalog.columns` itself to the extractor
    (`find_blocks(statement, catalog.columns)`), and the engine's naming rules must travel with it:
    `dialect` for binding column and alias names, `stored` for the table's stored name. A name the
    engine does not know is asked about again after `refresh_s`, so a table created later is found.
    """

    def __init__(self, connector: Connector, refresh_s: float) -> None:
        self.connector = connector
        self.dialect: Dialect = connector.dialect
        self.refresh_s = refresh_s
        self._stored: dict[str, tuple[str | None, float]] = {}  # name -> (stored name or None, when asked)
        self._columns: dict[str, list[str]] = {}  # stored name -> its columns

    def stored(self, table: str) -> str | None:
        """The stored name of the table `table` binds to, or None when the engine has none."""
        hit = self._stored.get(table)
        now = time.monotonic()
        if hit is None or (hit[0] is None and now - hit[1] >= self.refresh_s):
            hit = self._stored[table] = (self.connector.table_name(table), now)
        return hit[0]

    def __call__(self, table: str) -> list[str] | None:
        stored = self.stored(table)
        if stored is None:
            return None
        if stored not in self._columns:
            try:
                self._columns[stored] = [name for name, _ in self.connector.columns(stored)]
            except UnknownTableError:  # dropped since its name was looked up
                self.forget(stored)
                return None
        return self._columns[stored]

    def forget(self, stored: str) -> None:
        """Look the table's name and columns up again on next use (the catalog saw it change)."""
        self._columns.pop(stored, None)
        for name, (hit, _) in list(self._stored.items()):
            if hit == stored:
                self._stored.pop(name, None)


@dataclass
class _Entry:
    stats: TableStats
    checked: float  # when its version was last compared with the table's


class Catalog:
    """Statistics per stored table name; `exact` counts them with full scans (`Connector.exact_stats`).

    The exact catalog is for harnesses whose numbers must not move (`TextbookEstimator`); serving
    uses the default, which reads the engine's own statistics and never scans a table. Unless told
    otherwise the exact catalog never refreshes: a harness's data does not change under it, and each
    refresh would be a full scan (an autoanalyze alone changes a PostgreSQL table's version).
    """

    def __init__(self, connector: Connector, *, exact: bool = False, refresh_s: float | None = None) -> None:
        self.connector = connector
        self.exact = exact
        if refresh_s is None:
            refresh_s = math.inf if exact else get_settings().stats_refresh_s
        self.refresh_s = refresh_s
        self.columns = TableColumns(connector, self.refresh_s)
        self._entries: dict[str, _Entry] = {}
        self._locks: dict[str, threading.Lock] = {}
        self._locks_guard = threading.Lock()

    def _lock(self, stored: str) -> threading.Lock:
        with self._locks_guard:
            return self._locks.setdefault(stored, threading.Lock())

    def stats(self, table: str) -> TableStats:
        stored = self.columns.stored(table)
        if stored is None:
            raise UnknownTableError(table)
        entry = self._entries.get(stored)
        if entry is not None and time.monotonic() - entry.checked < self.refresh_s:
            return entry.stats
        with self._lock(stored):  # one reader per table: a planning thread and `warm` never both fetch it
            entry = self._entries.get(stored)
            if entry is not None and time.monotonic() - entry.checked < self.refresh_s:
                return entry.stats
            if entry is not None and self.connector.table_version(stored) == entry.stats.version:
                entry.checked = time.monotonic()
                return entry.stats
            if entry is not None:
                self.columns.forget(stored)
            stats = self.connector.exact_stats(stored) if self.exact else self.connector.stats(stored)
            self._entries[stored] = _Entry(stats, time.monotonic())
            return stats

    def rows(self, table: str) -> int:
        return self.stats(table).rows

    def ndv(self, table: str, column: str) -> int:
        """NDV of a stored column; the table's row count when the engine keeps none for it."""
        stats = self.stats(table)
        hit = stats.columns.get(column)
        return max(1, hit.ndv) if hit else max(1, stats.rows)

    def indexed(self, table: str) -> frozenset[str]:
        return self.stats(table).indexed_columns

    def warm(self, tables: Iterable[str] | None = None) -> threading.Thread:
        """Read the columns and statistics of `tables` (default: every table) in a background thread.

        A table that fails is logged and skipped; the thread is returned for callers that wait on it.
        """

        def run() -> None:
            try:
                names = list(self.connector.tables() if tables is None else tables)
            except Exception as exc:  # a background thread has no caller to raise to
                log.warning("statistics warm-up found no tables: %s", exc)
                return
            for table in names:
                try:
                    self.columns(table)
                    self.stats(table)
                except Exception as exc:  # a background thread has no caller to raise to
                    log.warning("statistics warm-up skipped %s: %s", table, exc)

        thread = threading.Thread(target=run, name="rlqopt-catalog-warm", daemon=True)
        thread.start()
        return thread
