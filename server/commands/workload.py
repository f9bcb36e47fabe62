"""`rlqopt workload …`: generate and load TPC-H and IMDB data, emit TPC-H queries, refresh the JOB files.

`workloads` is imported inside each command (the harness may depend on it; the server must not).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.table import Table

from rlqopt.connectors import Connector, ConnectorError, Settings
from rlqopt.connectors.base import Dialect
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.server.commands.errors import cli_error

if TYPE_CHECKING:
    from rlqopt.workloads.loading import LoadReport

app = typer.Typer(help="Workloads: TPC-H and IMDB data, TPC-H query streams, JOB splits.", no_args_is_help=True)
console = Console(stderr=True)

EngineOpt = Annotated[str, typer.Option(help="duckdb or postgres.")]
DatabaseOpt = Annotated[Path | None, typer.Option(help="DuckDB file to load into (default: RLQOPT_DUCKDB_PATH).")]
DsnOpt = Annotated[str | None, typer.Option(help="PostgreSQL DSN to load into (default: RLQOPT_PG_DSN).")]
DataDirOpt = Annotated[
    Path | None, typer.Option(help="Where generated Parquet files are cached (default: RLQOPT_DATA_DIR).")
]


def _connect(engine: str, database: Path | None, dsn: str | None) -> Connector:
    settings = Settings()
    if engine == "duckdb":
        path = Path(database or settings.duckdb_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        return DuckDBConnector(path)
    if engine == "postgres":
        return PostgresConnector(dsn or settings.pg_dsn, connect_timeout_s=settings.connect_timeout_s)
    raise ConnectorError(f"unknown engine {engine!r}: expected duckdb or postgres")


def _load_into(
    engine: str, database: Path | None, dsn: str | None, load: Callable[[Connector], LoadReport]
) -> LoadReport:
    """Run one loader on a connection that is closed however the load ends."""
    conn = _connect(engine, database, dsn)
    try:
        return load(conn)
    finally:
        conn.close()


def _cache_dir(sf: float, data_dir: Path | None, name: str) -> Path:
    """Where generated files for scale `sf` are cached; rejects a scale that is not positive."""
    if not sf > 0:
        raise ValueError(f"--sf must be > 0, got {sf}")
    return (data_dir or Settings().data_dir) / name


def _report(title: str, rows: dict[str, int], seconds: float) -> None:
    table = Table("table", "rows", title=title)
    for name, n in rows.items():
        table.add_row(name, f"{n:,}")
    console.print(table)
    console.print(f"loaded {sum(rows.values()):,} rows in {seconds:.1f} s")


def _sf_label(sf: float) -> str:
    return f"{sf:g}".replace(".", "_")


@app.command("tpch-data")
def tpch_data(
    sf: Annotated[float, typer.Option(help="TPC-H scale factor (1 = 1 GB).")] = 0.1,
    engine: EngineOpt = "duckdb",
    database: DatabaseOpt = None,
    dsn: DsnOpt = None,
    data_dir: DataDirOpt = None,
) -> None:
    """Generate TPC-H with tpchgen-cli and load it with keys, indexes and ANALYZE."""
    from rlqopt.workloads import tpch

    try:
        files = tpch.generate(sf, _cache_dir(sf, data_dir, f"tpch-sf{_sf_label(sf)}"))
        report = _load_into(engine, database, dsn, lambda conn: tpch.load_tpch(conn, files))
    except (ConnectorError, ValueError) as exc:
        raise cli_error(console, exc) from None
    _report(f"TPC-H sf={sf:g} on {engine}", report.rows, report.total_seconds)


@app.command("tpch")
def tpch_queries(
    queries: Annotated[int, typer.Option(help="How many queries to emit (cycling through the templates).")] = 22,
    seed: Annotated[int, typer.Option(help="Seed of the parameter stream.")] = 1,
    sf: Annotated[float, typer.Option(help="Scale factor the queries are for (sets Q11's FRACTION).")] = 1.0,
    dialect: Annotated[str, typer.Option(help="postgres or duckdb.")] = "postgres",
    templates: Annotated[str | None, typer.Option(help="Comma-separated template numbers (default: all 22).")] = None,
    validation: Annotated[bool, typer.Option(help="Emit the 22 validation queries instead.")] = False,
    output: Annotated[Path | None, typer.Option(help="Write to this file instead of stdout.")] = None,
) -> None:
    """Emit TPC-H queries with parameters drawn by the specification's substitution rules."""
    from rlqopt.workloads import tpch

    try:
        if dialect not in ("postgres", "duckdb"):
            raise ValueError(f"--dialect must be postgres or duckdb, got {dialect!r}")
        target: Dialect = "duckdb" if dialect == "duckdb" else "postgres"
        chosen = tpch.TEMPLATE_IDS
        if templates:
            try:
                chosen = tuple(int(t) for t in templates.split(","))
            except ValueError:
                raise ValueError(f"--templates must be comma-separated numbers, got {templates!r}") from None
        if validation:
            stream = [
                tpch.TpchQuery(n, tpch.validation(n, sf), sql) for n, sql in tpch.validation_queries(target, sf).items()
            ]
        else:
            stream = list(tpch.generate_queries(queries, seed, sf=sf, dialect=target, templates_used=chosen))
    except (ValueError, tpch.ParameterError) as exc:
        raise cli_error(console, exc) from None
    out = output.open("w") if output else sys.stdout
    try:
        for i, q in enumerate(stream):
            params = ", ".join(f"{k}={v}" for k, v in q.params.items())
            out.write(f"-- query {i} template {q.template}: {params}\n{q.sql};\n\n")
    finally:
        if output:
            out.close()
    if output:
        console.print(f"wrote {len(stream)} queries to {output}")


