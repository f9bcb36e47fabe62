"""The workload store: workloads and their queries, the proxy's captured executions, the guard's arm statistics.

All of it lives in rlqopt's own PostgreSQL tables (sql/migrations/0002_workloads.sql), beside the jobs, so a
workload imported on one machine can be trained on by a worker on another, and the guard's choices survive a
restart of the proxy.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime

from psycopg.types.json import Jsonb

from rlqopt.server.pg_store import PgStore
from rlqopt.server.workloads.importing import ImportedQuery


class WorkloadExistsError(Exception):
    """An import names a workload that exists already (pass replace to overwrite it)."""


@dataclass(frozen=True)
class WorkloadRecord:
    name: str
    source: str  # "import" | "capture"
    dialect: str
    database: str
    schema_fingerprint: str
    created_at: datetime
    updated_at: datetime
    queries: int
    templates: int


@dataclass(frozen=True)
class StoredQuery:
    name: str
    position: int
    sql: str
    template: str


@dataclass(frozen=True)
class Execution:
    """One measured execution, as the proxy captured it."""

    database: str
    template: str
    sql: str
    params: list[str | None] | None
    arm: str
    latency_s: float | None  # None when it did not finish (timed out or failed)
    rows: int | None
    timed_out: bool = False


@dataclass(frozen=True)
class ArmRow:
    """The guard's running statistics of one arm of one template (log-latency sums, so merges are additions)."""

    database: str
    template: str
    arm: str
    runs: int
    log_sum: float
    log_sq_sum: float
    timeouts: int
    banned: bool


_WORKLOAD_SELECT = (
    "SELECT w.name, w.source, w.dialect, w.database, w.schema_fingerprint, w.created_at, w.updated_at, "
    "count(q.name) AS queries, count(DISTINCT q.template) AS templates "
    "FROM rlqopt.workloads w LEFT JOIN rlqopt.workload_queries q ON q.workload = w.name"
)


