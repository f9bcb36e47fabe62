"""COPY over the wire, multi-statement atomicity and parallel sessions on the embedded DuckDB backend, real clients."""

from __future__ import annotations

import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import duckdb
import psycopg
import pytest

from rlqopt.server.proxy import ProxyConfig, ProxyServer, running_in_thread
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from rlqopt.server.proxy.duckdb.copy_command import CopyFormat, parse_copy
from rlqopt.server.proxy.duckdb.copy_format import RowWriter, parse_batch

PSQL = Path("/usr/lib/postgresql/15/bin/psql")
ROWS = [
    (1, "plain", 1.5, None),
    (2, 'comma, and "quotes"', None, True),
    (3, "tab\there\nnewline and back\\slash", -2.25, False),
    (4, "", 0.0, True),  # an empty string, not NULL
]


@pytest.fixture(scope="module")
def db_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("duckcopy") / "copy.duckdb"
    conn = duckdb.connect(str(path))
    conn.execute("CREATE TABLE src (id INTEGER, label VARCHAR, score DOUBLE, flag BOOLEAN)")
    conn.executemany("INSERT INTO src VALUES (?, ?, ?, ?)", ROWS)
    conn.close()
    return path


@pytest.fixture(scope="module")
def proxy(db_path: Path) -> Iterator[ProxyServer]:
    config = ProxyConfig(backend="duckdb", duckdb_path=db_path, listen_port=0, duck_auth=DuckAuth(trust=True))
    with running_in_thread(ProxyServer(config)) as server:
        yield server


@pytest.fixture
def dsn(proxy: ProxyServer) -> str:
    return f"host=127.0.0.1 port={proxy.port} user=demo dbname=copy"


@pytest.fixture
def conn(dsn: str) -> Iterator[psycopg.Connection[tuple[object, ...]]]:
    with psycopg.connect(dsn, autocommit=True) as c:
        yield c


def _fresh(conn: psycopg.Connection[tuple[object, ...]], name: str, columns: str = "") -> None:
    conn.execute(f"DROP TABLE IF EXISTS {name}")
    conn.execute(f"CREATE TABLE {name} ({columns or 'id INTEGER, label VARCHAR, score DOUBLE, flag BOOLEAN'})")


def _rows(conn: psycopg.Connection[tuple[object, ...]], name: str) -> list[tuple[object, ...]]:
    return conn.execute(f"SELECT * FROM {name} ORDER BY id").fetchall()


def _psql(dsn: str, commands: list[str]) -> subprocess.CompletedProcess[str]:
    """psql running `commands` in turn, stopping at the first error."""
    args = [a for c in commands for a in ("-c", c)]
    return subprocess.run(
        [str(PSQL), "-X", "-v", "ON_ERROR_STOP=1", "-d", dsn, *args], capture_output=True, text=True, timeout=60
    )


def test_psql_copy_to_and_from_a_client_file(
    dsn: str, conn: psycopg.Connection[tuple[object, ...]], tmp_path: Path
) -> None:
    assert PSQL.exists(), f"psql not found at {PSQL}"
    _fresh(conn, "from_psql")
    out = tmp_path / "src.csv"
    commands = [rf"\copy src to '{out}' with csv header", rf"\copy from_psql from '{out}' with csv header"]
    run = _psql(dsn, commands)
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines() == ["COPY 4", "COPY 4"]
    text = out.read_text()
    assert text.startswith('id,label,score,flag\n1,plain,1.5,\n2,"comma, and ""quotes""",,t\n')
    assert '4,"",0,t\n' in text  # an empty string is quoted, NULL is not
    assert _rows(conn, "from_psql") == ROWS


def test_psql_text_copy_round_trips_escapes(
    dsn: str, conn: psycopg.Connection[tuple[object, ...]], tmp_path: Path
) -> None:
    _fresh(conn, "from_psql_text")
    out = tmp_path / "src.txt"
    commands = [rf"\copy src to '{out}'", rf"\copy from_psql_text from '{out}'"]
    run = _psql(dsn, commands)
    assert run.returncode == 0, run.stderr
    assert "3\ttab\\there\\nnewline and back\\\\slash\t-2.25\tf\n" in out.read_text()
    assert "1\tplain\t1.5\t\\N\n" in out.read_text()
    assert _rows(conn, "from_psql_text") == ROWS


