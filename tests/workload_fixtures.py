"""Session fixtures with workloads loaded into live engines: TPC-H sf 0.01 and the synthetic IMDB.

Data files are generated once per session (under tmp_path_factory) and loaded into both engines.
Each PostgreSQL fixture gets its own freshly created database, dropped at the end, so table names
never collide with another fixture's or another session's; each DuckDB fixture its own file.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.workloads import tpch
from rlqopt.workloads.imdb import synth
from rlqopt.workloads.loading import LoadReport

Loader = Callable[..., LoadReport]

IMDB_SEED = 0
IMDB_SF = 0.01
IMDB_SMALL_SF = 0.005
TPCH_SF = 0.01


@contextmanager
def _postgres_with(server_dsn: str, prefix: str, files: dict[str, Path], loader: Loader) -> Iterator[PostgresConnector]:
    with scratch_database(server_dsn, prefix) as dsn:
        conn = PostgresConnector(dsn)
        try:
            loader(conn, files, show_progress=False)
            yield conn
        finally:
            conn.close()


@contextmanager
def _duckdb_with(path: Path, files: dict[str, Path], loader: Loader) -> Iterator[DuckDBConnector]:
    conn = DuckDBConnector(path)
    try:
        loader(conn, files, show_progress=False)
        yield conn
    finally:
        conn.close()


# -- data files ---------------------------------------------------------------


@pytest.fixture(scope="session")
def tpch_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return tpch.generate(TPCH_SF, tmp_path_factory.mktemp("tpch"), show_progress=False)


@pytest.fixture(scope="session")
def imdb_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return synth.generate_files(IMDB_SF, IMDB_SEED, tmp_path_factory.mktemp("imdb"), show_progress=False)


@pytest.fixture(scope="session")
def imdb_small_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return synth.generate_files(IMDB_SMALL_SF, IMDB_SEED, tmp_path_factory.mktemp("imdb_small"), show_progress=False)


# -- loaded engines -----------------------------------------------------------


@pytest.fixture(scope="session")
def tpch_duck(tpch_files: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[DuckDBConnector]:
    with _duckdb_with(tmp_path_factory.mktemp("tpch_duck") / "tpch.duckdb", tpch_files, tpch.load_tpch) as conn:
        yield conn


@pytest.fixture(scope="session")
def tpch_pg(tpch_files: dict[str, Path], pg_server_dsn: str) -> Iterator[PostgresConnector]:
    with _postgres_with(pg_server_dsn, "tpch", tpch_files, tpch.load_tpch) as conn:
        yield conn


@pytest.fixture(scope="session")
def imdb_duck(imdb_files: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[DuckDBConnector]:
    with _duckdb_with(tmp_path_factory.mktemp("imdb_duck") / "imdb.duckdb", imdb_files, synth.load_imdb_synth) as conn:
        yield conn


@pytest.fixture(scope="session")
def imdb_pg(imdb_files: dict[str, Path], pg_server_dsn: str) -> Iterator[PostgresConnector]:
    with _postgres_with(pg_server_dsn, "imdb", imdb_files, synth.load_imdb_synth) as conn:
        yield conn


@pytest.fixture(scope="session")
def imdb_small_duck(
    imdb_small_files: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> Iterator[DuckDBConnector]:
    with _duckdb_with(
        tmp_path_factory.mktemp("imdb_small_duck") / "imdb.duckdb", imdb_small_files, synth.load_imdb_synth
    ) as conn:
        yield conn


@pytest.fixture(scope="session")
def imdb_small_pg(imdb_small_files: dict[str, Path], pg_server_dsn: str) -> Iterator[PostgresConnector]:
    with _postgres_with(pg_server_dsn, "imdb_small", imdb_small_files, synth.load_imdb_synth) as conn:
        yield conn
