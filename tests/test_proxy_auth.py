"""Authentication is relayed, never terminated by the proxy: SCRAM-SHA-256 and md5 against a server that demands them.

The shared test server trusts local connections, so this module starts its own
throwaway cluster whose pg_hba.conf requires passwords.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import psycopg
import pytest

from rlqopt.server.proxy import ProxyConfig, ProxyServer, running_in_thread

PG_BIN = Path("/usr/lib/postgresql/15/bin")
_HBA = """\
local all all trust
host all md5_user 127.0.0.1/32 md5
host all all 127.0.0.1/32 scram-sha-256
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def password_server() -> Iterator[int]:
    if not (PG_BIN / "initdb").exists():
        pytest.skip(f"initdb not found in {PG_BIN}: cannot start a cluster that requires passwords")
    root = Path(tempfile.mkdtemp(prefix="rlqopt-pgauth-"))  # outside pytest's root-only tmp tree
    data, port = root / "data", _free_port()
    user = ["-u", "postgres"] if shutil.which("runuser") and _is_root() else []
    if user:
        shutil.chown(root, "postgres")
    run = _as_postgres if user else subprocess.run
    run([str(PG_BIN / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "-N"], check=True)
    (data / "pg_hba.conf").write_text(_HBA)
    opts = f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off"
    run([str(PG_BIN / "pg_ctl"), "-D", str(data), "-o", opts, "-w", "-l", str(root / "log"), "start"], check=True)
    try:
        with psycopg.connect(host=str(root), port=port, user="postgres", dbname="postgres", autocommit=True) as conn:
            conn.execute("CREATE ROLE scram_user LOGIN PASSWORD 'scram-secret'")
            conn.execute("SET password_encryption = 'md5'")
            conn.execute("CREATE ROLE md5_user LOGIN PASSWORD 'md5-secret'")
            stored = dict(
                conn.execute("SELECT rolname, left(rolpassword, 13) FROM pg_authid WHERE rolname LIKE '%_user'")
            )
        assert stored["scram_user"] == "SCRAM-SHA-256" and stored["md5_user"].startswith("md5")
        yield port
    finally:
        run([str(PG_BIN / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"], check=False)
        shutil.rmtree(root, ignore_errors=True)


def _is_root() -> bool:
    import os

    return os.geteuid() == 0


def _as_postgres(cmd: list[str], check: bool) -> subprocess.CompletedProcess[bytes]:
    """initdb and postgres refuse to run as root, so run them as the postgres user."""
    return subprocess.run(["runuser", "-u", "postgres", "--", *cmd], check=check, capture_output=True)


@pytest.fixture(scope="module")
def proxy_port(password_server: int) -> Iterator[int]:
    config = ProxyConfig(listen_port=0, upstream_port=password_server)
    with running_in_thread(ProxyServer(config)) as server:
        yield server.port


@pytest.mark.parametrize(("user", "password"), [("scram_user", "scram-secret"), ("md5_user", "md5-secret")])
def test_password_auth_is_relayed(proxy_port: int, user: str, password: str) -> None:
    kw = {"host": "127.0.0.1", "user": user, "dbname": "postgres"}
    with pytest.raises(psycopg.OperationalError, match="no password supplied"):
        psycopg.connect(port=proxy_port, **kw)  # the server asked for one, through the proxy
    with psycopg.connect(port=proxy_port, password=password, **kw) as conn:
        assert conn.execute("SELECT current_user, 40 + 2").fetchone() == (user, 42)


@pytest.mark.parametrize("user", ["scram_user", "md5_user"])
def test_wrong_password_is_refused_by_the_server(proxy_port: int, user: str) -> None:
    with pytest.raises(psycopg.OperationalError, match="password authentication failed"):
        psycopg.connect(host="127.0.0.1", port=proxy_port, user=user, dbname="postgres", password="wrong")
