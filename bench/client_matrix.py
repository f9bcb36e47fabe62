"""The real-client matrix: what each client program observed against a PostgreSQL-wire server, and the verdicts.

One definition serves `tests/test_clients.py` (rlqopt's two backends) and `bench/duckdb_backend.py`
(rlqopt, buenavista and riffq over one DuckDB file), so a cell means the same wherever it is reported.

The clients are real programs, unmodified drivers: pgjdbc (`tests/clients/Matrix.java`, compiled by
javac), node-postgres (`tests/clients/node/matrix.js`), asyncpg, SQLAlchemy 2 on psycopg 3 and on
psycopg2, psycopg2 (`tests/clients/python_clients.py`), psql and pgbench. Each program reads the server
from the libpq variables (PGHOST, PGPORT, PGUSER, PGPASSWORD, PGDATABASE) and the statements from
MATRIX_* variables, runs the checks named on its command line, each on a fresh connection, and prints
one JSON line per check: what it saw (`value`) or the error it got (`error`). The programs judge
nothing; `verdict` compares what they saw with the answers the data below must give. A client that
is not installed fails its cells: the program cannot start, and every check it owes reads as an error.

Disconnect is judged here, first in each row: a program is started on the long statement and killed
(SIGKILL, so the kernel closes its socket), then the server must stop that statement
(`Target.still_running`) and serve the row's next session (its connect check).
"""

from __future__ import annotations

import csv
import io
import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import date, timedelta
from decimal import Decimal
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
CLIENTS_DIR = REPO / "tests" / "clients"
PGJDBC_JAR = Path("/usr/share/java/postgresql.jar")  # Debian's libpostgresql-jdbc-java (`make clients`)
CHECK_TIMEOUT_S = 40.0  # one check that hangs fails; the program is restarted for the checks after it
STOP_WITHIN_S = 15.0  # an abandoned statement runs 20 s or more (DuckDB) or until its 60 s statement_timeout

# -- the data: a small TPC-H-like schema, the same DDL on PostgreSQL and DuckDB -------------------------

SCHEMA = (
    "CREATE TABLE region (r_regionkey INTEGER PRIMARY KEY, r_name VARCHAR(25) NOT NULL)",
    "CREATE TABLE nation (n_nationkey INTEGER PRIMARY KEY, n_name VARCHAR(25) NOT NULL,"
    " n_regionkey INTEGER NOT NULL REFERENCES region (r_regionkey))",
    "CREATE TABLE customer (c_custkey INTEGER PRIMARY KEY, c_name VARCHAR(25) NOT NULL,"
    " c_nationkey INTEGER NOT NULL REFERENCES nation (n_nationkey), c_acctbal DECIMAL(12,2) NOT NULL)",
    "CREATE TABLE orders (o_orderkey INTEGER PRIMARY KEY, o_custkey INTEGER NOT NULL REFERENCES customer (c_custkey),"
    " o_orderdate DATE NOT NULL, o_totalprice DECIMAL(12,2) NOT NULL)",
)
TABLES = ("region", "nation", "customer", "orders")
ORDERS_COLUMNS = ["o_orderkey", "o_custkey", "o_orderdate", "o_totalprice"]
REGIONS = ("AFRICA", "AMERICA", "ASIA", "EUROPE", "MIDDLE EAST")
START = date(1995, 1, 1)

# pgbench -S's tables at scale 1, made here so the -S cells do not depend on `pgbench -i` (its own cell).
PGBENCH_TABLES = (
    "CREATE TABLE pgbench_branches (bid INTEGER NOT NULL PRIMARY KEY, bbalance INTEGER, filler CHAR(88))",
    "CREATE TABLE pgbench_tellers (tid INTEGER NOT NULL PRIMARY KEY, bid INTEGER, tbalance INTEGER, filler CHAR(84))",
    "CREATE TABLE pgbench_accounts (aid INTEGER NOT NULL PRIMARY KEY, bid INTEGER, abalance INTEGER, filler CHAR(84))",
    "CREATE TABLE pgbench_history (tid INTEGER, bid INTEGER, aid INTEGER, delta INTEGER, mtime TIMESTAMP,"
    " filler CHAR(22))",
    "INSERT INTO pgbench_branches VALUES (1, 0, '')",
    "INSERT INTO pgbench_tellers SELECT i, 1, 0, '' FROM generate_series(1, 10) AS t(i)",
    "INSERT INTO pgbench_accounts SELECT i, 1, 0, '' FROM generate_series(1, 100000) AS t(i)",
)