@app.command("imdb-synth")
def imdb_synth(
    sf: Annotated[float, typer.Option(help="Scale relative to the real IMDB (cast_info is ~36M rows at 1).")] = 0.01,
    seed: Annotated[int, typer.Option(help="Generator seed; the same seed gives identical data.")] = 0,
    engine: EngineOpt = "duckdb",
    database: DatabaseOpt = None,
    dsn: DsnOpt = None,
    data_dir: DataDirOpt = None,
) -> None:
    """Generate the synthetic IMDB (the JOB schema) and load it with keys, indexes and ANALYZE."""
    from rlqopt.workloads.imdb import synth

    try:
        files = synth.generate_files(sf, seed, _cache_dir(sf, data_dir, f"imdb-synth-sf{_sf_label(sf)}-seed{seed}"))
        report = _load_into(engine, database, dsn, lambda conn: synth.load_imdb_synth(conn, files))
    except (ConnectorError, ValueError) as exc:
        raise cli_error(console, exc) from None
    _report(f"synthetic IMDB sf={sf:g} seed={seed} on {engine}", report.rows, report.total_seconds)


@app.command("imdb-real")
def imdb_real(
    csv_dir: Annotated[
        Path | None, typer.Option(help="Folder of the JOB CSVs (default: RLQOPT_DATA_DIR/imdb).")
    ] = None,
    engine: EngineOpt = "duckdb",
    database: DatabaseOpt = None,
    dsn: DsnOpt = None,
) -> None:
    """Load the real IMDB CSVs (the May 2013 snapshot JOB was written for)."""
    from rlqopt.workloads.job import imdb_csv

    try:
        imdb_csv.csv_files(csv_dir)  # fail on a missing folder before connecting
        report = _load_into(engine, database, dsn, lambda conn: imdb_csv.load_real_imdb(conn, csv_dir))
    except ConnectorError as exc:
        raise cli_error(console, exc) from None
    _report(f"IMDB on {engine}", report.rows, report.total_seconds)


@app.command("job-splits")
def job_splits(
    job_dir: Annotated[
        Path | None, typer.Option(help="JOB query folder (default: RLQOPT_SHARED_DIR/workloads/job).")
    ] = None,
) -> None:
    """Recompute the committed JOB train/test splits from the query files."""
    from rlqopt.workloads.job import splits

    try:
        path = splits.write_splits(job_dir)
    except ConnectorError as exc:
        raise cli_error(console, exc) from None
    console.print(f"wrote {path}")


@app.command("job-filters")
def job_filters(
    job_dir: Annotated[
        Path | None, typer.Option(help="JOB query folder (default: RLQOPT_SHARED_DIR/workloads/job).")
    ] = None,
) -> None:
    """Re-harvest the JOB string filters the synthetic IMDB generator draws its literals from."""
    from rlqopt.workloads.imdb import harvest
    from rlqopt.workloads.job import load_queries

    try:
        path = harvest.write_filters(load_queries(job_dir))
    except ConnectorError as exc:
        raise cli_error(console, exc) from None
    console.print(f"wrote {path}")


@app.command("generate")
def generate(
    seed: Annotated[
        int, typer.Option(help="Generator seed: the same seed gives the same schema, data and queries.")
    ] = 2,
    scale: Annotated[
        float, typer.Option(help="Table sizes relative to the bench scale (1: up to millions of rows).")
    ] = 1.0,
    engine: EngineOpt = "duckdb",
    database: DatabaseOpt = None,
    dsn: DsnOpt = None,
    out: Annotated[
        Path, typer.Option(help="Where to write the queries (;-separated), for `rlqopt workload import`.")
    ] = Path("generated-queries.sql"),
) -> None:
    """Generate a random user database (mixed-case schema, skewed and correlated data) and its join queries."""
    from rlqopt.workloads.generated import generate_database

    try:
        if not scale > 0:
            raise ValueError(f"--scale must be > 0, got {scale}")
        conn = _connect(engine, database, dsn)
        try:
            generated = generate_database(conn, seed, scale, show_progress=True)
        finally:
            conn.close()
    except (ConnectorError, ValueError) as exc:
        raise cli_error(console, exc) from None
    out.write_text(generated.statements())
    _report(
        f"generated database seed={seed} scale={scale:g} on {engine}", generated.load.rows, generated.load.total_seconds
    )
    console.print(f"wrote {len(generated.queries)} queries to {out} (fingerprint {generated.fingerprint})")
