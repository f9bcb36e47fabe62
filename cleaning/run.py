"""Cleaning a table end to end: read it, search, optimise, compile, apply the SQL in one transaction.

This is the entry point a worker or the CLI calls; it holds the I/O so the
rest of the package stays pure. `on_progress` and `should_stop` go straight
to `search`, so a job can report progress and be cancelled (the best program
found so far is still applied unless the caller passes ``apply=False``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import pandas as pd

from rlqopt.cleaning.compile import compile_sql
from rlqopt.cleaning.confidence import RuleConfidence
from rlqopt.cleaning.optimise import optimise
from rlqopt.cleaning.program import Program
from rlqopt.cleaning.search import SearchProgress, SearchResult, search
from rlqopt.cleaning.spec import CleaningSpec
from rlqopt.connectors import Connector, quote_qualified


@dataclass(frozen=True)
class CleaningOutcome:
    table: str
    search: SearchResult
    program: Program
    statements: list[str]
    score_before: float
    score_after: float
    constraints_before: float
    constraints_after: float
    sql_constraints_before: float | None
    sql_constraints_after: float | None
    search_seconds: float
    apply_seconds: float
    soft_rules: tuple[RuleConfidence, ...]  # the FDs the table does not support as written
    calibration: tuple[str, ...] = ()  # what the labels set, one line each


def read_table(conn: Connector, table: str) -> pd.DataFrame:
    return conn.fetch_df(f"SELECT * FROM {quote_qualified(table)}")


def clean_table(
    conn: Connector,
    table: str,
    spec: CleaningSpec,
    *,
    apply: bool = True,
    on_progress: Callable[[SearchProgress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> CleaningOutcome:
    df = read_table(conn, table)
    bound = spec.bind(df)
    started = time.perf_counter()
    result = search(df, bound.quality, bound.templates, bound.config, on_progress=on_progress, should_stop=should_stop)
    program = optimise(result.program, df)
    search_seconds = time.perf_counter() - started
    statements = compile_sql(program, conn.dialect, table=table)
    sql_before = bound.constraints.measure(conn, table)
    t0 = time.perf_counter()
    if apply and statements:
        conn.execute_atomic(statements)
    apply_seconds = time.perf_counter() - t0
    cleaned = program.apply(df)
    return CleaningOutcome(
        table,
        result,
        program,
        statements,
        result.score_before,
        bound.quality.score(cleaned),
        bound.constraints.score(df),
        bound.constraints.score(cleaned),
        sql_before,
        bound.constraints.measure(conn, table) if apply else None,
        search_seconds,
        apply_seconds,
        bound.soft_rules,
        bound.calibration,
    )
