"""Cleaning a table end to end: read it, search, optimise, compile, apply the SQL in one transaction.

This is the entry point a worker or the CLI calls; it holds the I/O so the
rest of the package stays pure. `on_progress` and `should_stop` go straight
to `search`, so a job can report progress and be cancelled (the best program
found so far is still applied unless the caller passes ``apply=False``).

With labels (`cleaning.calibrate`) the spec is searched as the labels calibrate it and, where the
calibration changed it, also as written; the calibrated program is kept only if it is better on the
labelled cells (more right changes less wrong ones), so labels never make the labelled cells worse.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import pandas as pd

from rlqopt.cleaning.calibrate import labelled_net
from rlqopt.cleaning.compile import compile_sql
from rlqopt.cleaning.confidence import RuleConfidence
from rlqopt.cleaning.optimise import optimise
from rlqopt.cleaning.program import Program
from rlqopt.cleaning.search import SearchProgress, SearchResult, search
from rlqopt.cleaning.spec import BoundSpec, CleaningSpec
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
    searches: tuple[SearchResult, ...] = ()  # every search run (with labels, maybe two); `search` is the kept one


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
    plain = spec.bind(df) if spec.labels is None else None
    started = time.perf_counter()  # with labels, the binds (calibration) and both searches count as search time

    def searched(bound: BoundSpec) -> tuple[BoundSpec, SearchResult, Program]:
        result = search(df, bound.quality, bound.templates, bound.config, on_progress=on_progress,
                        should_stop=should_stop)  # fmt: skip
        return bound, result, optimise(result.program, df)

    if plain is not None:
        bound, result, program = searched(plain)
        searches: tuple[SearchResult, ...] = (result,)
    else:
        choice = labelled_search(df, spec, searched, should_stop=should_stop)
        bound, result, program, searches = choice.bound, choice.result, choice.program, choice.searches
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
        searches,
    )


Searched = Callable[[BoundSpec], tuple[BoundSpec, SearchResult, Program]]


@dataclass(frozen=True)
class LabelledChoice:
    """What `labelled_search` kept: the bound spec, its search and optimised program; whether that is the spec
    as its labels calibrate it (else as written); and every search run, the kept one among them."""

    bound: BoundSpec
    result: SearchResult
    program: Program
    calibrated: bool
    searches: tuple[SearchResult, ...]


def labelled_search(
    df: pd.DataFrame, spec: CleaningSpec, searched: Searched, *, should_stop: Callable[[], bool] | None = None
) -> LabelledChoice:
    """The search of the spec as its labels calibrate it, or of the spec as written where the calibrated
    program is no better on the labelled cells (its notes then say so).

    `searched` runs one search of a bound spec (serial `search`, or `search_parallel` in a job) and may adjust
    the bound it is given (a job's k, gamma and block_by); it returns the bound it searched. Where
    `should_stop` says so after the first search, the second is skipped and the calibrated program kept."""
    assert spec.labels is not None
    calibrated, notes = spec.calibrated(df)
    plain = replace(spec, labels=None)
    bound, result, program = searched(replace(calibrated.bind(df), calibration=notes))
    if calibrated.constraints == plain.constraints and calibrated.value_model == plain.value_model:
        return LabelledChoice(bound, result, program, True, (result,))  # the labels changed nothing the search sees
    if should_stop is not None and should_stop():
        stopped = (*notes, "labels: stopped before the search without labels: the calibrated program is kept unchecked")
        return LabelledChoice(replace(bound, calibration=stopped), result, program, True, (result,))
    cells = spec.labels.cells(df)
    right, wrong = labelled_net(df, program.apply(df), cells)
    bound0, result0, program0 = searched(plain.bind(df))
    right0, wrong0 = labelled_net(df, program0.apply(df), cells)
    verdict = (f"labels: on the labelled cells the calibrated program makes {right} right and {wrong} wrong "
               f"changes, the program without labels {right0} and {wrong0}: ")  # fmt: skip
    both = (result, result0)
    if right - wrong > right0 - wrong0:
        kept = (*notes, verdict + "the calibrated one is kept")
        return LabelledChoice(replace(bound, calibration=kept), result, program, True, both)
    kept = (*notes, verdict + "the calibration is not supported, the program without labels is kept")
    return LabelledChoice(replace(bound0, calibration=kept), result0, program0, False, both)


def bind_chosen(spec: CleaningSpec, df: pd.DataFrame, calibrated: bool) -> BoundSpec:
    """The spec bound as `labelled_search` chose it (`LabelledChoice.calibrated`), without its verdict line: to
    measure a program found earlier on the same rows."""
    if spec.labels is None or not calibrated:
        return replace(spec, labels=None).bind(df)
    return spec.bind(df)
