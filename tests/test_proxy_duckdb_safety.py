"""The embedded DuckDB backend, safe by default and speaking PostgreSQL's errors: through psycopg 3 and psql."""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import socket
import struct
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import duckdb
import psycopg
import pytest

from rlqopt.server.proxy import ProxyConfig, ProxyServer, running_in_thread, wire
from rlqopt.server.proxy.duckdb.auth import Credential, DuckAuth, verifier

PSQL = Path("/usr/lib/postgresql/15/bin/psql")


@pytest.fixture(scope="module")
def db_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("duck_safety") / "safe.duckdb"
    with duckdb.connect(str(path)) as conn:
        conn.execute("""
            CREATE TABLE title (id INTEGER PRIMARY KEY, title VARCHAR, n INTEGER);
            CREATE TABLE aka_title (id INTEGER, movie_id INTEGER, title VARCHAR);
            INSERT INTO title VALUES (1, 'Alpha', 0), (2, 'Beta', 4);
            INSERT INTO aka_title VALUES (10, 1, 'A'), (11, 2, 'B'), (12, 2, 'Bb');
        """)
    return path


@pytest.fixture(scope="module")
def proxy(db_path: Path) -> Iterator[ProxyServer]:
    """Two logins: alice with a password, bob with a SCRAM verifier (no plaintext configured)."""
    users = {"alice": Credential.from_password("alice-pw"), "bob": Credential.parse(verifier("bob-pw"))}
    config = ProxyConfig(backend="duckdb", duckdb_path=db_path, listen_port=0, duck_auth=DuckAuth(users))
    with running_in_thread(ProxyServer(config)) as server:
        yield server


def _dsn(proxy: ProxyServer, user: str = "alice", password: str | None = "alice-pw") -> str:
    dsn = f"host=127.0.0.1 port={proxy.port} dbname=safe user={user}"
    return dsn if password is None else f"{dsn} password={password}"


@pytest.fixture
def conn(proxy: ProxyServer) -> Iterator[psycopg.Connection[tuple[object, ...]]]:
    with psycopg.connect(_dsn(proxy), autocommit=True) as connection:
        yield connection


# -- authentication ----------------------------------------------------------------


def test_password_and_verifier_logins_work(proxy: ProxyServer) -> None:
    for user, password in (("alice", "alice-pw"), ("bob", "bob-pw")):
        with psycopg.connect(_dsn(proxy, user, password)) as conn:
            assert conn.execute("SELECT 41 + 1").fetchone() == (42,)
            assert conn.info.parameter_status("session_authorization") == user


@pytest.mark.parametrize(("user", "password"), [("alice", "wrong"), ("bob", "alice-pw"), ("nobody", "alice-pw")])
def test_wrong_password_or_unknown_user_is_refused_with_28P01(proxy: ProxyServer, user: str, password: str) -> None:
    with pytest.raises(psycopg.OperationalError) as caught:
        psycopg.connect(_dsn(proxy, user, password))
    assert f'password authentication failed for user "{user}"' in str(caught.value)  # same text: no user probing


