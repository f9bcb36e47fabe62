"""PostgreSQL through psycopg 3 and a psycopg_pool connection pool.

Pooled connections are in autocommit mode; anything that changes a planner or
timeout setting does so with ``SET LOCAL`` inside an explicit transaction, so
nothing leaks into the next user of the pooled session.
"""

from __future__ import annotations

import io
import time
from collections.abc import Iterable, Iterator, Sequence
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

from connectors.base import (
    ColumnStats,
    ConfigError,
    Dialect,
    ExplainResult,
    Params,
    QueryError,
    QueryResult,
    QueryTimeout,
    TableStats,
    TimedRun,
    UnknownTableError,
)
from connectors.plan_tree import postgres_join_tree
from connectors.quoting import quote_qualified

# Types without a btree equality operator: NDV is counted over their text form.
_NO_EQUALITY = {"json", "xml", "point", "polygon", "box", "line", "lseg", "path", "circle"}

_PANDAS_TO_PG = {"i": "bigint", "u": "bigint", "f": "double precision", "b": "boolean", "M": "timestamp"}


def _ident(name: str) -> sql.Identifier:
    return sql.Identifier(*name.split("."))


def _check_dsn(dsn: str) -> None:
    try:
        conninfo_to_dict(dsn)
    except psycopg.ProgrammingError as exc:
        raise ConfigError(f"malformed PostgreSQL DSN {dsn!r}: {exc}") from None


class PostgresConnector:
    dialect: Dialect = "postgres"

    def __init__(self, dsn: str, *, max_size: int = 8, connect_timeout_s: float = 5.0) -> None:
        _check_dsn(dsn)
        self.dsn = dsn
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
    def _cursor(self, *, settings: dict[str, str] | None = None) -> Iterator[psycopg.Cursor[Any]]:
        """A cursor in its own transaction, with `settings` applied by SET LOCAL."""
        with self._pool.connection() as conn, conn.transaction(), conn.cursor() as cur:
            for name, value in (settings or {}).items():
                cur.execute(sql.SQL("SELECT set_config({}, {}, true)").format(sql.Literal(name), sql.Literal(value)))
            yield cur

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

    def run_timed(self, sql_text: str, timeout_s: float) -> TimedRun:
        """Wall time of running `sql_text` and fetching every row."""
        with self._cursor(settings={"statement_timeout": str(max(1, int(timeout_s * 1000)))}) as cur:
            start = time.perf_counter()
            try:
                cur.execute(sql_text.encode())
            except psycopg.errors.QueryCanceled:
                raise QueryTimeout(timeout_s, sql_text) from None
            except psycopg.Error as exc:
                raise QueryError(str(exc).strip(), sql_text) from exc
            rows = len(cur.fetchall()) if cur.description is not None else 0
            return TimedRun(time.perf_counter() - start, rows)

    _FORCED: ClassVar[dict[str, str]] = {"join_collapse_limit": "1", "from_collapse_limit": "1"}

    def run_with_join_order(self, sql_text: str, timeout_s: float | None = None) -> QueryResult:
        settings = dict(self._FORCED)
        if timeout_s is not None:
            settings["statement_timeout"] = str(max(1, int(timeout_s * 1000)))
        with self._cursor(settings=settings) as cur:
            try:
                cur.execute(sql_text.encode())
            except psycopg.errors.QueryCanceled:
                raise QueryTimeout(timeout_s or 0.0, sql_text) from None
            except psycopg.Error as exc:
                raise QueryError(str(exc).strip(), sql_text) from exc
            return self._result(cur)

    def _explain(self, sql_text: str, settings: dict[str, str] | None) -> ExplainResult:
        with self._cursor(settings=settings) as cur:
            self._run(cur, "EXPLAIN (FORMAT JSON) " + sql_text)
            raw = cur.fetchone()[0]  # type: ignore[index]
        plan = raw[0]["Plan"]
        return ExplainResult(float(plan["Plan Rows"]), float(plan["Total Cost"]), postgres_join_tree(plan), raw)

    def explain(self, sql_text: str) -> ExplainResult:
        return self._explain(sql_text, None)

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

    def stats(self, table: str) -> TableStats:
        cols = self.columns(table)
        oid = self._oid(table)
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
        indexed = self.fetch(
            "SELECT DISTINCT a.attname FROM pg_index i JOIN pg_attribute a "
            "ON a.attrelid = i.indrelid AND a.attnum = i.indkey[0] WHERE i.indrelid = %s",
            [oid],
        ).rows
        return TableStats(table, n, columns, frozenset(r[0] for r in indexed))

    def close(self) -> None:
        self._pool.close()

    def __enter__(self) -> PostgresConnector:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