def rows() -> dict[str, list[tuple[Any, ...]]]:
    """Every table's rows, a pure function of nothing: the expected answers are computed from the same rows.

    One nation name needs CSV quoting (a comma and quotes), so COPY out is checked on it."""
    nations = [(i, f"NATION {i:02d}", i % 5) for i in range(25)]
    nations[24] = (24, 'UNITED, "STATES"', 4)
    return {
        "region": list(enumerate(REGIONS)),
        "nation": nations,
        "customer": [(c, f"Customer#{c:09d}", c % 25, Decimal(c * 7919 % 1000000) / 100) for c in range(1, 301)],
        "orders": [
            (o, 1 + o * 13 % 300, START + timedelta(days=o * 7 % 1096), Decimal(o * 4241 % 5000000) / 100)
            for o in range(1, 3001)
        ],
    }


def load_duckdb(path: Path) -> None:
    """The schema and rows in a new DuckDB file (through Arrow: DuckDB's executemany takes a second per
    thousand rows)."""
    import duckdb
    import pyarrow as pa

    conn = duckdb.connect(str(path))
    try:
        for statement in (*SCHEMA, *PGBENCH_TABLES):
            conn.execute(statement)
        for table, values in rows().items():
            columns = conn.execute(f"SELECT * FROM {table} LIMIT 0").description  # names from TABLES
            assert columns is not None
            arrow = pa.table({c[0]: [row[i] for row in values] for i, c in enumerate(columns)})
            conn.register("matrix_rows", arrow)
            conn.execute(f"INSERT INTO {table} SELECT * FROM matrix_rows")
            conn.unregister("matrix_rows")
    finally:
        conn.close()


def load_postgres(dsn: str) -> None:
    """The schema and rows in `dsn`'s database, and a 60 s statement_timeout on it: a statement the
    proxy failed to stop (the disconnect check) cannot run on for long."""
    import psycopg
    from psycopg import sql

    with psycopg.connect(dsn, autocommit=True) as conn:
        for statement in (*SCHEMA, *PGBENCH_TABLES):
            conn.execute(statement.encode())
        for table, values in rows().items():
            with conn.cursor().copy(sql.SQL("COPY {} FROM STDIN").format(sql.Identifier(table))) as copy:
                for row in values:
                    copy.write_row(row)
        name = conn.execute("SELECT current_database()").fetchone()
        assert name is not None
        conn.execute(sql.SQL("ALTER DATABASE {} SET statement_timeout = '60s'").format(sql.Identifier(name[0])))
        conn.execute("ANALYZE")


# -- what the programs run -----------------------------------------------------------------------------

CHECK_SQL = "SELECT count(*) FROM nation"  # connect, and the session still works after an error or a cancel
JOIN_SQL = (
    "SELECT count(*) AS n, sum(o.o_totalprice) AS total FROM orders o, customer c, nation n, region r "
    "WHERE o.o_custkey = c.c_custkey AND c.c_nationkey = n.n_nationkey AND n.n_regionkey = r.r_regionkey "
    "AND r.r_name = $1 AND o.o_orderdate >= $2 AND o.o_totalprice > $3"
)
JOIN_PARAMS = [(REGIONS[i % 5], START + timedelta(days=73 * i), Decimal(2500 * i)) for i in range(10)]
COPY_OUT_QUERY = "SELECT n_nationkey, n_name, n_regionkey FROM nation ORDER BY n_nationkey"
ERRORS = (
    ("SELECT * FROM no_such_table", "42P01"),
    ("SELECT no_such_column FROM nation", "42703"),
    ("SELECT 1/0", "22012"),
    ("SELEC 1", "42601"),
)
CURSOR_SQL = "SELECT o_orderkey FROM orders ORDER BY o_orderkey"
CURSOR_FETCH = 500  # rows per fetch of a server-side cursor
TABLES_SQL = (
    "SELECT table_name FROM information_schema.tables WHERE table_schema = current_schema() "
    "AND table_type = 'BASE TABLE' ORDER BY table_name"
)
COLUMNS_SQL = (
    "SELECT column_name FROM information_schema.columns WHERE table_schema = current_schema() "
    "AND table_name = 'orders' ORDER BY ordinal_position"
)
PK_SQL = (
    "SELECT k.column_name FROM information_schema.table_constraints c JOIN information_schema.key_column_usage k "
    "ON k.constraint_name = c.constraint_name AND k.table_schema = c.table_schema AND k.table_name = c.table_name "
    "WHERE c.table_schema = current_schema() AND c.table_name = 'orders' AND c.constraint_type = 'PRIMARY KEY' "
    "ORDER BY k.ordinal_position"
)
COPY_IN_ROWS = 100
COPY_QUOTED = 'has, "quotes"'  # row 7's value: CSV quoting on the way in
COPY_NULL_ROW = 9  # row 9's value is an unquoted empty field: NULL in CSV


