"""PostgreSQL through psycopg 3 and a psycopg_pool connection pool.

Pooled connections are in autocommit mode; every call runs in a transaction of
its own that sets ``statement_timeout`` (and, for forced join orders, the
collapse limits) with ``SET LOCAL``, so nothing leaks into the next user of the
pooled session and no statement outlives its limit on the server.

Statistics come from the catalog the planner itself uses: the planner's row
estimate (``pg_class.reltuples`` per page, scaled to the table's current size),
``pg_stats`` for NDVs and null fractions. A table that was never analysed is
analysed once (ANALYZE reads a bounded sample, 300 x ``default_statistics_target``
rows), because pg_stats is empty until then and the planner's own estimates,
which the optimizer also asks for, are guesses without it.
"""

from __future__ import annotations

import io
import logging
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, ClassVar

import pandas as pd
import psycopg
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from psycopg import sql
from psycopg.conninfo import conninfo_to_dict
from psycopg_pool import ConnectionPool, PoolTimeout

from rlqopt.connectors.base import (
    ColumnStats,
    ConfigError,
    Dialect,
    ExplainResult,
    Params,
    QueryError,
    QueryResult,
    QueryTimeout,
    TableStats,
    TableVersion,
    TimedRun,
    UnknownTableError,
)
from rlqopt.connectors.plan_tree import postgres_join_tree
from rlqopt.connectors.quoting import quote_qualified
from rlqopt.connectors.settings import get_settings

log = logging.getLogger("rlqopt.connectors")

# Types without a btree equality operator: NDV is counted over their text form.
_NO_EQUALITY = {"json", "xml", "point", "polygon", "box", "line", "lseg", "path", "circle"}

_PANDAS_TO_PG = {"i": "bigint", "u": "bigint", "f": "double precision", "b": "boolean", "M": "timestamp"}

# Relation kinds ANALYZE accepts: tables, materialised views, partitioned tables.
_ANALYZABLE = {"r", "m", "p"}

# The relation's oid, kind and never-analysed flag, then what its statistics depend on (its TableVersion):
# reltuples and relpages as of the last ANALYZE or VACUUM, its current size, and when it was last analysed.
_STATE_SQL = (
    "SELECT c.oid, c.relkind, c.reltuples < 0, c.reltuples, c.relpages, c.relnatts, pg_relation_size(c.oid), "
    "s.last_analyze, s.last_autoanalyze "
    "FROM pg_class c LEFT JOIN pg_stat_all_tables s ON s.relid = c.oid WHERE c.oid = to_regclass(%s)"
)


def _ident(name: str) -> sql.Identifier:
    return sql.Identifier(*name.split("."))


def _ndv(n_distinct: float, null_frac: float, rows: int) -> int:
    """pg_stats' n_distinct as a count: a negative value is minus a fraction of the rows (it grows with them)."""
    if null_frac >= 1:
        return 0
    return round(-n_distinct * rows) if n_distinct < 0 else round(n_distinct)


def _check_dsn(dsn: str) -> None:
    try:
        conninfo_to_dict(dsn)
    except psycopg.ProgrammingError as exc:
        raise ConfigError(f"malformed PostgreSQL DSN {dsn!r}: {exc}") from None


