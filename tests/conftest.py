"""Fixtures for live engines: a real PostgreSQL and an embedded DuckDB, never mocks.

PostgreSQL comes from, in order: ``RLQOPT_PG_DSN`` (or the default DSN) when
reachable; a throwaway cluster started with pytest-postgresql when ``pg_ctl``
exists; otherwise the tests that need it skip, naming what is missing. Each
test session works in its own freshly created database, so it never touches
the server's existing data.
"""

from __future__ import annotations

import glob
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import psycopg
import pytest
import torch
from hypothesis import settings as hypothesis_settings

from rlqopt.connectors import Settings
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector

pytest_plugins = ["tests.workload_fixtures"]

# The suite must pass on a loaded machine and give the same verdict on every run: no deadlines, and
# examples derived from each test's own name instead of a random seed (a flaky property test would
# otherwise pass or fail by luck). A test's own @settings still sets max_examples and health checks.
hypothesis_settings.register_profile("rlqopt", deadline=None, derandomize=True, print_blob=True)
hypothesis_settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "rlqopt"))

# Learned models must train to the same weights whichever tests ran before: the thread count changes how
# float reductions are split (a toy DQN test passed alone at 2 threads and failed after one that set 1).
torch.set_num_threads(1)
torch.use_deterministic_algorithms(True)


def _reachable(dsn: str) -> bool:
    try:
        psycopg.connect(dsn, connect_timeout=3).close()
        return True
    except psycopg.Error:
        return False


def _pg_ctl() -> str | None:
    found = shutil.which("pg_ctl") or next(
        iter(sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"), reverse=True)), None
    )
    return found


def _as_postgres_user(pg_ctl: str, tmp: Path) -> str:
    """initdb refuses to run as root, so run pg_ctl as the `postgres` OS user through a wrapper."""
    wrapper = tmp / "pg_ctl"
    wrapper.write_text(f'#!/bin/sh\nexec runuser -u postgres -- {pg_ctl} "$@"\n')
    wrapper.chmod(0o755)
    shutil.chown(tmp, user="postgres")
    return str(wrapper)


@pytest.fixture(scope="session")
def pg_server_dsn() -> Iterator[str]:
    """A DSN for a maintenance database on a live server."""
    dsn = os.environ.get("RLQOPT_PG_DSN") or Settings().pg_dsn
    if _reachable(dsn):
        yield dsn
        return
    pg_ctl = _pg_ctl()
    if pg_ctl is None:
        pytest.skip(f"no PostgreSQL: {dsn!r} is unreachable (set RLQOPT_PG_DSN) and pg_ctl is not installed")
    from pytest_postgresql.executors.proc import PostgreSQLExecutor

    tmp = Path(tempfile.mkdtemp(prefix="rlqopt-pg-"))
    if os.geteuid() == 0:
        pg_ctl = _as_postgres_user(pg_ctl, tmp)
    # Each pytest-xdist worker (gw0, gw1, ...) starts its own throwaway cluster: one port each.
    port = 55432 + int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
    executor = PostgreSQLExecutor(
        executable=pg_ctl,
        host="127.0.0.1",
        port=port,
        datadir=str(tmp / "data"),
        unixsocketdir=str(tmp),
        logfile=str(tmp / "pg.log"),
        startparams="-w",
        dbname="postgres",
    )
    try:
        executor.start()
    except Exception as exc:
        pytest.skip(f"no PostgreSQL: {dsn!r} is unreachable and a throwaway cluster failed to start: {exc}")
    try:
        yield f"postgresql://postgres@127.0.0.1:{port}/postgres"
    finally:
        executor.stop()
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(scope="session")
def pg_dsn(pg_server_dsn: str) -> Iterator[str]:
    """A DSN for a database created for this test session and dropped after it."""
    with scratch_database(pg_server_dsn, "test") as dsn:
        yield dsn


@pytest.fixture(scope="session")
def pg(pg_dsn: str) -> Iterator[PostgresConnector]:
    conn = PostgresConnector(pg_dsn)
    yield conn
    conn.close()


@pytest.fixture
def duck() -> Iterator[DuckDBConnector]:
    conn = DuckDBConnector(":memory:")
    yield conn
    conn.close()


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return Settings().shared_dir


@pytest.fixture(scope="session")
def job_dir(shared_dir: Path) -> Path:
    path = shared_dir / "workloads" / "job"
    if not path.is_dir():
        pytest.skip(f"JOB queries not found at {path} (set RLQOPT_SHARED_DIR)")
    return path


@pytest.fixture(scope="session")
def hospital_dir(shared_dir: Path) -> Path:
    path = shared_dir / "datasets" / "hospital"
    if not path.is_dir():
        pytest.skip(f"hospital dataset not found at {path} (set RLQOPT_SHARED_DIR)")
    return path
