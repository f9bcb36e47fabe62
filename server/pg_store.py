"""A pooled connection to rlqopt's own PostgreSQL tables (schema ``rlqopt``), shared by the stores built on it.

The job store and the workload store keep their state in the same database; each statement is one
autocommit round trip returning dict rows, so a store method reads as the one SQL statement it runs.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, cast

import psycopg
from psycopg.rows import dict_row
from psycopg_pool import ConnectionPool, PoolTimeout

from rlqopt.connectors.base import ConfigError


class PgStore:
    def __init__(self, dsn: str, *, what: str, max_size: int = 4, connect_timeout_s: float = 5.0) -> None:
        self.dsn = dsn
        try:
            psycopg.connect(dsn, connect_timeout=max(1, int(connect_timeout_s))).close()
        except psycopg.Error as exc:
            raise ConfigError(f"cannot connect to the {what} database {dsn!r}: {str(exc).strip()}") from None
        self._pool = ConnectionPool(
            dsn, min_size=1, max_size=max_size, kwargs={"autocommit": True, "row_factory": dict_row}, open=False
        )
        try:
            self._pool.open(wait=True, timeout=connect_timeout_s)
        except PoolTimeout as exc:
            raise ConfigError(f"cannot open a pool to the {what} database {dsn!r}: {exc}") from None

    def close(self) -> None:
        self._pool.close()

    def _rows(self, query: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        with self._pool.connection() as conn:
            cur = conn.execute(query.encode(), params)
            return cast(list[dict[str, Any]], cur.fetchall()) if cur.description is not None else []

    @contextmanager
    def _transaction(self) -> Iterator[psycopg.Cursor[dict[str, Any]]]:
        """One cursor in one transaction, for changes that must land together or not at all."""
        with self._pool.connection() as conn, conn.transaction(), conn.cursor() as cur:
            yield cast(psycopg.Cursor[dict[str, Any]], cur)