class PostgresConnector:
    dialect: Dialect = "postgres"

    def __init__(
        self,
        dsn: str,
        *,
        max_size: int = 8,
        connect_timeout_s: float = 5.0,
        statement_timeout_s: float | None = None,
    ) -> None:
        _check_dsn(dsn)
        self.dsn = dsn
        self.statement_timeout_s = (
            get_settings().statement_timeout_s if statement_timeout_s is None else statement_timeout_s
        )
        try:
            # A direct probe gives the server's own reason (auth, missing database) instead
            # of the pool's generic timeout.
            psycopg.connect(dsn, connect_timeout=max(1, int(connect_timeout_s))).close()
        except psycopg.Error as exc:
            raise ConfigError(f"cannot connect to PostgreSQL at {dsn!r}: {str(exc).strip()}") from None
        self._pool = ConnectionPool(dsn, min_size=1, max_size=max_size, kwargs={"autocommit": True}, open=False)
        try:
            self._pool.open(wait=True, timeout=connect_timeout_s)
        except PoolTimeout as exc:
            raise ConfigError(f"cannot open a connection pool to {dsn!r}: {exc}") from None

    # -- plumbing ---------------------------------------------------------

    @contextmanager
    def _cursor(
        self, *, settings: dict[str, str] | None = None, timeout_s: float | None = None
    ) -> Iterator[psycopg.Cursor[Any]]:
        """A cursor in its own transaction, with the statement timeout and `settings` applied by SET LOCAL.

        A statement the server cancels for running past the timeout raises `QueryTimeout`; the
        transaction rolls back and the pooled connection goes back usable. PostgreSQL reports a
        timeout and a cancel request (pg_cancel_backend) alike, in the server's language, so a cancel
        that arrives before the limit has passed is told apart by the clock and stays a `QueryError`.
        """
        limit = self.statement_timeout_s if timeout_s is None else timeout_s
        limit_ms = max(1, int(limit * 1000))  # what the server gets: whole milliseconds
        wanted = {"statement_timeout": str(limit_ms), **(settings or {})}
        # A cancel by the timer comes no sooner than its whole milliseconds (less the clocks' disagreement).
        fired_by_timer = limit_ms / 1000 - 0.002
        assignments = sql.SQL(", ").join(
            sql.SQL("set_config({}, {}, true)").format(sql.Literal(name), sql.Literal(value))
            for name, value in wanted.items()
        )
        start = time.monotonic()
        try:
            with self._pool.connection() as conn, conn.transaction(), conn.cursor() as cur:
                cur.execute(sql.SQL("SELECT {}").format(assignments))  # one round trip for every setting
                start = time.monotonic()
                try:
                    yield cur
                except QueryError as exc:
                    timed_out = time.monotonic() - start >= fired_by_timer
                    if isinstance(exc.__cause__, psycopg.errors.QueryCanceled) and timed_out:
                        raise QueryTimeout(limit, exc.sql) from None
                    raise
        except psycopg.errors.QueryCanceled as exc:
            # The timer fired as the statement finished; the server acted on it at the next check, the COMMIT.
            if time.monotonic() - start >= fired_by_timer:
                raise QueryTimeout(limit, "COMMIT") from None
            raise QueryError(str(exc).strip(), "COMMIT") from exc

    def _run(self, cur: psycopg.Cursor[Any], query: str | sql.Composable, params: Params = None) -> None:
        try:
            cur.execute(query if isinstance(query, sql.Composable) else query.encode(), params)  # type: ignore[arg-type]
        except psycopg.Error as exc:
            text = query if isinstance(query, str) else query.as_string(cur)
            raise QueryError(str(exc).strip(), text) from exc

    @staticmethod
    def _result(cur: psycopg.Cursor[Any]) -> QueryResult:
        if cur.description is None:
            return QueryResult([], [])
        return QueryResult([d.name for d in cur.description], [tuple(r) for r in cur.fetchall()])

    # -- statements -------------------------------------------------------

    def execute(self, sql_text: str, params: Params = None) -> None:
        with self._cursor() as cur:
            self._run(cur, sql_text, params)

    def execute_atomic(self, statements: Sequence[str]) -> None:
        with self._cursor() as cur:
            for statement in statements:
                self._run(cur, statement)

    def fetch(self, sql_text: str, params: Params = None) -> QueryResult:
        with self._cursor() as cur:
            self._run(cur, sql_text, params)
            return self._result(cur)

    def fetch_df(self, sql_text: str, params: Params = None) -> pd.DataFrame:
        result = self.fetch(sql_text, params)
        return pd.DataFrame(result.rows, columns=result.columns)

    def run_timed(self, sql_text: str, timeout_s: float, *, settings: Mapping[str, str] | None = None) -> TimedRun:
        """Wall time of running `sql_text` and fetching every row, under per-statement planner `settings`."""
        with self._cursor(settings=dict(settings or {}), timeout_s=timeout_s) as cur:
            start = time.perf_counter()
            self._run(cur, sql_text)
            rows = len(cur.fetchall()) if cur.description is not None else 0
            return TimedRun(time.perf_counter() - start, rows)

    _FORCED: ClassVar[dict[str, str]] = {"join_collapse_limit": "1", "from_collapse_limit": "1"}

    def run_with_join_order(self, sql_text: str, timeout_s: float | None = None) -> QueryResult:
        with self._cursor(settings=self._FORCED, timeout_s=timeout_s) as cur:
            self._run(cur, sql_text)
            return self._result(cur)

    def _explain(self, sql_text: str, settings: dict[str, str] | None) -> ExplainResult:
        with self._cursor(settings=settings) as cur:
            self._run(cur, "EXPLAIN (FORMAT JSON) " + sql_text)
            raw = cur.fetchone()[0]  # type: ignore[index]
        plan = raw[0]["Plan"]
        return ExplainResult(float(plan["Plan Rows"]), float(plan["Total Cost"]), postgres_join_tree(plan), raw)

    def explain(self, sql_text: str, *, settings: Mapping[str, str] | None = None) -> ExplainResult:
        """The planner's estimate, under per-statement planner `settings` (a hint set) when given."""
        return self._explain(sql_text, dict(settings) if settings else None)

    def explain_analyze(self, sql_text: str, timeout_s: float | None = None, *, forced: bool = False) -> Any:
        """The executed plan with actual row counts (``EXPLAIN (ANALYZE, TIMING OFF, FORMAT JSON)``'s "Plan").

        Timing is off: only the counts are wanted, and per-node clock reads would slow the run down.
        """
        with self._cursor(settings=self._FORCED if forced else None, timeout_s=timeout_s) as cur:
            self._run(cur, "EXPLAIN (ANALYZE, TIMING OFF, FORMAT JSON) " + sql_text)
            row = cur.fetchone()
        assert row is not None
        return row[0][0]["Plan"]

    def explain_with_join_order(self, sql_text: str) -> ExplainResult:
        return self._explain(sql_text, self._FORCED)

    # -- loading ----------------------------------------------------------

    def _require_table(self, table: str) -> None:
        if self._oid(table) is None:
            raise UnknownTableError(table)

    def _oid(self, table: str) -> int | None:
        oid = self.fetch("SELECT to_regclass(%s)::oid", [quote_qualified(table)]).rows[0][0]
        return None if oid is None else int(oid)

    def copy_in(self, table: str, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> int:
        self._require_table(table)
        stmt = sql.SQL("COPY {} ({}) FROM STDIN").format(
            _ident(table), sql.SQL(", ").join(map(sql.Identifier, columns))
        )
        n = 0
        with self._cursor() as cur:
            try:
                with cur.copy(stmt) as copy:
                    for row in rows:
                        copy.write_row(row)
                        n += 1
            except psycopg.Error as exc:
                raise QueryError(str(exc).strip(), stmt.as_string(cur)) from exc
        return n

    def _copy_csv(
        self, table: str, columns: Sequence[str] | None, chunks: Iterable[bytes], header: bool, delimiter: str
    ) -> int:
        self._require_table(table)
        cols = sql.SQL(" ({})").format(sql.SQL(", ").join(map(sql.Identifier, columns))) if columns else sql.SQL("")
        stmt = sql.SQL("COPY {}{} FROM STDIN WITH (FORMAT csv, HEADER {}, DELIMITER {})").format(
            _ident(table), cols, sql.SQL("true" if header else "false"), sql.Literal(delimiter)
        )
        with self._cursor() as cur:
            try:
                with cur.copy(stmt) as copy:
                    for chunk in chunks:
                        copy.write(chunk)
            except psycopg.Error as exc:
                raise QueryError(str(exc).strip(), stmt.as_string(cur)) from exc
            return cur.rowcount

    def load_csv(self, table: str, path: Path, *, header: bool = True, delimiter: str = ",") -> int:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"CSV file not found: {path}")

        def chunks() -> Iterator[bytes]:
            with path.open("rb") as fh:
                while block := fh.read(1 << 20):
                    yield block

        return self._copy_csv(table, None, chunks(), header, delimiter)

    def load_parquet(self, table: str, path: Path) -> int:
        path = Path(path)
        if not path.exists():
            raise ConfigError(f"Parquet file not found: {path}")
        parquet = pq.ParquetFile(path)
        columns = parquet.schema_arrow.names
        # pyarrow's CSV writer rejects string_view (what tpchgen-cli writes); plain strings are equivalent here.
        plain = pa.schema(
            [f.with_type(pa.string()) if pa.types.is_string_view(f.type) else f for f in parquet.schema_arrow]
        )

        def chunks() -> Iterator[bytes]:
            for batch in parquet.iter_batches(batch_size=100_000):
                buf = io.BytesIO()
                pacsv.write_csv(batch.cast(plain), buf, pacsv.WriteOptions(include_header=False))
                yield buf.getvalue()

        return self._copy_csv(table, columns, chunks(), False, ",")

    def load_df(self, table: str, df: pd.DataFrame) -> int:
        """Load a DataFrame, creating the table from its dtypes if it does not exist."""
        if self._oid(table) is None:
            cols = sql.SQL(", ").join(
                sql.SQL("{} {}").format(sql.Identifier(str(c)), sql.SQL(_PANDAS_TO_PG.get(df[c].dtype.kind, "text")))
                for c in df.columns
            )
            self.execute(sql.SQL("CREATE TABLE {} ({})").format(_ident(table), cols).as_string())
        buf = io.BytesIO()
        df.to_csv(buf, index=False, header=False)
        return self._copy_csv(table, [str(c) for c in df.columns], [buf.getvalue()], False, ",")

    # -- catalog ----------------------------------------------------------

    def tables(self) -> list[str]:
        rows = self.fetch(
            "SELECT table_name FROM information_schema.tables "
            "WHERE table_schema = ANY(current_schemas(false)) ORDER BY table_name"
        ).rows
        return [r[0] for r in rows]

    def table_name(self, name: str) -> str | None:
        """`name` itself when it names a relation: PostgreSQL compares quoted names exactly."""
        return name if self._oid(name) is not None else None

    def columns(self, table: str) -> list[tuple[str, str]]:
        oid = self._oid(table)
        if oid is None:
            raise UnknownTableError(table)
        rows = self.fetch(
            "SELECT attname, format_type(atttypid, atttypmod) FROM pg_attribute "
            "WHERE attrelid = %s AND attnum > 0 AND NOT attisdropped ORDER BY attnum",
            [oid],
        ).rows
        return [(r[0], r[1]) for r in rows]

    def _state(self, table: str) -> tuple[int, str, bool, TableVersion]:
        """The relation's oid, its kind, whether it was never analysed, and its `TableVersion`."""
        rows = self.fetch(_STATE_SQL, [quote_qualified(table)]).rows
        if not rows:
            raise UnknownTableError(table)
        oid, kind, never_analysed, *rest = rows[0]
        return int(oid), str(kind), bool(never_analysed), (oid, *rest)  # a table created again has a new oid

    def table_version(self, table: str) -> TableVersion:
        _, kind, _, version = self._state(table)
        if kind in _ANALYZABLE:
            return version
        # A view or foreign table has no statistics of its own: the planner's estimate is what changes.
        return (*version, self._planner_rows(table))

    def _planner_rows(self, table: str) -> int:
        """The planner's row estimate for the whole relation: reltuples per page times its current pages."""
        return round(self.explain(sql.SQL("SELECT * FROM {}").format(_ident(table)).as_string()).rows)

    def _indexed(self, oid: int) -> frozenset[str]:
        rows = self.fetch(
            "SELECT DISTINCT a.attname FROM pg_index i JOIN pg_attribute a "
            "ON a.attrelid = i.indrelid AND a.attnum = i.indkey[0] WHERE i.indrelid = %s",
            [oid],
        ).rows
        return frozenset(r[0] for r in rows)

    def stats(self, table: str) -> TableStats:
        oid, kind, never_analysed, version = self._state(table)
        if never_analysed and kind in _ANALYZABLE:
            try:
                self.execute(sql.SQL("ANALYZE {}").format(_ident(table)).as_string())
            except QueryError as exc:  # not the owner, or a read-only server: the planner guesses from the size
                log.warning("cannot ANALYZE %s, so it has no NDVs: %s", table, exc)
            oid, kind, _, version = self._state(table)
        rows = self._planner_rows(table)
        if kind not in _ANALYZABLE:
            version = (*version, rows)
        found = self.fetch(
            "SELECT DISTINCT ON (s.attname) s.attname, s.n_distinct, s.null_frac "
            "FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
            "JOIN pg_stats s ON s.schemaname = n.nspname AND s.tablename = c.relname "
            "WHERE c.oid = %s ORDER BY s.attname, s.inherited DESC",
            [oid],
        ).rows
        columns = {
            name: ColumnStats(name, _ndv(n_distinct, null_frac, rows), float(null_frac))
            for name, n_distinct, null_frac in found
            if n_distinct != 0 or null_frac >= 1  # n_distinct 0 means unknown, except for an all-NULL column
        }
        return TableStats(table, rows, columns, self._indexed(oid), version)

    def exact_stats(self, table: str) -> TableStats:
        version = self.table_version(table)
        cols = self.columns(table)
        oid = self._oid(table)
        assert oid is not None  # columns() raised for an unknown table
        parts: list[sql.Composable] = [sql.SQL("count(*)")]
        for name, typ in cols:
            col: sql.Composable = sql.Identifier(name)
            if typ.split("(")[0] in _NO_EQUALITY:
                col = sql.SQL("{}::text").format(col)
            parts += [sql.SQL("count(DISTINCT {})").format(col), sql.SQL("count({})").format(sql.Identifier(name))]
        with self._cursor() as cur:
            self._run(cur, sql.SQL("SELECT {} FROM {}").format(sql.SQL(", ").join(parts), _ident(table)))
            counts = cur.fetchone()
        assert counts is not None
        n = int(counts[0])
        columns = {
            name: ColumnStats(name, int(counts[1 + 2 * i]), (n - int(counts[2 + 2 * i])) / n if n else 0.0)
            for i, (name, _) in enumerate(cols)
        }
        return TableStats(table, n, columns, self._indexed(oid), version)

    def close(self) -> None:
        self._pool.close()

    def __enter__(self) -> PostgresConnector:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