def _scram_login(
    port: int, user: str, password: str, seen: list[dict[str, str]] | None = None
) -> dict[str, str] | None:
    """A SCRAM-SHA-256 client on a raw socket (libpq hides a login failure's SQLSTATE): the ErrorResponse's
    fields, or None when the server answered AuthenticationOk after verifying itself."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        stream = sock.makefile("rb")

        def message() -> tuple[bytes, bytes]:
            kind, length = struct.unpack("!cI", stream.read(5))
            return kind, stream.read(length - 4)

        sock.sendall(wire.startup_message({"user": user, "database": "safe"}))
        kind, body = message()
        assert kind == b"R" and body[:4] == struct.pack("!I", 10) and b"SCRAM-SHA-256\0" in body
        first_bare = "n=,r=clientnonce123"
        first = ("n,," + first_bare).encode()
        sock.sendall(wire.message(b"p", b"SCRAM-SHA-256\0" + struct.pack("!I", len(first)) + first))
        kind, body = message()
        assert kind == b"R" and body[:4] == struct.pack("!I", 11)
        server_first = body[4:].decode()
        attrs = dict(part.split("=", 1) for part in server_first.split(","))
        assert attrs["r"].startswith("clientnonce123")
        if seen is not None:
            seen.append(attrs)
        salted = hashlib.pbkdf2_hmac("sha256", password.encode(), base64.b64decode(attrs["s"]), int(attrs["i"]))
        client_key = hmac.digest(salted, b"Client Key", "sha256")
        without_proof = f"c=biws,r={attrs['r']}"
        auth_message = f"{first_bare},{server_first},{without_proof}".encode()
        signature = hmac.digest(hashlib.sha256(client_key).digest(), auth_message, "sha256")
        proof = base64.b64encode(bytes(a ^ b for a, b in zip(client_key, signature, strict=True))).decode()
        sock.sendall(wire.message(b"p", f"{without_proof},p={proof}".encode()))
        kind, body = message()
        if kind == b"E":
            return wire.error_fields(body)
        server_key = hmac.digest(salted, b"Server Key", "sha256")
        expected = base64.b64encode(hmac.digest(server_key, auth_message, "sha256")).decode()
        assert kind == b"R" and body[4:].decode() == f"v={expected}"  # the server knows the verifier too
        assert message() == (b"R", struct.pack("!I", 0))
        return None


def test_raw_scram_exchange_and_28P01(proxy: ProxyServer) -> None:
    assert _scram_login(proxy.port, "alice", "alice-pw") is None
    for user in ("alice", "nobody"):
        refused = _scram_login(proxy.port, user, "wrong")
        assert refused is not None and refused["C"] == "28P01" and refused["S"] == "FATAL"


def test_an_unknown_user_sees_a_stable_salt_as_a_real_user_does(proxy: ProxyServer) -> None:
    """A fresh salt per attempt for unknown names only would tell which user names exist."""
    seen: list[dict[str, str]] = []
    for user in ("nobody", "nobody", "alice", "alice"):
        _scram_login(proxy.port, user, "wrong", seen)
    nobody, again, alice, alice_again = seen
    assert (nobody["s"], nobody["i"]) == (again["s"], again["i"])
    assert (alice["s"], alice["i"]) == (alice_again["s"], alice_again["i"])
    assert nobody["s"] != alice["s"]


def test_no_password_is_refused(proxy: ProxyServer) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PGPASSWORD"}
    run = subprocess.run(
        [str(PSQL), "-X", "-w", "-d", _dsn(proxy, password=None), "-c", "SELECT 1"],
        capture_output=True, text=True, timeout=30, env={**env, "PGPASSFILE": "/nonexistent"},
    )  # fmt: skip
    assert run.returncode != 0 and "no password supplied" in run.stderr
    with pytest.raises(psycopg.OperationalError, match="no password supplied"):
        psycopg.connect(_dsn(proxy, password=None), passfile="/nonexistent")


def test_psql_logs_in_with_scram_and_queries(proxy: ProxyServer) -> None:
    run = subprocess.run(
        [str(PSQL), "-X", "-At", "-d", _dsn(proxy, "bob", None), "-c", "SELECT title FROM title ORDER BY id"],
        capture_output=True, text=True, timeout=30, env={**os.environ, "PGPASSWORD": "bob-pw"},
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["Alpha", "Beta"]


def test_trust_only_on_loopback_and_only_when_asked(db_path: Path) -> None:
    for host in ("0.0.0.0", "192.0.2.1", "", "db.example.com"):
        with pytest.raises(ValueError, match="only allowed on a loopback address"):
            ProxyConfig(backend="duckdb", duckdb_path=db_path, listen_host=host, duck_auth=DuckAuth(trust=True))
    with pytest.raises(ValueError, match="no logins"):
        ProxyConfig(backend="duckdb", duckdb_path=db_path)  # neither logins nor trust: nobody could log in
    for host in ("127.0.0.1", "::1", "localhost"):
        ProxyConfig(backend="duckdb", duckdb_path=db_path, listen_host=host, duck_auth=DuckAuth(trust=True))


def test_trust_on_a_non_loopback_host_refused_by_the_command(db_path: Path, tmp_path: Path) -> None:
    """`rlqopt proxy` exits with the reason before it listens."""
    env = {**os.environ, "RLQOPT_DUCK_TRUST": "true", "RLQOPT_JOBS_DSN": "postgresql://nobody@127.0.0.1:1/none"}
    run = subprocess.run(
        [sys.executable, "-m", "rlqopt.server.commands.proxy", "--backend", "duckdb", "--database", str(db_path),
         "--host", "0.0.0.0", "--port", "0", "--no-intercept"],
        capture_output=True, text=True, timeout=60, env=env, cwd=Path(__file__).resolve().parent.parent,
    )  # fmt: skip
    assert run.returncode != 0
    assert "only allowed on a loopback address" in run.stdout + run.stderr


def test_users_setting_is_parsed() -> None:
    auth = DuckAuth.from_text(f"alice:pa:ss, bob:{verifier('x')}")  # a password may hold a colon
    assert sorted(auth.users) == ["alice", "bob"] and not auth.trust
    assert auth.users["alice"] == Credential.from_password("pa:ss", salt=auth.users["alice"].salt)
    for bad in ("alice", "alice:", ":pw", "bob:SCRAM-SHA-256$4096:bad$x:y"):
        with pytest.raises(ValueError):
            DuckAuth.from_text(bad)


def test_verifier_round_trips() -> None:
    salt = bytes(range(16))
    ours = verifier("pencil", salt=salt, iterations=4096)
    assert ours.startswith("SCRAM-SHA-256$4096:AAECAwQFBgcICQoLDA0ODw==$")
    assert Credential.parse(ours) == Credential.from_password("pencil", salt=salt)


# -- external access -------------------------------------------------------------------


@pytest.mark.parametrize(
    "sql",
    [
        "SELECT * FROM read_text('/etc/hostname')",
        "SELECT * FROM read_csv('/etc/passwd')",
        "SELECT * FROM glob('/etc/*')",
        "ATTACH '/tmp/rlqopt-attack.duckdb' AS other",
    ],
)
def test_file_read_refused(conn: psycopg.Connection[tuple[object, ...]], sql: str) -> None:
    with pytest.raises(psycopg.errors.InsufficientPrivilege, match="disabled by configuration"):
        conn.execute(sql)


def test_file_write_refused(conn: psycopg.Connection[tuple[object, ...]], tmp_path: Path) -> None:
    target = tmp_path / "leak.csv"
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        conn.execute(f"COPY title TO '{target}'")
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        conn.execute(f"EXPORT DATABASE '{tmp_path / 'dump'}'")
    assert not target.exists() and not (tmp_path / "dump").exists()


@pytest.mark.parametrize("sql", ["INSTALL httpfs", "LOAD httpfs", "INSTALL '/tmp/evil.duckdb_extension'"])
def test_extension_install_and_load_refused(conn: psycopg.Connection[tuple[object, ...]], sql: str) -> None:
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        conn.execute(sql)


@pytest.mark.parametrize(
    "sql",
    [
        "SET enable_external_access = true",
        "SET GLOBAL threads = 1",
        "SET threads TO 1",
        "RESET ieee_floating_point_ops",
        "SET disabled_optimizers = 'join_order'",
        "PRAGMA threads = 1",
        "PRAGMA disable_optimizer",
        "SET log_query_path = '/tmp/rlqopt-log'",
    ],
)
def test_global_configuration_is_locked(conn: psycopg.Connection[tuple[object, ...]], sql: str) -> None:
    with pytest.raises(psycopg.errors.InsufficientPrivilege, match="permission denied to set parameter"):
        conn.execute(sql)
    assert conn.execute("SELECT current_setting('enable_external_access')").fetchone() == (False,)


def test_session_settings_stay_settable(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    conn.execute("SET search_path = 'main'")
    conn.execute("SET TimeZone = 'UTC'")
    assert conn.execute("PRAGMA table_info('title')").fetchall()[0][1] == "id"


# -- SQL dialect and errors ---------------------------------------------------------------


def test_reserved_word_alias_is_translated(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    sql = (
        "SELECT t.title, count(*) FROM aka_title at, title t WHERE at.movie_id = t.id "
        "GROUP BY t.title ORDER BY t.title"
    )
    assert conn.execute(sql).fetchall() == [("Alpha", 1), ("Beta", 2)]
    prepared = sql.replace("GROUP BY", "AND at.id > %s GROUP BY")
    for _ in range(3):  # the extended protocol, and the translation's cache
        assert conn.execute(prepared, (10,), prepare=True).fetchall() == [("Beta", 2)]


def test_postgres_casts_and_functions(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    row = conn.execute(
        "SELECT '7'::int4 + 1, substring('abcdef' from 2 for 3), position('c' in 'abc'), "
        "to_char(DATE '2024-03-05', 'YYYY-MM-DD')"
    ).fetchone()
    assert row == (8, "bcd", 3, "2024-03-05")


def test_untranslated_statements_keep_their_results(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    """DuckDB runs these as they are, so no translation touches them: `/` stays DuckDB's (7 / 2 = 3.5)."""
    assert conn.execute("SELECT 7 / 2, 7 // 2").fetchone() == (3.5, 3)