def long_sql(client: str) -> str:
    """A statement that runs for 20 s or more on DuckDB (minutes on PostgreSQL); the alias names it in
    pg_stat_activity, so the PostgreSQL probe finds this client's statement and no other."""
    return (
        f"SELECT count(*) AS matrix_long_{client.replace('-', '_')} FROM orders a, orders b, orders c "
        "WHERE a.o_orderkey + b.o_orderkey + c.o_orderkey > 0"
    )


def copy_table(client: str) -> str:
    return f"copy_{client.replace('-', '_')}"


def copy_in_csv() -> str:
    lines = []
    for k in range(1, COPY_IN_ROWS + 1):
        value = '"has, ""quotes"""' if k == 7 else "" if k == COPY_NULL_ROW else f"v{k}"
        lines.append(f"{k},{value}\n")
    return "".join(lines)


def program_env(client: str, target: Target) -> dict[str, str]:
    """The environment a client program runs in: the server, and every statement it needs."""
    table = copy_table(client)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PG", "MATRIX_"))}
    env.update(
        PGHOST=target.host,
        PGPORT=str(target.port),
        PGUSER=target.user,
        PGPASSWORD=target.password,
        PGDATABASE=target.dbname,
        PGCONNECT_TIMEOUT="10",
        MATRIX_CHECK_SQL=CHECK_SQL,
        MATRIX_JOIN_SQL=JOIN_SQL,
        MATRIX_JOIN_PARAMS=";".join(f"{r}|{d.isoformat()}|{p}" for r, d, p in JOIN_PARAMS),
        MATRIX_COPY_OUT_QUERY=COPY_OUT_QUERY,
        MATRIX_COPY_TABLE=table,
        MATRIX_COPY_SETUP=f"DROP TABLE IF EXISTS {table}\nCREATE TABLE {table} (k INTEGER, v VARCHAR)",
        MATRIX_COPY_CSV=copy_in_csv(),
        MATRIX_COPY_CHECK=(f"SELECT count(*), sum(k), count(v), max(CASE WHEN k = 7 THEN v END) FROM {table}"),
        MATRIX_ERRORS="\n".join(statement for statement, _ in ERRORS),
        MATRIX_LONG_SQL=long_sql(client),
        MATRIX_CURSOR_SQL=CURSOR_SQL,
        MATRIX_CURSOR_FETCH=str(CURSOR_FETCH),
        MATRIX_TABLES_SQL=TABLES_SQL,
        MATRIX_COLUMNS_SQL=COLUMNS_SQL,
        MATRIX_PK_SQL=PK_SQL,
    )
    return env


# -- the cells -----------------------------------------------------------------------------------------

