"""Bulk loading shared by TPC-H and IMDB: DDL files, one data file per table, keys, indexes, ANALYZE.

The two engines want the keys at different times. PostgreSQL loads fastest into bare tables and
builds primary keys, foreign keys and indexes afterwards (one sort per index instead of per-row
maintenance and per-row foreign-key triggers). DuckDB cannot add a foreign key with ALTER TABLE,
so for DuckDB every key is folded into its CREATE TABLE and the tables are filled parents first.
"""

from __future__ import annotations

import re
import time
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.resources.abc import Traversable
from pathlib import Path

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from rlqopt.connectors.base import Connector, ConnectorError
from rlqopt.connectors.quoting import quote_ident

# A table as DDL names it: a bare word, or a quoted identifier (a generated user schema's "PostLinks").
_TABLE = r'(?P<table>\w+|"(?:[^"]|"")+")'
_KEY = re.compile(rf"^ALTER TABLE {_TABLE} ADD (?P<constraint>(PRIMARY|FOREIGN) KEY .+)$", re.IGNORECASE | re.DOTALL)
_CREATE = re.compile(rf"^CREATE TABLE {_TABLE} \((?P<body>.*)\)$", re.IGNORECASE | re.DOTALL)


def statements(path: Traversable) -> list[str]:
    """The statements of a DDL file: comments dropped, split on semicolons (our files hold no string literals)."""
    text = "\n".join(line.split("--", 1)[0] for line in path.read_text().splitlines())
    return [s.strip() for s in text.split(";") if s.strip()]


@dataclass(frozen=True)
class Schema:
    """A workload's DDL: bare tables (in load order, parents first), key constraints and secondary indexes."""

    creates: dict[str, str]
    keys: list[str]
    indexes: list[str]

    @classmethod
    def from_dir(cls, directory: Traversable) -> Schema:
        creates: dict[str, str] = {}
        for stmt in statements(directory / "schema.sql"):
            match = _CREATE.match(stmt)
            if match is None:
                raise ConnectorError(f"{directory / 'schema.sql'}: not a CREATE TABLE statement: {stmt[:60]!r}")
            creates[match["table"]] = stmt
        return cls(creates, statements(directory / "keys.sql"), statements(directory / "indexes.sql"))

    @property
    def tables(self) -> list[str]:
        return list(self.creates)

    def creates_with_keys(self) -> dict[str, str]:
        """CREATE TABLE statements with every key of keys.sql folded in as a table constraint.

        A key statement names its table as the CREATE statement writes it, which is not always the
        catalog name `creates` is keyed by (a quoted ``"PostLinks"`` is stored ``PostLinks``)."""
        written = {_CREATE.match(stmt)["table"]: table for table, stmt in self.creates.items()}  # type: ignore[index]
        extra: dict[str, list[str]] = {t: [] for t in self.creates}
        for stmt in self.keys:
            match = _KEY.match(stmt)
            if match is None or match["table"] not in written:
                raise ConnectorError(f"keys.sql: cannot fold into CREATE TABLE: {stmt[:80]!r}")
            extra[written[match["table"]]].append(match["constraint"])
        folded = {}
        for table, stmt in self.creates.items():
            create = _CREATE.match(stmt)
            parts = ",\n    ".join([create["body"].rstrip(), *extra[table]])  # type: ignore[index]
            folded[table] = f"CREATE TABLE {create['table']} ({parts}\n)"  # type: ignore[index]
        return folded


@dataclass(frozen=True)
class TableLoad:
    table: str
    rows: int
    seconds: float


@dataclass(frozen=True)
class LoadReport:
    engine: str
    tables: list[TableLoad]
    keys_indexes_seconds: float
    analyze_seconds: float

    @property
    def rows(self) -> dict[str, int]:
        return {t.table: t.rows for t in self.tables}

    @property
    def total_seconds(self) -> float:
        return sum(t.seconds for t in self.tables) + self.keys_indexes_seconds + self.analyze_seconds


def load(
    conn: Connector, schema: Schema, files: Mapping[str, Path], *, replace: bool = True, show_progress: bool = True
) -> LoadReport:
    """Create `schema`'s tables on `conn`, fill each from its Parquet file, then add keys, indexes and ANALYZE."""
    missing = [t for t in schema.tables if t not in files]
    if missing:
        raise ConnectorError(f"no data file for table(s) {', '.join(missing)}")
    existing = set(conn.tables())
    clash = [t for t in schema.tables if t in existing]
    if clash and not replace:
        raise ConnectorError(f"table(s) already exist: {', '.join(clash)} (pass replace=True to drop them)")
    for table in reversed(schema.tables):
        if table in existing:
            conn.execute(f"DROP TABLE {quote_ident(table)}")
    keys_first = conn.dialect == "duckdb"
    creates = schema.creates_with_keys() if keys_first else schema.creates
    loads: list[TableLoad] = []
    columns = [TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}")]
    with Progress(*columns, TimeElapsedColumn(), disable=not show_progress, transient=False) as progress:
        task = progress.add_task(f"loading into {conn.dialect}", total=len(schema.tables) + 2)
        for table in schema.tables:
            progress.update(task, description=f"{conn.dialect}: {table}")
            start = time.perf_counter()
            conn.execute(creates[table])
            rows = conn.load_parquet(table, files[table])
            loads.append(TableLoad(table, rows, time.perf_counter() - start))
            progress.advance(task)
        progress.update(task, description=f"{conn.dialect}: keys and indexes")
        start = time.perf_counter()
        for stmt in ([] if keys_first else schema.keys) + schema.indexes:
            conn.execute(stmt)
        keyed = time.perf_counter() - start
        progress.advance(task)
        progress.update(task, description=f"{conn.dialect}: ANALYZE")
        start = time.perf_counter()
        conn.execute("ANALYZE")
        progress.advance(task)
    return LoadReport(conn.dialect, loads, keyed, time.perf_counter() - start)
