"""Compile a program to SQL: one fused ``UPDATE ... SET col = CASE ... END`` per stage, plus ``DELETE``s.

Steps are scheduled into stages by their data dependencies, so a stage never
reads a column that an earlier step of the same stage wrote. Inside a stage
every condition therefore sees the values as the stage began, and one UPDATE
can apply all of the stage's edits in a single scan, the latest step winning
on a shared column (it is the first WHEN). Deletes in a stage run before its
UPDATE; that is safe because a delete never shares a stage with a step that
writes what it reads. A program with no read-after-write chains compiles to
exactly one UPDATE (and at most one DELETE).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rlqopt.cleaning.expr import And, Cond, Eq, In, Lit, Present, Stat, Value
from rlqopt.cleaning.program import Program
from rlqopt.cleaning.transformations import Transformation, UpdateRule, stat_reads
from rlqopt.connectors import quote_ident, quote_qualified
from rlqopt.connectors.base import Dialect

_MISSING = object()


def _eq_literal(cond: Cond, column: str) -> Any:
    """The literal `v` if `cond` requires ``column = v`` (alone or in a conjunction)."""
    parts = cond.parts if isinstance(cond, And) else (cond,)
    for part in parts:
        if isinstance(part, Eq) and part.column == column and part.value is not None:
            return part.value
    return _MISSING


def _keeps_present(rule: UpdateRule, column: str) -> bool:
    """Whether every cell of `column` that `rule` writes held a value before and holds one after."""
    if not isinstance(rule.value, Lit) or rule.value.value in (None, ""):
        return False
    parts = rule.cond.parts if isinstance(rule.cond, And) else (rule.cond,)
    return any(
        p.column == column and (isinstance(p, Present) or (isinstance(p, Eq) and p.value not in (None, "")))
        for p in parts
        if isinstance(p, Present | Eq)
    )


@dataclass(frozen=True)
class _Step:
    """What scheduling asks of a step, asked once (a step builds its rule afresh on every call)."""

    rule: UpdateRule | None
    cond: Cond | None
    reads: frozenset[str]
    writes: frozenset[str]
    deletes: bool
    stat: bool

    @staticmethod
    def of(step: Transformation) -> _Step:
        rule = step.rule()
        cond = rule.cond if rule is not None else step.delete_cond()
        return _Step(rule, cond, step.reads(), step.writes(), step.delete_cond() is not None, bool(stat_reads(step)))


def _observes(later: _Step, earlier: _Step, column: str) -> bool:
    """Whether `later` could see `earlier`'s write to `column`.

    Two cases are proven not to, when `earlier` writes a literal ``w``. If
    `later` tests ``column = v``, `earlier` changes only rows where ``column =
    a``, and ``v`` differs from both ``a`` and ``w``, the rows it changed match
    `later` neither before nor after. If `later` tests that ``column`` is
    present, and `earlier` writes a present value only where one was, that
    test reads the same before and after. These let chains of find-replaces on
    one column, and conditional assignments to one target, share an UPDATE.
    """
    first, cond = earlier.rule, later.cond
    if first is None or cond is None or not isinstance(first.value, Lit):
        return True
    if later.rule is not None and column in later.rule.value.columns():
        return True
    parts = cond.parts if isinstance(cond, And) else (cond,)
    on_column = [part for part in parts if column in part.columns()]
    if any(not isinstance(part, Eq | Present) for part in on_column):
        return True
    if any(isinstance(part, Present) for part in on_column) and not _keeps_present(first, column):
        return True
    if not any(isinstance(part, Eq) for part in on_column):
        return False
    wanted = _eq_literal(cond, column)
    was = _eq_literal(first.cond, column)
    if wanted is _MISSING or was is _MISSING:
        return True
    return wanted in (was, first.value.value)


def schedule(program: Program) -> list[list[Transformation]]:
    """Group steps into stages (earliest possible, order within a stage = program order).

    A step goes after every earlier step whose write it could observe, into no earlier stage than any step
    that read or wrote what it writes, and deletes and statistics keep their order. The earlier steps are
    found by column, not one by one (a program of 1,800 value repairs took 25 s to schedule pairwise)."""
    steps = list(program)
    info = [_Step.of(s) for s in steps]
    stage_of: list[int] = []
    writers: dict[str, list[int]] = {}
    touched: dict[str, int] = {}  # per column, the latest stage of a step that read or wrote it
    deletes = stats = -1  # the latest stage of a delete, and of a step reading a statistic
    for step in info:
        stage = 0
        for c in step.reads:
            for i in writers.get(c, ()):
                if stage_of[i] + 1 > stage and _observes(step, info[i], c):
                    stage = stage_of[i] + 1
        for c in step.writes:
            stage = max(stage, touched.get(c, 0))
        if step.stat and deletes >= 0:
            stage = max(stage, deletes)
        if step.deletes and stats >= 0:
            stage = max(stage, stats + 1)
        for c in step.writes:
            writers.setdefault(c, []).append(len(stage_of))
        for c in step.reads | step.writes:
            touched[c] = max(touched.get(c, 0), stage)
        deletes = max(deletes, stage) if step.deletes else deletes
        stats = max(stats, stage) if step.stat else stats
        stage_of.append(stage)
    stages: list[list[Transformation]] = [[] for _ in range(max(stage_of, default=-1) + 1)]
    for s, stage in zip(steps, stage_of, strict=True):
        stages[stage].append(s)
    return stages


@dataclass(frozen=True)
class _Branch:
    cond: Cond
    value: Value


def _value_sql(value: Value, dialect: Dialect, table: str) -> str:
    return (value.with_table(table) if isinstance(value, Stat) else value).to_sql(dialect)


def _any_of(conds: list[Cond], dialect: Dialect) -> str:
    """OR of `conds`, with equalities on one column merged into one IN list (both engines hash long IN lists,
    where a chain of ORs is tested one by one for every row)."""
    by_column: dict[str, list[Any]] = {}
    others: list[Cond] = []
    for cond in conds:
        if isinstance(cond, Eq) and cond.value is not None:
            by_column.setdefault(cond.column, []).append(cond.value)
        else:
            others.append(cond)
    merged: list[Cond] = [
        Eq(col, vals[0]) if len(vals) == 1 else In(col, tuple(dict.fromkeys(vals))) for col, vals in by_column.items()
    ]
    return " OR ".join(f"({c.to_sql(dialect)})" for c in [*merged, *others])


def _stage_sql(stage: list[Transformation], dialect: Dialect, table: str) -> list[str]:
    target = quote_qualified(table)
    statements: list[str] = []
    deletes = [c for step in stage if (c := step.delete_cond()) is not None]
    if deletes:
        statements.append(f"DELETE FROM {target} WHERE {_any_of(deletes, dialect)}")
    rules: list[UpdateRule] = [r for step in stage if (r := step.rule()) is not None]
    if rules:
        by_column: dict[str, list[_Branch]] = {}
        for rule in rules:
            by_column.setdefault(rule.target, []).append(_Branch(rule.cond, rule.value))
        sets = []
        for column, branches in by_column.items():
            whens = " ".join(
                f"WHEN {b.cond.to_sql(dialect)} THEN {_value_sql(b.value, dialect, table)}" for b in reversed(branches)
            )
            sets.append(f"{quote_ident(column)} = CASE {whens} ELSE {quote_ident(column)} END")
        where = _any_of([r.cond for r in rules], dialect)
        statements.append(f"UPDATE {target} SET {', '.join(sets)} WHERE {where}")
    return statements


def compile_sql(program: Program, dialect: Dialect, *, table: str) -> list[str]:
    """The statements that apply `program` to `table`, to be run in order in one transaction.

    Run `cleaning.optimise` first when the program holds merges (they must be
    inlined against the data) or statistics you want fixed as literals.
    """
    statements: list[str] = []
    for stage in schedule(program):
        statements.extend(_stage_sql(stage, dialect, table))
    return statements


def compile_unfused(program: Program, dialect: Dialect, *, table: str) -> list[str]:
    """One statement per step, in program order: the baseline the fused program is measured against."""
    statements: list[str] = []
    for step in program:
        statements.extend(_stage_sql([step], dialect, table))
    return statements
