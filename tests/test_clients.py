"""Real clients, unmodified, through the proxy as shipped, on both backends: the matrix of bench/client_matrix.py.

Each client (pgjdbc, node-postgres, asyncpg, SQLAlchemy 2 on psycopg 3 and psycopg2, psycopg2,
psql, pgbench) runs its checks once per backend, against a proxy started once per backend;
each test is one cell of that row. A client that is not installed fails its cells (`make
clients` installs them all). Every cell must pass on both backends: the embedded DuckDB one
is held to what PostgreSQL does.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from psycopg.conninfo import conninfo_to_dict

from rlqopt.bench.client_matrix import (
    CLIENTS,
    Cell,
    Target,
    Workdir,
    checks_of,
    cpu_probe,
    load_duckdb,
    load_postgres,
    postgres_probe,
    run_client,
)
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.server.proxy import running_in_thread
from rlqopt.server.proxy.build import build_proxy
from rlqopt.server.proxy.duckdb.auth import DuckAuth

USER, PASSWORD = "matrix", "matrix-secret"

def _cases() -> Iterator[object]:
    for backend in ("postgres", "duckdb"):
        for client in CLIENTS:
            for check in checks_of(client):
                yield pytest.param(backend, client, check, id=f"{backend}-{client}-{check}")


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Workdir:
    return Workdir(tmp_path_factory.mktemp("clients"))


@pytest.fixture(scope="module")
def postgres_target(pg_server_dsn: str) -> Iterator[Target]:
    """The proxy as shipped (`build_proxy`'s defaults) in front of PostgreSQL, started once for its cells."""
    with scratch_database(pg_server_dsn, "clients") as dsn:
        load_postgres(dsn)
        info = conninfo_to_dict(dsn)
        server = build_proxy(backend="postgres", upstream_dsn=dsn, listen_host="127.0.0.1", listen_port=0)
        with running_in_thread(server) as proxy:
            user, password = str(info.get("user") or "postgres"), str(info.get("password") or "")
            yield Target("postgres", "127.0.0.1", proxy.port, user, password, str(info["dbname"]), postgres_probe(dsn))


@pytest.fixture(scope="module")
def duckdb_target(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Target]:
    """The proxy as shipped in front of a DuckDB file, with a SCRAM login as `rlqopt serve` requires."""
    path = tmp_path_factory.mktemp("duck") / "matrix.duckdb"
    load_duckdb(path)
    auth = DuckAuth.from_text(f"{USER}:{PASSWORD}")
    server = build_proxy(
        backend="duckdb", upstream_dsn="", listen_host="127.0.0.1", listen_port=0, duckdb_path=path, duck_auth=auth
    )
    with running_in_thread(server) as proxy:
        # The proxy runs in this process, so this process's CPU tells whether DuckDB still runs a statement.
        yield Target("duckdb", "127.0.0.1", proxy.port, USER, PASSWORD, "matrix", cpu_probe(os.getpid()))


@pytest.fixture(scope="module")
def rows() -> dict[tuple[str, str], dict[str, Cell]]:
    """Each (backend, client) row, filled the first time one of its cells runs."""
    return {}


@pytest.mark.parametrize(("backend", "client", "check"), list(_cases()))
def test_client_cell(
    request: pytest.FixtureRequest,
    rows: dict[tuple[str, str], dict[str, Cell]],
    workdir: Workdir,
    backend: str,
    client: str,
    check: str,
) -> None:
    if (backend, client) not in rows:
        target: Target = request.getfixturevalue(f"{backend}_target")  # module-scoped: one proxy per backend
        rows[backend, client] = {cell.check: cell for cell in run_client(client, target, workdir)}
    cell = rows[backend, client][check]
    assert cell.ok, f"{client} {check} on the {backend} backend: {cell.detail}"