@pytest.mark.parametrize(
    ("sql", "error"),
    [
        ("SELECT 1/0", psycopg.errors.DivisionByZero),
        ("SELECT 1.0/0", psycopg.errors.DivisionByZero),
        ("SELECT 1::double / 0.0", psycopg.errors.DivisionByZero),
        ("SELECT id / n FROM title", psycopg.errors.DivisionByZero),
        ("SELECT 5 % 0", psycopg.errors.DivisionByZero),
        ("SELECT * FROM no_such_table", psycopg.errors.UndefinedTable),
        ("SELECT no_such_column FROM title", psycopg.errors.UndefinedColumn),
        ("SELEC 1", psycopg.errors.SyntaxError),
        ("INSERT INTO title VALUES (1, 'again', 1)", psycopg.errors.UniqueViolation),
        ("SELECT no_such_function(1)", psycopg.errors.UndefinedFunction),
        ("SELECT 'abc'::int", psycopg.errors.InvalidTextRepresentation),
        ("SELECT 300::tinyint", psycopg.errors.NumericValueOutOfRange),
    ],
)
def test_errors_carry_postgresql_sqlstates(
    conn: psycopg.Connection[tuple[object, ...]], sql: str, error: type[psycopg.Error]
) -> None:
    with pytest.raises(error):
        conn.execute(sql)
    with pytest.raises(error):  # the extended protocol too
        conn.execute(sql, prepare=True)
    assert conn.execute("SELECT 1").fetchone() == (1,)  # the session goes on