BASE_CHECKS = ("connect", "metadata", "prepared_join", "copy_out", "copy_in", "cursor", "errors", "cancel")
PGBENCH_CHECKS = ("select_simple", "select_extended", "select_prepared", "init")
CLIENT_CHECKS: dict[str, tuple[str, ...]] = {
    "pgjdbc": BASE_CHECKS,
    "node-postgres": tuple(c for c in BASE_CHECKS if c != "cursor"),  # cursors are pg-cursor's, not pg's
    "asyncpg": BASE_CHECKS,
    "sqlalchemy-psycopg": tuple(c for c in BASE_CHECKS if not c.startswith("copy")),  # SQLAlchemy has no COPY
    "sqlalchemy-psycopg2": tuple(c for c in BASE_CHECKS if not c.startswith("copy")),
    "psycopg2": BASE_CHECKS,
    "psql": BASE_CHECKS,
    "pgbench": PGBENCH_CHECKS,
}
CLIENTS = tuple(CLIENT_CHECKS)
PYTHON_CLIENTS = ("asyncpg", "sqlalchemy-psycopg", "sqlalchemy-psycopg2", "psycopg2")


def checks_of(client: str) -> tuple[str, ...]:
    """Every cell of `client`'s row, disconnect included (pgbench has none: it runs no statement to abandon)."""
    own = CLIENT_CHECKS[client]
    return own if client == "pgbench" else (*own, "disconnect")


@dataclass(frozen=True)
class Target:
    """A server to run the matrix against; `still_running(client)` says whether the long statement that
    `client` abandoned still runs there (the disconnect check polls it)."""

    name: str
    host: str
    port: int
    user: str
    password: str
    dbname: str
    still_running: Callable[[str], bool]


@dataclass(frozen=True)
class Cell:
    client: str
    check: str
    ok: bool
    detail: str  # why it failed, or what it saw


@dataclass
class _Observed:
    value: Any = None
    error: str | None = None


# -- verdicts: what each check must have seen -----------------------------------------------------------


def _expected_joins() -> list[tuple[int, Decimal]]:
    data = rows()
    region_of_nation = {n: r for n, _, r in data["nation"]}
    nation_of_customer = {c: n for c, _, n, _ in data["customer"]}
    answers = []
    for region, since, above in JOIN_PARAMS:
        picked = [
            price
            for _, cust, day, price in data["orders"]
            if REGIONS[region_of_nation[nation_of_customer[cust]]] == region and day >= since and price > above
        ]
        answers.append((len(picked), sum(picked, Decimal(0))))
    return answers


def _expected_copy_out() -> list[list[str]]:
    return [[str(n), name, str(r)] for n, name, r in rows()["nation"]]