@pytest.mark.parametrize(
    ("options", "header"),
    [
        ("", None),
        ("(FORMAT csv, HEADER)", "id,label,score,flag"),
        ("WITH CSV HEADER DELIMITER ';'", "id;label;score;flag"),
    ],
)
def test_psycopg_copy_out_and_back_in(
    conn: psycopg.Connection[tuple[object, ...]], options: str, header: str | None
) -> None:
    with conn.cursor() as cur:
        with cur.copy(f"COPY src TO STDOUT {options}") as copy:
            data = b"".join(bytes(chunk) for chunk in copy)
        assert cur.rowcount == 4
    if header is not None:
        assert data.decode().splitlines()[0] == header
    _fresh(conn, "from_psycopg")
    with conn.cursor() as cur:
        with cur.copy(f"COPY from_psycopg FROM STDIN {options}") as copy:
            copy.write(data)
        assert cur.rowcount == 4
    assert _rows(conn, "from_psycopg") == ROWS


def test_psycopg_rows_in_with_a_column_list_and_a_query_out(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    _fresh(conn, "some_columns")
    with conn.cursor() as cur, cur.copy("COPY some_columns (label, id) FROM STDIN") as copy:
        for label, ident in [("a\tb", 10), (None, 11)]:
            copy.write_row((label, ident))
    assert _rows(conn, "some_columns") == [(10, "a\tb", None, None), (11, None, None, None)]
    with (
        conn.cursor() as cur,
        cur.copy("COPY (SELECT id, label FROM src WHERE id < 3 ORDER BY id) TO STDOUT (FORMAT csv)") as copy,
    ):
        assert b"".join(bytes(c) for c in copy) == b'1,plain\n2,"comma, and ""quotes"""\n'


def test_copy_fail_inserts_nothing(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    _fresh(conn, "failed_copy")
    big = b"".join(b"%d\tx\t1\tt\n" % i for i in range(200_000))  # more than one insert batch before the failure
    # psycopg sends CopyFail and re-raises the client's own error
    with pytest.raises(RuntimeError), conn.cursor() as cur, cur.copy("COPY failed_copy FROM STDIN") as copy:
        copy.write(big)
        raise RuntimeError("the client gives up")
    assert _rows(conn, "failed_copy") == []
    bad = pytest.raises(psycopg.errors.InvalidTextRepresentation)  # bad data: an error, and nothing inserted
    with bad, conn.cursor() as cur, cur.copy("COPY failed_copy FROM STDIN") as copy:
        copy.write(big + b"oops\tx\t1\tt\n")
    assert _rows(conn, "failed_copy") == []
    assert conn.execute("SELECT 1").fetchone() == (1,)


def test_copy_to_or_from_a_file_is_refused(conn: psycopg.Connection[tuple[object, ...]], tmp_path: Path) -> None:
    target = tmp_path / "leak.csv"
    with pytest.raises(psycopg.errors.InsufficientPrivilege, match="pg_write_server_files"):
        conn.execute(f"COPY src TO '{target}' WITH CSV")
    target.write_text("9,x,1,t\n")
    with pytest.raises(psycopg.errors.InsufficientPrivilege, match="pg_read_server_files"):
        conn.execute(f"COPY src FROM '{target}' WITH CSV")
    with pytest.raises(psycopg.errors.SyntaxError):  # DuckDB has no COPY ... PROGRAM
        conn.execute("COPY src TO PROGRAM 'cat > /dev/null'")
    assert target.read_text() == "9,x,1,t\n"
    assert len(_rows(conn, "src")) == 4


def test_copy_in_does_not_block_other_sessions(dsn: str, conn: psycopg.Connection[tuple[object, ...]]) -> None:
    _fresh(conn, "slow_copy")
    with psycopg.connect(dsn, autocommit=True) as other:
        with conn.cursor() as cur, cur.copy("COPY slow_copy FROM STDIN (FORMAT csv)") as copy:
            copy.write(b"1,a,1,t\n")
            assert other.execute("SELECT count(*) FROM src").fetchone() == (4,)
            assert other.execute("SELECT count(*) FROM slow_copy").fetchone() == (0,)  # not committed yet
            copy.write(b"2,b,2,f\n")
        assert other.execute("SELECT count(*) FROM slow_copy").fetchone() == (2,)


def test_multi_statement_query_is_one_transaction(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    _fresh(conn, "atomic", "id INTEGER")
    with pytest.raises(psycopg.errors.UndefinedTable):
        conn.execute(
            "INSERT INTO atomic VALUES (1); INSERT INTO no_such_table VALUES (2); INSERT INTO atomic VALUES (3)"
        )
    assert _rows(conn, "atomic") == []
    with pytest.raises(psycopg.errors.DivisionByZero):
        conn.execute("INSERT INTO atomic VALUES (1); SELECT 1 / 0; INSERT INTO atomic VALUES (3)")
    assert _rows(conn, "atomic") == []
    # The client's own COMMIT is honoured, as PostgreSQL does: what it committed stays, the rest is one transaction.
    with pytest.raises(psycopg.errors.UndefinedTable):
        conn.execute(
            "INSERT INTO atomic VALUES (1); COMMIT; INSERT INTO atomic VALUES (2); SELECT * FROM no_such_table"
        )
    assert [r[0] for r in _rows(conn, "atomic")] == [1]
    conn.execute("INSERT INTO atomic VALUES (5); INSERT INTO atomic VALUES (6)")
    assert [r[0] for r in _rows(conn, "atomic")] == [1, 5, 6]


def test_client_begin_inside_a_multi_statement_query_opens_its_block(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        _fresh(conn, "explicit", "id INTEGER")
        conn.execute("INSERT INTO explicit VALUES (1); BEGIN; INSERT INTO explicit VALUES (2)")
        assert conn.info.transaction_status == psycopg.pq.TransactionStatus.INTRANS
        conn.execute("ROLLBACK")
        assert _rows(conn, "explicit") == []


def test_a_long_read_does_not_block_another_sessions_read(dsn: str, proxy: ProxyServer) -> None:
    long_read = "SELECT sum(i % 7) FROM range(1000000000000) t(i)"  # runs until cancelled
    outcome: list[BaseException] = []
    with psycopg.connect(dsn, autocommit=True) as slow, psycopg.connect(dsn, autocommit=True) as fast:
        # Were reads serialised, the fast one would wait for this cancel: a failure, not a hang.
        breaker = threading.Timer(60, slow.cancel_safe)
        before = int(str(proxy.metrics.snapshot()["queries"]))

        def read() -> None:
            try:
                slow.execute(long_read)
            except psycopg.Error as exc:
                outcome.append(exc)

        reader = threading.Thread(target=read)
        reader.start()
        breaker.start()
        while int(str(proxy.metrics.snapshot()["queries"])) == before:  # the long read has been submitted
            threading.Event().wait(0.01)
        assert fast.execute("SELECT count(*) FROM src").fetchone() == (4,)
        assert not breaker.finished.is_set()  # the fast read did not wait for the long one to be stopped
        breaker.cancel()
        slow.cancel_safe()
        reader.join(timeout=60)
    assert len(outcome) == 1 and isinstance(outcome[0], psycopg.errors.QueryCanceled)


def test_copy_statement_parsing() -> None:
    command = parse_copy('COPY "Odd ""name""".t (a, "B") FROM STDIN WITH (FORMAT csv, HEADER true, NULL \'NA\')')
    assert command.table == '"Odd ""name"""."t"' and command.columns == ('"a"', '"B"')
    assert command.format == CopyFormat(csv=True, delimiter=",", null="NA", header=True)
    assert parse_copy("copy (select ')' as x) to stdout").rows_sql == "select ')' as x"
    assert not parse_copy("COPY t TO '/tmp/x'").stdio
    for refused in [
        "COPY t TO STDOUT (FORMAT binary)",
        "COPY t TO STDOUT (FORCE_QUOTE *)",
        "COPY t FROM STDIN (QUOTE '|')",
    ]:
        with pytest.raises(Exception, match=r"not supported|only in CSV"):
            parse_copy(refused)


@pytest.mark.parametrize("csv", [False, True])
def test_rows_written_are_read_back_alike(csv: bool) -> None:
    spec = CopyFormat(csv=True, delimiter=",", null="") if csv else CopyFormat()
    cells: list[list[bytes | None]] = [
        [b"a,b", None, b"", b'q"uote'],
        [b"line\nbreak", b"back\\slash", b"tab\t", b"\\."],
    ]
    writer = RowWriter(spec)
    data = b"".join(writer.row(row)[5:] for row in cells)  # CopyData bodies
    table, ended = parse_batch(spec, data, 4, first=True)
    assert not ended
    assert table.to_pylist() == [
        {f"c{i}": None if v is None else v.decode() for i, v in enumerate(row)} for row in cells
    ]