def test_division_by_zero_message_as_postgresql(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    with pytest.raises(psycopg.errors.DivisionByZero) as caught:
        conn.execute("SELECT 1/0")
    assert caught.value.diag.message_primary == "division by zero"


def test_cancelled_statement_is_57014(conn: psycopg.Connection[tuple[object, ...]]) -> None:
    conn.execute("SET statement_timeout = 50")
    with pytest.raises(psycopg.errors.QueryCanceled):
        conn.execute("SELECT count(*) FROM range(100000000000) a")
    conn.execute("RESET statement_timeout")


def test_psql_prints_postgresql_errors(proxy: ProxyServer) -> None:
    run = subprocess.run(
        [str(PSQL), "-X", "-d", _dsn(proxy, password=None), "-v", "VERBOSITY=verbose",
         "-c", "SELECT 1/0", "-c", "SELECT * FROM aka_title at WHERE at.id = 10", "-c", "SELECT * FROM nope"],
        capture_output=True, text=True, timeout=30, env={**os.environ, "PGPASSWORD": "alice-pw"},
    )  # fmt: skip
    assert "ERROR:  22012: division by zero" in run.stderr
    assert "ERROR:  42P01:" in run.stderr
    assert "10 |        1 | A" in run.stdout  # the alias `at`, translated


def test_the_printed_psql_line_names_a_user_that_can_log_in() -> None:
    from rlqopt.server.commands.duck_logins import DuckLogins, psql_line
    from rlqopt.server.proxy.duckdb.auth import DuckAuth

    configured = DuckLogins(DuckAuth.from_text("alice:alice-pw"), None)
    assert psql_line("127.0.0.1", 6432, configured) == "psql -h 127.0.0.1 -p 6432 -U alice"
    generated = DuckLogins(DuckAuth.from_text("postgres:s3cret"), "s3cret")
    assert psql_line("127.0.0.1", 6432, generated) == "PGPASSWORD=s3cret psql -h 127.0.0.1 -p 6432 -U postgres"
