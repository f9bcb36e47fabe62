"""Cleaning a table larger than memory: aggregates in the engine, search on a bounded sample, the program
compiled to SQL and run on the whole table. The rlqopt process never holds the table.

For functional dependencies (and denial constraints shaped like one) the blocks the search visits are the
left-hand-side groups holding more than one right-hand value, and a group's violations are decided by an
aggregate (``GROUP BY lhs HAVING count(DISTINCT rhs) > 1``). So the engine finds the violating groups and
counts them; the process fetches only their rows, whole groups in key order up to `max_rows`, and a seeded
random sample of up to `bind_rows` rows outside every violating group to bind the spec against (soft-rule
support and the derived templates' row weights need clean groups too, which the violating rows alone would
not show).
Every block the in-memory search would build is there in full, row for row. The program is
optimised on the fetched rows and compiled (`cleaning.compile`); the engine runs it on the whole table in
one transaction. Constraints that are not FD-shaped (a domain, an outlier test, a correlation) need more
than these aggregates and are refused here.

Labels (`cleaning.labels`) must name their rows by the spec's key: the process holds a sample, not the table,
so a row position would point into the sample. Labels naming a row that was not fetched (one in a clean group
outside the bind sample) are left out, and the outcome's `calibration` says how many; the rest calibrate the
spec on the sample as `cleaning.run.labelled_search` does in memory.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import pandas as pd

from rlqopt.cleaning.compile import compile_sql
from rlqopt.cleaning.errors import CleaningError
from rlqopt.cleaning.labels import ROW, as_text
from rlqopt.cleaning.optimise import optimise
from rlqopt.cleaning.parallel_search import search_parallel
from rlqopt.cleaning.program import Program
from rlqopt.cleaning.quality.denial import fd_of
from rlqopt.cleaning.quality.fd import FunctionalDependency
from rlqopt.cleaning.run import labelled_search
from rlqopt.cleaning.search import SearchProgress, SearchResult
from rlqopt.cleaning.spec import BoundSpec, CleaningSpec
from rlqopt.connectors import Connector, quote_ident, quote_qualified


@dataclass(frozen=True)
class GroupCounts:
    """What the engine counted for one FD over the whole table."""

    fd: str
    violating_groups: int
    violating_rows: int


@dataclass(frozen=True)
class LargeOutcome:
    table: str
    rows: int  # of the whole table, counted in the engine
    fetched_rows: int  # what the process held: the violating groups (bounded) and `bind_rows` others
    counts: tuple[GroupCounts, ...]
    search: SearchResult
    program: Program
    statements: list[str]
    violations_after: tuple[GroupCounts, ...]
    search_seconds: float
    apply_seconds: float
    calibration: tuple[str, ...] = ()  # what the labels set (`cleaning.run.labelled_search`), one line each
    searches: tuple[SearchResult, ...] = ()  # every search run (with labels, maybe two); `search` is the kept one


def _sample_labels(spec: CleaningSpec, sample: pd.DataFrame) -> tuple[CleaningSpec, tuple[str, ...]]:
    """The spec with only the labels that name a fetched row (by the spec's key), and a note of those left out.
    Every row of a violating group is fetched, so only labels of rows in clean groups can be left out."""
    labels = spec.labels
    if labels is None:
        return spec, ()
    labels.check(list(sample.columns))
    fetched = {as_text(v) for v in sample[labels.by]}
    kept = tuple(t for t in labels.tuples if t[0] in fetched)
    left = len(labels.tuples) - len(kept)
    note = f"labels: {left} of {len(labels.tuples)} labelled tuples name no fetched row ({labels.by} not in the sample)"
    notes = (note + ": not used",) if left else ()
    return replace(spec, labels=replace(labels, tuples=kept) if kept else None), notes


def _known(fd: FunctionalDependency) -> str:
    return " AND ".join(f"{quote_ident(c)} IS NOT NULL" for c in fd.attributes())


def _violating_keys_sql(fd: FunctionalDependency, table: str) -> str:
    lhs = ", ".join(quote_ident(c) for c in fd.lhs)
    return (
        f"SELECT {lhs}, count(*) AS n FROM {quote_qualified(table)} WHERE {_known(fd)} GROUP BY {lhs} "
        f"HAVING count(DISTINCT {quote_ident(fd.rhs)}) > 1"
    )


def count_violations(conn: Connector, table: str, fds: list[FunctionalDependency]) -> tuple[GroupCounts, ...]:
    """Per FD, its violating groups and their rows: one aggregate each, in the engine."""
    out = []
    for fd in fds:
        row = conn.fetch(f"SELECT count(*), coalesce(sum(n), 0) FROM ({_violating_keys_sql(fd, table)}) v").rows[0]
        out.append(GroupCounts(fd.name, int(row[0]), int(row[1])))
    return tuple(out)


def _fds(spec: CleaningSpec) -> list[FunctionalDependency]:
    fds = []
    for c in spec.constraints:
        fd = fd_of(c.quality)
        if fd is None:
            raise CleaningError(f"out-of-core cleaning needs FD-shaped constraints; {c.where} is not one")
        fds.append(fd)
    return fds


def violating_predicate(
    conn: Connector, table: str, fds: list[FunctionalDependency], max_rows: int
) -> tuple[str, list[str]]:
    """A WHERE condition true of every row in a violating group of any FD, whole groups in key order while
    they fit in `max_rows` (a group is never cut: a partial block would be a different block); and what
    was left out."""
    parts, skipped = [], []
    budget = max_rows
    for fd in fds:
        lhs = ", ".join(quote_ident(c) for c in fd.lhs)
        keys = _violating_keys_sql(fd, table)
        sizes = conn.fetch(f"SELECT n FROM ({keys}) v ORDER BY {lhs}").rows
        taken, used = 0, 0
        for (n,) in sizes:
            if used + int(n) > budget:
                break
            taken, used = taken + 1, used + int(n)
        budget -= used
        if taken < len(sizes):
            skipped.append(f"{fd.name}: {len(sizes) - taken} of {len(sizes)} violating groups over max_rows")
        if taken:
            parts.append(f"({lhs}) IN (SELECT {lhs} FROM ({keys}) v ORDER BY {lhs} LIMIT {taken})")
    return (" OR ".join(parts) if parts else "FALSE"), skipped


_SAMPLE_SEED = 20


def _others_sql(dialect: str, source: str, where: str, outside_rows: int, bind_rows: int) -> str:
    """Up to `bind_rows` of the `outside_rows` rows outside every violating group, drawn at random with a fixed
    seed: the first rows in storage order would be neither representative (a table loaded in key order shows one
    end of it) nor the same on every run. A row whose group key is missing (NULL: never evidence for an FD)
    counts as outside."""
    outside = f"({where}) IS NOT TRUE"
    if dialect == "duckdb":
        return (
            f"SELECT * FROM (SELECT * FROM {source} WHERE {outside}) t "
            f"USING SAMPLE reservoir({int(bind_rows)} ROWS) REPEATABLE ({_SAMPLE_SEED})"
        )
    percent = min(100.0, 100.0 * 1.1 * bind_rows / max(outside_rows, 1))  # a little over: then cut to bind_rows
    return (
        f"SELECT * FROM {source} TABLESAMPLE BERNOULLI ({percent:.6f}) REPEATABLE ({_SAMPLE_SEED}) "
        f"WHERE {outside} LIMIT {int(bind_rows)}"
    )


def _searcher(
    sample: pd.DataFrame, workers: int, on_progress: Callable[[SearchProgress], None] | None
) -> Callable[[BoundSpec], tuple[BoundSpec, SearchResult, Program]]:
    def searched(bound: BoundSpec) -> tuple[BoundSpec, SearchResult, Program]:
        found = search_parallel(sample, bound.quality, bound.templates, bound.config, workers=workers,
                                on_progress=on_progress)  # fmt: skip
        return bound, found, optimise(found.program, sample)

    return searched


def clean_large_table(
    conn: Connector,
    table: str,
    spec: CleaningSpec,
    *,
    max_rows: int = 1_000_000,
    bind_rows: int = 100_000,
    workers: int = 0,
    apply: bool = True,
    on_progress: Callable[[SearchProgress], None] | None = None,
) -> LargeOutcome:
    """Clean `table` in place holding at most about `max_rows + bind_rows` of its rows (see the module docstring)."""
    if spec.labels is not None and spec.labels.by == ROW:
        raise CleaningError(
            "out-of-core labels must name their rows by the spec's key: a row position would be one in the fetched "
            "sample, not in the table"
        )
    rows = int(conn.fetch(f"SELECT count(*) FROM {quote_qualified(table)}").rows[0][0])
    fds = _fds(spec)
    counts = count_violations(conn, table, fds)
    started = time.perf_counter()
    where, skipped = violating_predicate(conn, table, fds, max_rows)
    if skipped:
        raise CleaningError("violating rows exceed max_rows: " + "; ".join(skipped))
    source = quote_qualified(table)
    violating = conn.fetch_df(f"SELECT * FROM {source} WHERE {where}")
    # Rows outside every violating group, for binding: each FD's support, the derived templates' weights.
    others = conn.fetch_df(_others_sql(conn.dialect, source, where, rows - len(violating), bind_rows))
    sample = pd.concat([violating, others], ignore_index=True)
    del violating, others
    spec, left_out = _sample_labels(spec, sample)

    searched = _searcher(sample, workers, on_progress)
    if spec.labels is None:
        bound, result, program = searched(spec.bind(sample))
        searches: tuple[SearchResult, ...] = (result,)
    else:  # as in memory: the calibrated program only where it is better on the labelled (fetched) cells
        choice = labelled_search(sample, spec, searched)
        bound, result, program, searches = choice.bound, choice.result, choice.program, choice.searches
    fetched = len(sample)
    del sample, searched
    search_seconds = time.perf_counter() - started
    statements = compile_sql(program, conn.dialect, table=table)
    t0 = time.perf_counter()
    if apply and statements:
        conn.execute_atomic(statements)
    apply_seconds = time.perf_counter() - t0
    after = count_violations(conn, table, fds) if apply else counts
    return LargeOutcome(table, rows, fetched, counts, result, program, statements, after, search_seconds, apply_seconds,
                        (*left_out, *bound.calibration), searches)  # fmt: skip
