"""`rlqopt clean`: run a cleaning spec against a table in PostgreSQL or DuckDB, or against a CSV file.

A CSV is loaded into an in-memory DuckDB table and cleaned by the same compiled
SQL as an engine table, then written back out, so every path runs the program
the user is shown. A file that does not parse as one table is refused before
anything runs (`cleaning.csvfile`), and errors go to stderr so that a script
reading the report on stdout still sees them.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.syntax import Syntax

from rlqopt.cleaning import CleaningError, clean_table, load_spec
from rlqopt.cleaning.csvfile import LoadedCsv, read_csv
from rlqopt.cleaning.labels import read_labels
from rlqopt.cleaning.search import SearchProgress
from rlqopt.connectors import Connector, ConnectorError, Settings, connect, quote_qualified
from rlqopt.server.commands.engine_options import Backend, Database, Dsn, engine_overrides
from rlqopt.server.commands.errors import cli_error

console = Console()
errors = Console(stderr=True)


def clean(
    spec_path: Annotated[Path, typer.Argument(metavar="SPEC", help="YAML/JSON spec, or a text file of 'A ⇒ B' FDs.")],
    table: Annotated[str | None, typer.Option(help="Table to clean (default: the spec's 'table').")] = None,
    csv: Annotated[Path | None, typer.Option(help="Clean this CSV instead of an engine table.")] = None,
    out: Annotated[Path | None, typer.Option(help="Where to write the cleaned CSV (default: <csv>.clean.csv).")] = None,
    text: Annotated[bool, typer.Option(help="Read every CSV column as text (no type inference).")] = False,
    encoding: Annotated[
        str, typer.Option(help="The CSV's text encoding, for reading it and writing it back (e.g. latin-1).")
    ] = "utf-8",
    labels: Annotated[
        Path | None,
        typer.Option(help="A CSV of labelled tuples: 'row' (or the spec's key) and their correct values."),
    ] = None,
    copy_to: Annotated[str | None, typer.Option(help="Clean a copy of the table made under this name.")] = None,
    dry_run: Annotated[bool, typer.Option(help="Search and compile, but do not change the table.")] = False,
    backend: Backend = None,
    database: Database = None,
    dsn: Dsn = None,
    max_sql_chars: Annotated[int, typer.Option(help="Truncate each printed statement to this many characters.")] = 2000,
) -> None:
    """Search for a cleaning program, print it with its SQL and quality, and apply it."""
    started = time.perf_counter()
    try:
        spec = load_spec(spec_path)
        if labels is not None:
            spec = replace(spec, labels=read_labels(labels, spec.key, encoding))
        loaded: LoadedCsv | None = None
        if csv is not None:
            from rlqopt.connectors.duckdb import DuckDBConnector

            source = read_csv(csv, encoding)
            conn: Connector = DuckDBConnector(":memory:")
            name = table or spec.table or "data"
            loaded = LoadedCsv.load(conn, name, source, infer_types=not text)
        else:
            name = table or spec.table or ""
            if not name:
                raise CleaningError("no table given: pass --table, --csv, or set 'table' in the spec")
            conn = connect(Settings(**engine_overrides(backend, database, dsn)))  # type: ignore[arg-type]
            if copy_to:
                conn.execute(f"CREATE TABLE {quote_qualified(copy_to)} AS SELECT * FROM {quote_qualified(name)}")
                name = copy_to
        with Progress(TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(), console=console) as bar:
            task = bar.add_task("searching", total=None)

            def progress(p: SearchProgress) -> None:
                bar.update(
                    task,
                    total=p.blocks_in_round,
                    completed=p.block,
                    description=f"round {p.round + 1}: block {p.block}/{p.blocks_in_round}, {p.program_length} steps",
                )

            outcome = clean_table(conn, name, spec, apply=not dry_run, on_progress=progress)
        if loaded is not None and not dry_run:
            target = out or loaded.source.path.with_suffix(".clean.csv")
            loaded.write(conn, target)
            console.print(f"cleaned CSV written to {target}")
        conn.close()
    except (CleaningError, ConnectorError) as exc:
        raise cli_error(errors, exc) from None
    if outcome.soft_rules or outcome.calibration:
        console.rule("rules")
        for rule in outcome.soft_rules:
            console.print(rule.message(), markup=False)
        for line in outcome.calibration:
            console.print(line, markup=False)
    console.rule("program")
    console.print(str(outcome.program), markup=False)
    console.rule(f"SQL ({len(outcome.statements)} statements)")
    for statement in outcome.statements:
        shown = statement if len(statement) <= max_sql_chars else statement[:max_sql_chars] + " ..."
        console.print(Syntax(shown + ";", "sql", word_wrap=True))
    console.rule("quality")
    console.print(f"objective (with edit penalty):  {outcome.score_before:.6f} -> {outcome.score_after:.6f}")
    console.print(f"constraints, pandas executor:  {outcome.constraints_before:.6f} -> {outcome.constraints_after:.6f}")
    if outcome.sql_constraints_before is not None:
        after = "n/a (dry run)" if outcome.sql_constraints_after is None else f"{outcome.sql_constraints_after:.6f}"
        console.print(f"constraints, in the engine:    {outcome.sql_constraints_before:.6f} -> {after}")
    s = outcome.search
    searched = f"{len(s.blocks)} blocks, {s.evaluations} evaluations"
    if len(outcome.searches) > 1:  # with labels: the calibrated spec and the spec as written were both searched
        total = sum(r.evaluations for r in outcome.searches)
        searched = f"{len(s.blocks)} blocks of the kept search; {len(outcome.searches)} searches, {total} evaluations"
    timed = "search" if spec.labels is None else "calibration and search" + "es" * (len(outcome.searches) > 1)
    console.print(
        f"{len(outcome.program)} steps from {searched}; "
        f"{timed} {outcome.search_seconds:.2f}s, apply {outcome.apply_seconds * 1000:.1f} ms, "
        f"total {time.perf_counter() - started:.2f}s" + (" (dry run: table unchanged)" if dry_run else "")
    )
