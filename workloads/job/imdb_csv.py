"""Load the real IMDB (the May 2013 CSVs behind JOB: ``<table>.csv``, no header, backslash escapes).

The CSVs are first converted to Parquet with an in-memory DuckDB, which reads their quoting reliably,
so both engines then share the one Parquet loading path.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import duckdb
from rich.progress import track

from rlqopt.connectors.base import ConfigError, Connector
from rlqopt.connectors.quoting import quote_literal
from rlqopt.connectors.settings import Settings
from rlqopt.sql import asset
from rlqopt.workloads.loading import LoadReport, Schema, load

SCHEMA_DIR = asset("job")


def schema() -> Schema:
    return Schema.from_dir(SCHEMA_DIR)


def default_csv_dir() -> Path:
    return Settings().data_dir / "imdb"


def csv_files(directory: Path | None = None) -> dict[str, Path]:
    """Table -> CSV path; every one of the 21 tables must be there."""
    directory = Path(directory) if directory is not None else default_csv_dir()
    if not directory.is_dir():
        raise ConfigError(
            f"IMDB CSV directory not found: {directory} "
            "(put the JOB CSVs in $RLQOPT_DATA_DIR/imdb, set RLQOPT_DATA_DIR, or pass --csv-dir)"
        )
    files = {t: directory / f"{t}.csv" for t in schema().tables}
    missing = [p.name for p in files.values() if not p.is_file()]
    if missing:
        raise ConfigError(f"IMDB CSV directory {directory} lacks {', '.join(missing)}")
    return files


def csv_to_parquet(files: dict[str, Path], out_dir: Path, *, show_progress: bool = True) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    con = duckdb.connect()
    parquet = {}
    try:
        for table, create in track(
            schema().creates.items(), description="IMDB CSV -> Parquet", disable=not show_progress
        ):
            con.execute(create)
            con.execute(f"COPY {table} FROM {quote_literal(str(files[table]))} (FORMAT csv, HEADER false, ESCAPE '\\')")
            parquet[table] = out_dir / f"{table}.parquet"
            con.execute(f"COPY {table} TO {quote_literal(str(parquet[table]))} (FORMAT parquet)")
    finally:
        con.close()
    return parquet


def load_real_imdb(conn: Connector, directory: Path | None = None, *, show_progress: bool = True) -> LoadReport:
    files = csv_files(directory)
    with tempfile.TemporaryDirectory(prefix="rlqopt-imdb-") as tmp:
        parquet = csv_to_parquet(files, Path(tmp), show_progress=show_progress)
        return load(conn, schema(), parquet, show_progress=show_progress)
