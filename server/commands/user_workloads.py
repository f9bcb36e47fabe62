"""`rlqopt workload import|list|show|delete`: the user's own workloads, kept in rlqopt's PostgreSQL tables.

A workload is taken on the configured database (the one its queries run against): import checks every
query against that database's catalog and stores a fingerprint of its schema, so training on it later
refuses a database whose tables changed shape.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Column, Table

from rlqopt.connectors import Connector, ConnectorError, Settings, connect
from rlqopt.connectors.fingerprint import schema_fingerprint
from rlqopt.server.commands.engine_options import Backend, Database, Dsn, engine_overrides, require_duckdb_file
from rlqopt.server.commands.errors import cli_error
from rlqopt.server.jobs.migrate import migrate
from rlqopt.server.jobs.store import jobs_dsn
from rlqopt.server.workloads.importing import WorkloadFileError, database_label, read_queries
from rlqopt.server.workloads.store import WorkloadExistsError, WorkloadStore

console = Console(stderr=True)
out = Console()

JobsDsn = Annotated[
    str | None,
    typer.Option("--jobs-dsn", help="PostgreSQL holding rlqopt's tables (default: RLQOPT_JOBS_DSN, else the DSN)."),
]


def _settings(backend: str | None, database: Path | None, dsn: str | None, jobs: str | None) -> Settings:
    overrides = engine_overrides(backend, database, dsn)
    if jobs:
        overrides["jobs_dsn"] = jobs
    try:
        return Settings(**overrides)  # type: ignore[arg-type]
    except ValueError as exc:
        raise cli_error(console, exc) from None


def open_store(settings: Settings) -> WorkloadStore:
    """The workload store, its tables migrated first (as `rlqopt serve` does at start-up)."""
    migrate(jobs_dsn(settings))
    return WorkloadStore(jobs_dsn(settings))


@contextmanager
def _store(settings: Settings) -> Iterator[WorkloadStore]:
    """The workload store for one command; an unreachable job database is the command's error (exit 2)."""
    try:
        store = open_store(settings)
    except ConnectorError as exc:
        raise cli_error(console, exc) from None
    try:
        yield store
    finally:
        store.close()


def _data(settings: Settings) -> Connector:
    require_duckdb_file(settings)
    return connect(settings)


def import_workload(
    name: Annotated[str, typer.Argument(help="Name to store the workload under (letters, digits, _ . -).")],
    queries: Annotated[
        Path, typer.Option(help="A folder of .sql files (one query each) or one file of ;-separated statements.")
    ],
    replace: Annotated[bool, typer.Option(help="Overwrite a workload of the same name.")] = False,
    encoding: Annotated[str, typer.Option(help="Text encoding of the query files.")] = "utf-8",
    backend: Backend = None,
    database: Database = None,
    dsn: Dsn = None,
    jobs_dsn_opt: JobsDsn = None,
) -> None:
    """Import a workload's queries, taken on the configured database; say which ones the optimizer can reorder."""
    from rlqopt.server.workloads.validation import check_queries  # plans every query: loads the optimizer

    settings = _settings(backend, database, dsn, jobs_dsn_opt)
    try:
        conn = _data(settings)
    except ConnectorError as exc:
        raise cli_error(console, exc) from None
    try:
        read = read_queries(queries, conn.dialect, encoding=encoding)
        check = check_queries(read, conn)
        with _store(settings) as store:
            record = store.import_workload(
                name, read, dialect=conn.dialect, database=database_label(conn),
                schema_fingerprint=schema_fingerprint(conn), replace=replace,
            )  # fmt: skip
    except (WorkloadFileError, WorkloadExistsError, ConnectorError) as exc:
        raise cli_error(console, exc) from None
    finally:
        conn.close()
    out.print(
        f"imported workload {record.name!r}: {record.queries} queries in {record.templates} templates "
        f"from {queries} ({check.summary}); schema {record.schema_fingerprint} on {record.database}"
    )
    if check.reorderable == 0:
        console.print("[yellow]warning:[/yellow] no query can be reordered: training on this workload will refuse")


def list_workloads(dsn: Dsn = None, jobs_dsn_opt: JobsDsn = None) -> None:
    """The stored workloads, imported and captured."""
    with _store(_settings(None, None, dsn, jobs_dsn_opt)) as store:
        records = store.list_workloads()
    # A name is what the other commands take: never cut to fit a narrow terminal (the other columns wrap).
    name = Column("name", no_wrap=True, min_width=max((len(r.name) for r in records), default=4))
    table = Table(name, "source", "queries", "templates", "dialect", "database", "schema", "updated")
    for r in records:
        table.add_row(
            r.name, r.source, str(r.queries), str(r.templates), r.dialect, r.database, r.schema_fingerprint,
            r.updated_at.strftime("%Y-%m-%d %H:%M"),
        )  # fmt: skip
    out.print(table)


def show_workload(
    name: Annotated[str, typer.Argument(help="The workload to show.")],
    dsn: Dsn = None,
    jobs_dsn_opt: JobsDsn = None,
) -> None:
    """A workload's queries, and per template what the serving guard measured: native against the chosen arm."""
    from rlqopt.server.proxy.guard.policy import template_report

    with _store(_settings(None, None, dsn, jobs_dsn_opt)) as store:
        record = store.get(name)
        queries = store.queries(name) if record else []
        arms = store.load_arms(record.database) if record else []
    if record is None:
        raise cli_error(console, f"no workload {name!r} (see `rlqopt workload list`)")
    out.print(
        f"workload {record.name!r} ({record.source}, {record.dialect}, taken on {record.database}, "
        f"schema {record.schema_fingerprint}): {record.queries} queries, {record.templates} templates"
    )
    report = template_report(arms)
    table = Table("query", "template", "sql", "native", "chosen", "arm", "runs")
    for q in queries:
        row = report.get(q.template)
        native = f"{row.native_s * 1000:.1f} ms" if row and row.native_s is not None else "-"
        chosen = f"{row.chosen_s * 1000:.1f} ms" if row and row.chosen_s is not None else "-"
        table.add_row(
            q.name, q.template, " ".join(q.sql.split())[:60], native, chosen, row.chosen if row else "-",
            str(row.runs) if row else "0",
        )  # fmt: skip
    out.print(table)


def delete_workload(
    name: Annotated[str, typer.Argument(help="The workload to delete.")],
    dsn: Dsn = None,
    jobs_dsn_opt: JobsDsn = None,
) -> None:
    """Delete a stored workload and its queries (models trained on it stay)."""
    with _store(_settings(None, None, dsn, jobs_dsn_opt)) as store:
        gone = store.delete(name)
    if not gone:
        raise cli_error(console, f"no workload {name!r}")
    out.print(f"deleted workload {name!r}")