def _judge(client: str, check: str, seen: _Observed) -> str | None:
    """None when `seen` is what `check` must see, else what was wrong."""
    if seen.error is not None:
        return seen.error
    value = seen.value
    count = str(len(rows()["nation"]))
    if check == "connect":
        return None if value == [count] else f"SELECT count(*) FROM nation gave {value!r}"
    if check == "metadata":
        tables, columns, pk = (value.get(k) for k in ("tables", "columns", "pk"))
        if not isinstance(tables, list) or not set(TABLES) <= set(tables):
            return f"tables {tables!r} lack some of {list(TABLES)}"
        if columns != ORDERS_COLUMNS:
            return f"orders' columns read {columns!r}"
        return None if pk == ["o_orderkey"] else f"orders' primary key reads {pk!r}"
    if check == "prepared_join":
        answers = _expected_joins()
        try:
            got = [(int(n), Decimal(total)) for n, total in value]
        except (TypeError, ValueError, ArithmeticError):
            return f"unreadable results {value!r}"
        wrong = [i for i, (a, b) in enumerate(zip(got, answers, strict=False)) if a != b]
        if len(got) != len(answers) or wrong:
            return f"{len(got)} results, wrong at executions {wrong}: got {got[:3]}..., expected {answers[:3]}..."
        return None
    if check == "copy_out":
        parsed = list(csv.reader(io.StringIO(value)))
        return None if parsed == _expected_copy_out() else f"COPY out gave {value[:200]!r}"
    if check == "copy_in":
        expected = [str(COPY_IN_ROWS), str(COPY_IN_ROWS * (COPY_IN_ROWS + 1) // 2), str(COPY_IN_ROWS - 1), COPY_QUOTED]
        return None if value == expected else f"after COPY in: {value!r}, expected {expected!r}"
    if check == "cursor":
        n = len(rows()["orders"])
        expected = [str(n), str(n * (n + 1) // 2)]
        return None if value == expected else f"the cursor read {value!r}, expected {expected!r}"
    if check == "errors":
        expected = [state for _, state in ERRORS] + [count]
        return None if value == expected else f"SQLSTATEs {value!r}, expected {expected!r}"
    if check == "cancel":
        # asyncpg cancels on its own timeout and raises TimeoutError: the SQLSTATE never reaches the caller.
        expected = ["timeout" if client == "asyncpg" else "57014", count]
        return None if value == expected else f"cancel gave {value!r}, expected {expected!r}"
    if check == "disconnect":
        return None if value == ["stopped", count] else f"after the client was killed: {value!r}"
    if check.startswith("select_") or check == "init":
        return None if value == "ok" else str(value)
    raise ValueError(f"unknown check {check!r}")


def verdict(client: str, check: str, seen: _Observed) -> Cell:
    problem = _judge(client, check, seen)
    return Cell(client, check, problem is None, problem or "ok")


# -- running the programs -------------------------------------------------------------------------------


@dataclass
class Workdir:
    """Where compiled and temporary files go; the Java program is compiled once per folder."""

    path: Path
    _compiled: bool = field(default=False, init=False)

    def java_classes(self) -> Path:
        out = self.path / "java"
        if not self._compiled:
            out.mkdir(parents=True, exist_ok=True)
            javac = shutil.which("javac") or "javac"
            run = subprocess.run(
                [javac, "-cp", str(PGJDBC_JAR), "-d", str(out), str(CLIENTS_DIR / "Matrix.java")],
                capture_output=True,
                text=True,
            )
            if run.returncode != 0:
                raise RuntimeError(f"javac failed (is default-jdk-headless installed?): {run.stderr.strip()}")
            self._compiled = True
        return out


def _program(client: str, workdir: Workdir) -> list[str]:
    if client == "pgjdbc":
        if not PGJDBC_JAR.exists():
            raise RuntimeError(f"pgjdbc is not installed ({PGJDBC_JAR}): run `make clients`")
        classpath = f"{workdir.java_classes()}:{PGJDBC_JAR}"
        return [shutil.which("java") or "java", "-XX:TieredStopAtLevel=1", "-cp", classpath, "Matrix"]
    if client == "node-postgres":
        if not (CLIENTS_DIR / "node" / "node_modules" / "pg").is_dir():
            raise RuntimeError("node-postgres is not installed in tests/clients/node: run `make clients`")
        return [shutil.which("node") or "node", "--no-deprecation", str(CLIENTS_DIR / "node" / "matrix.js")]
    if client in PYTHON_CLIENTS:
        return [sys.executable, str(CLIENTS_DIR / "python_clients.py"), client]
    raise ValueError(f"{client} is not run as a matrix program")


def _lines(proc: subprocess.Popen[str]) -> queue.Queue[str | None]:
    """stdout's lines as they come (None at its end), so a hung check can be timed out."""
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return lines


def _kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def _run_checks(cmd: list[str], checks: Sequence[str], env: dict[str, str], log: Path) -> dict[str, _Observed]:
    """Run the program on `checks`; a check that hangs past CHECK_TIMEOUT_S is an error and the program
    is started again on the rest, so one hang does not cost the row."""
    seen: dict[str, _Observed] = {}
    pending = list(checks)
    while pending:
        with log.open("a") as err:
            proc = subprocess.Popen([*cmd, *pending], stdout=subprocess.PIPE, stderr=err, text=True, env=env)
        lines = _lines(proc)
        try:
            while pending:
                try:
                    line = lines.get(timeout=CHECK_TIMEOUT_S)
                except queue.Empty:
                    seen[pending.pop(0)] = _Observed(error=f"no answer within {CHECK_TIMEOUT_S:g} s (hung)")
                    break
                if line is None:
                    proc.wait()
                    tail = log.read_text(errors="replace")[-600:].strip()
                    for check in pending:
                        seen[check] = _Observed(error=f"the program exited ({proc.returncode}) first: {tail}")
                    pending = []
                    break
                if not line.startswith("{"):
                    continue  # a driver's own chatter on stdout
                out = json.loads(line)
                if out["check"] in pending:
                    pending.remove(out["check"])
                    seen[out["check"]] = _Observed(out.get("value"), out.get("error"))
        finally:
            _kill(proc)
    return seen


def _abandon(cmd: list[str], env: dict[str, str], log: Path) -> str | None:
    """Start the long statement and kill the program 0.5 s after it says it sent it; None, or what went wrong."""
    with log.open("a") as err:
        proc = subprocess.Popen([*cmd, "abandon"], stdout=subprocess.PIPE, stderr=err, text=True, env=env)
    try:
        lines = _lines(proc)
        while True:
            try:
                line = lines.get(timeout=CHECK_TIMEOUT_S)
            except queue.Empty:
                return "the program did not start the statement"
            if line is None:
                return f"the program exited ({proc.wait()}) before it was killed: {log.read_text()[-400:]}"
            if line.startswith("{"):
                out = json.loads(line)
                if out.get("error"):
                    return str(out["error"])
                break
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)
        return None
    finally:
        _kill(proc)


def _stopped(client: str, target: Target) -> bool:
    deadline = time.monotonic() + STOP_WITHIN_S
    while time.monotonic() < deadline:
        if not target.still_running(client):
            return True
        time.sleep(0.25)
    return False


def _abandoned(client: str, start: Callable[[], str | None], target: Target) -> str | None:
    """Start the long statement and kill its client: None when the server then stops it, else what went wrong."""
    problem = start()
    if problem is not None:
        return f"could not start the statement to abandon: {problem}"
    return None if _stopped(client, target) else f"still running {STOP_WITHIN_S:g} s after its client was killed"


def _after_abandon(problem: str | None, next_session: _Observed) -> _Observed:
    """The disconnect cell: the statement stopped, and the next session (the row's connect check) is served."""
    if problem is not None:
        return _Observed(error=problem)
    return _Observed(["stopped", *(next_session.value or [next_session.error])])


def run_client(client: str, target: Target, workdir: Workdir) -> list[Cell]:
    """Every cell of `client`'s row against `target`."""
    if client == "psql":
        return [verdict(client, check, seen) for check, seen in _psql_row(target, workdir).items()]
    if client == "pgbench":
        return [verdict(client, check, seen) for check, seen in _pgbench_row(target).items()]
    env = program_env(client, target)
    log = workdir.path / f"{client}.stderr"
    try:
        cmd = _program(client, workdir)
        problem = _abandoned(client, lambda: _abandon(cmd, env, log), target)
        seen = _run_checks(cmd, CLIENT_CHECKS[client], env, log)
        seen["disconnect"] = _after_abandon(problem, seen["connect"])
    except (RuntimeError, OSError) as exc:  # the client is not installed, or its program cannot start
        return [Cell(client, check, False, f"{client}: {exc}") for check in checks_of(client)]
    return [verdict(client, check, seen[check]) for check in checks_of(client)]


# -- psql and pgbench: programs already, driven from here ----------------------------------------------


def _pg_binary(name: str) -> str | None:
    """A PostgreSQL client program: the newest under /usr/lib/postgresql (Debian's pg_wrapper in /usr/bin
    needs a cluster to pick a version), else the one on PATH."""
    found = sorted(Path("/usr/lib/postgresql").glob(f"*/bin/{name}"), key=lambda p: int(p.parts[-3]))
    return str(found[-1]) if found else shutil.which(name)


def _psql(target: Target, *args: str, timeout: float = CHECK_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    psql = _pg_binary("psql")
    if psql is None:
        raise FileNotFoundError("psql is not installed: run `make clients` (postgresql-client)")
    env = program_env("psql", target)
    cmd = [psql, "-X", "-q", "-A", "-t", "-v", "VERBOSITY=verbose", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)


def _psql_check(target: Target, work: Path, check: str) -> _Observed:
    """One psql check: `-c` commands in one session, read from psql's unaligned output."""

    def lines(run: subprocess.CompletedProcess[str]) -> list[str]:
        return [line for line in run.stdout.splitlines() if line]

    def ok(run: subprocess.CompletedProcess[str]) -> subprocess.CompletedProcess[str]:
        if run.returncode != 0 or "ERROR" in run.stderr:
            raise _PsqlFailed(run.stderr.strip() or f"psql exited {run.returncode}")
        return run

    if check == "connect":
        return _Observed(lines(ok(_psql(target, "-v", "ON_ERROR_STOP=1", "-c", CHECK_SQL))))
    if check == "metadata":
        tables = [line.split("|")[1] for line in lines(ok(_psql(target, "-c", r"\dt")))]
        described = lines(ok(_psql(target, "-P", "tuples_only=off", "-c", r"\d orders")))  # with its footers
        columns = [line.split("|")[0] for line in described if "|" in line and not line.startswith("Column|")]
        pk = next((m.group(1).split(", ") for m in map(_PK_LINE.search, described) if m), None)
        return _Observed({"tables": tables, "columns": columns, "pk": pk})
    if check == "prepared_join":
        prepare = "PREPARE matrix_join (text, date, numeric) AS " + JOIN_SQL
        executes = [f"EXECUTE matrix_join ('{r}', '{d.isoformat()}', {p})" for r, d, p in JOIN_PARAMS]  # constants
        args = [arg for sql in (prepare, *executes) for arg in ("-c", sql)]
        return _Observed([line.split("|") for line in lines(ok(_psql(target, "-v", "ON_ERROR_STOP=1", *args)))])
    if check == "copy_out":
        out = work / "psql-out.csv"
        ok(_psql(target, "-c", rf"\copy ({COPY_OUT_QUERY}) TO '{out}' WITH (FORMAT csv)"))
        return _Observed(out.read_text())
    if check == "copy_in":
        source = work / "psql-in.csv"
        source.write_text(copy_in_csv())
        table = copy_table("psql")
        setup = [arg for sql in program_env("psql", target)["MATRIX_COPY_SETUP"].split("\n") for arg in ("-c", sql)]
        copy = rf"\copy {table} FROM '{source}' WITH (FORMAT csv)"
        check_sql = program_env("psql", target)["MATRIX_COPY_CHECK"]
        return _Observed(
            lines(ok(_psql(target, "-v", "ON_ERROR_STOP=1", *setup, "-c", copy, "-c", check_sql)))[0].split("|")
        )
    if check == "cursor":
        # FETCH_COUNT makes psql read through DECLARE ... CURSOR and FETCH.
        fetched = lines(ok(_psql(target, "-v", f"FETCH_COUNT={CURSOR_FETCH}", "-c", CURSOR_SQL)))
        return _Observed([str(len(fetched)), str(sum(int(k) for k in fetched))])
    if check == "errors":
        args = [arg for statement, _ in ERRORS for arg in ("-c", statement)]
        run = _psql(target, *args, "-c", CHECK_SQL)
        return _Observed([*_STATE.findall(run.stderr), *lines(run)])
    if check == "cancel":
        # psql's Ctrl-C sends a CancelRequest; outside an interactive session psql then exits, so the
        # server's state after it is read by a new psql.
        proc = _psql_background(target, "-c", long_sql("psql"))
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=CHECK_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            _kill(proc)
            return _Observed(error="psql did not come back from its cancel")
        return _Observed([*_STATE.findall(err), *_psql_check(target, work, "connect").value])
    raise ValueError(check)


class _PsqlFailed(Exception):
    pass


_PK_LINE = re.compile(r"PRIMARY KEY, \w+ \(([^)]*)\)")
_STATE = re.compile(r"^(?:ERROR|FATAL):\s+([0-9A-Z]{5}):", re.M)


def _psql_background(target: Target, *args: str) -> subprocess.Popen[str]:
    psql = _pg_binary("psql")
    if psql is None:
        raise FileNotFoundError("psql is not installed: run `make clients` (postgresql-client)")
    cmd = [psql, "-X", "-q", "-A", "-t", "-v", "VERBOSITY=verbose", *args]
    env = program_env("psql", target)
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _psql_row(target: Target, workdir: Workdir) -> dict[str, _Observed]:
    def start() -> str | None:
        try:
            proc = _psql_background(target, "-c", long_sql("psql"))
        except OSError as exc:
            return str(exc)
        time.sleep(1.0)
        if proc.poll() is not None:
            return f"psql exited ({proc.returncode}) first: {proc.communicate()[1].strip()}"
        _kill(proc)
        return None

    problem = _abandoned("psql", start, target)
    seen: dict[str, _Observed] = {}
    for check in CLIENT_CHECKS["psql"]:
        try:
            seen[check] = _psql_check(target, workdir.path, check)
        except (_PsqlFailed, OSError, subprocess.TimeoutExpired, IndexError) as exc:
            seen[check] = _Observed(error=str(exc) or type(exc).__name__)
    seen["disconnect"] = _after_abandon(problem, seen["connect"])
    return seen


PGBENCH_CLIENTS, PGBENCH_TRANSACTIONS = 2, 50  # per mode: -c 2 -t 50


def _pgbench_row(target: Target) -> dict[str, _Observed]:
    """-S in each -M mode on the tables `load_*` made, then `pgbench -i` (which replaces them)."""
    pgbench = _pg_binary("pgbench")
    seen: dict[str, _Observed] = {}
    env = program_env("pgbench", target)
    for check in PGBENCH_CHECKS:
        if pgbench is None:
            seen[check] = _Observed(error="pgbench is not installed: run `make clients`")
            continue
        if check == "init":
            args = ["-i", "-q", "-s", "1"]
        else:
            mode = check.removeprefix("select_")
            args = ["-S", "-M", mode, "-c", str(PGBENCH_CLIENTS), "-t", str(PGBENCH_TRANSACTIONS)]
        try:
            run = subprocess.run([pgbench, *args], capture_output=True, text=True, env=env, timeout=120)
        except subprocess.TimeoutExpired:
            seen[check] = _Observed(error=f"pgbench {' '.join(args)} hung")
            continue
        seen[check] = _Observed(_pgbench_outcome(check, run))
    return seen


def _pgbench_outcome(check: str, run: subprocess.CompletedProcess[str]) -> str:
    if run.returncode != 0:
        return f"pgbench exited {run.returncode}: {run.stderr.strip()[-400:]}"
    if check == "init":
        return "ok" if "done in" in run.stderr else f"pgbench -i did not finish: {run.stderr.strip()[-400:]}"
    done = re.search(r"number of transactions actually processed: (\d+)/(\d+)", run.stdout)
    failed = re.search(r"number of failed transactions: (\d+)", run.stdout)
    total = PGBENCH_CLIENTS * PGBENCH_TRANSACTIONS
    if done is None or int(done.group(1)) != total or (failed is not None and int(failed.group(1)) != 0):
        return f"not {total} good transactions: {run.stdout.strip()[-400:]} {run.stderr.strip()[-300:]}"
    return "ok"


# -- probes: is an abandoned statement still running? ---------------------------------------------------


def postgres_probe(dsn: str) -> Callable[[str], bool]:
    """Ask PostgreSQL itself (directly, not through a proxy) whether `client`'s long statement is active."""
    import psycopg

    def still_running(client: str) -> bool:
        marker = f"%matrix_long_{client.replace('-', '_')}%"
        with psycopg.connect(dsn, autocommit=True) as conn:
            found = conn.execute(
                "SELECT count(*) FROM pg_stat_activity WHERE state = 'active' AND query LIKE %s "
                "AND pid <> pg_backend_pid()",
                [marker],
            ).fetchone()
        return bool(found and found[0])

    return still_running


def cpu_probe(pid: int) -> Callable[[str], bool]:
    """For an embedded engine, which has no activity view: its process is busy while it still runs the
    statement (the long statement keeps DuckDB's threads at work; an idle server uses next to no CPU)."""

    def cpu_s() -> float:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def still_running(client: str) -> bool:
        before = cpu_s()
        time.sleep(0.5)
        return cpu_s() - before > 0.15  # more than 30% of a core over half a second

    return still_running


def run_matrix(target: Target, workdir: Workdir, clients: Sequence[str] = CLIENTS) -> Iterator[Cell]:
    for client in clients:
        yield from run_client(client, target, workdir)