class WorkloadStore(PgStore):
    def __init__(self, dsn: str, *, max_size: int = 2, connect_timeout_s: float = 5.0) -> None:
        super().__init__(dsn, what="workload", max_size=max_size, connect_timeout_s=connect_timeout_s)

    # -- workloads --------------------------------------------------------------

    def import_workload(
        self,
        name: str,
        queries: Sequence[ImportedQuery],
        *,
        dialect: str,
        database: str,
        schema_fingerprint: str,
        replace: bool = False,
    ) -> WorkloadRecord:
        """Store an imported workload in one transaction: all of its queries land, or none do."""
        with self._transaction() as cur:
            if replace:
                cur.execute(b"DELETE FROM rlqopt.workloads WHERE name = %s", [name])
            cur.execute(
                b"INSERT INTO rlqopt.workloads (name, source, dialect, database, schema_fingerprint) "
                b"VALUES (%s, 'import', %s, %s, %s) ON CONFLICT (name) DO NOTHING RETURNING name",
                [name, dialect, database, schema_fingerprint],
            )
            if cur.fetchone() is None:
                raise WorkloadExistsError(f"workload {name!r} exists already (pass --replace to overwrite it)")
            cur.executemany(
                b"INSERT INTO rlqopt.workload_queries (workload, name, position, sql, template) "
                b"VALUES (%s, %s, %s, %s, %s)",
                [(name, q.name, k, q.sql, q.template) for k, q in enumerate(queries)],
            )
        record = self.get(name)
        assert record is not None
        return record

    def add_captured(
        self, name: str, queries: Iterable[ImportedQuery], *, dialect: str, database: str, schema_fingerprint: str,
        max_queries: int,
    ) -> int:  # fmt: skip
        """Add captured statements to workload `name` (created on first use), up to `max_queries` in all.

        A statement already in the workload (same text) is not added twice. Returns how many were added.
        """
        with self._transaction() as cur:
            cur.execute(
                b"INSERT INTO rlqopt.workloads (name, source, dialect, database, schema_fingerprint) "
                b"VALUES (%s, 'capture', %s, %s, %s) "
                b"ON CONFLICT (name) DO UPDATE SET updated_at = now(), "
                b"schema_fingerprint = EXCLUDED.schema_fingerprint",
                [name, dialect, database, schema_fingerprint],
            )
            cur.execute(b"SELECT count(*) AS n FROM rlqopt.workload_queries WHERE workload = %s", [name])
            row = cur.fetchone()
            have = int(row["n"]) if row else 0
            added = 0
            for query in queries:
                if have + added >= max_queries:
                    break
                cur.execute(
                    b"INSERT INTO rlqopt.workload_queries (workload, name, position, sql, template) "
                    b"SELECT %s, %s, %s, %s, %s WHERE NOT EXISTS "
                    b"(SELECT 1 FROM rlqopt.workload_queries WHERE workload = %s AND sql = %s) "
                    b"ON CONFLICT DO NOTHING RETURNING name",
                    [name, f"c{have + added + 1:06d}", have + added, query.sql, query.template, name, query.sql],
                )
                added += cur.fetchone() is not None
        return added

    def get(self, name: str) -> WorkloadRecord | None:
        rows = self._rows(_WORKLOAD_SELECT + " WHERE w.name = %s GROUP BY w.name", [name])
        return WorkloadRecord(**rows[0]) if rows else None

    def list_workloads(self) -> list[WorkloadRecord]:
        return [WorkloadRecord(**r) for r in self._rows(_WORKLOAD_SELECT + " GROUP BY w.name ORDER BY w.name")]

    def queries(self, name: str) -> list[StoredQuery]:
        rows = self._rows(
            "SELECT name, position, sql, template FROM rlqopt.workload_queries WHERE workload = %s ORDER BY position",
            [name],
        )
        return [StoredQuery(**r) for r in rows]

    def delete(self, name: str) -> bool:
        return bool(self._rows("DELETE FROM rlqopt.workloads WHERE name = %s RETURNING name", [name]))

    # -- captured executions ------------------------------------------------------

    def record_executions(self, executions: Sequence[Execution], *, keep_per_template: int) -> None:
        """Append `executions`, then keep only the newest `keep_per_template` of each template they touched."""
        if not executions:
            return
        with self._transaction() as cur:
            cur.executemany(
                b"INSERT INTO rlqopt.captured_executions "
                b"(database, template, sql, params, arm, latency_s, rows, timed_out) "
                b"VALUES (%s, %s, %s, %s, %s, %s, %s, %s)",
                [
                    (e.database, e.template, e.sql, Jsonb(e.params) if e.params is not None else None, e.arm,
                     e.latency_s, e.rows, e.timed_out)
                    for e in executions
                ],
            )  # fmt: skip
            touched = sorted({(e.database, e.template) for e in executions})
            cur.execute(
                b"DELETE FROM rlqopt.captured_executions c USING ("
                b"  SELECT id, row_number() OVER (PARTITION BY database, template ORDER BY id DESC) AS k "
                b"  FROM rlqopt.captured_executions "
                b"  WHERE (database, template) IN (SELECT * FROM unnest(%s::text[], %s::text[]))"
                b") old WHERE c.id = old.id AND old.k > %s",
                [[d for d, _ in touched], [t for _, t in touched], keep_per_template],
            )

    def executions(self, database: str | None = None, template: str | None = None) -> list[Execution]:
        rows = self._rows(
            "SELECT database, template, sql, params, arm, latency_s, rows, timed_out FROM rlqopt.captured_executions "
            "WHERE (%s::text IS NULL OR database = %s) AND (%s::text IS NULL OR template = %s) ORDER BY id",
            [database, database, template, template],
        )
        return [Execution(**r) for r in rows]

    # -- the guard's state --------------------------------------------------------

    def load_arms(self, database: str | None = None) -> list[ArmRow]:
        rows = self._rows(
            "SELECT database, template, arm, runs, log_sum, log_sq_sum, timeouts, banned FROM rlqopt.guard_arms "
            "WHERE %s::text IS NULL OR database = %s ORDER BY database, template, arm",
            [database, database],
        )
        return [ArmRow(**r) for r in rows]

    def save_arms(self, arms: Sequence[ArmRow]) -> None:
        """Write the arms' current totals (the guard keeps the totals, so the last write wins)."""
        if not arms:
            return
        with self._transaction() as cur:
            cur.executemany(
                b"INSERT INTO rlqopt.guard_arms (database, template, arm, runs, log_sum, log_sq_sum, timeouts, banned) "
                b"VALUES (%s, %s, %s, %s, %s, %s, %s, %s) ON CONFLICT (database, template, arm) DO UPDATE SET "
                b"runs = EXCLUDED.runs, log_sum = EXCLUDED.log_sum, log_sq_sum = EXCLUDED.log_sq_sum, "
                b"timeouts = EXCLUDED.timeouts, banned = EXCLUDED.banned, updated_at = now()",
                [(a.database, a.template, a.arm, a.runs, a.log_sum, a.log_sq_sum, a.timeouts, a.banned) for a in arms],
            )

    def forget_arms(self, database: str | None = None) -> int:
        """Drop the guard's statistics (of one database, or all): after a schema or data change, say."""
        return len(
            self._rows(
                "DELETE FROM rlqopt.guard_arms WHERE %s::text IS NULL OR database = %s RETURNING 1",
                [database, database],
            )
        )

