"""The cleaning job: read the table, search for a program, compile it, apply it in one transaction.

Crash safety rests on two facts. The output (or backup) table's name is reserved when the job is
submitted, and it is created by the same transaction that applies the program, so its existence
says whether that transaction committed. Before applying, the job checkpoints the compiled
statements and its result; a re-run that finds the checkpoint either reports the committed work
or re-applies the same statements, and never searches (or writes) twice.
"""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import pandas as pd

from rlqopt.cleaning.compile import compile_sql
from rlqopt.cleaning.errors import SpecError
from rlqopt.cleaning.optimise import optimise
from rlqopt.cleaning.parallel_search import search_parallel
from rlqopt.cleaning.program import Program
from rlqopt.cleaning.run import bind_chosen, labelled_search
from rlqopt.cleaning.search import SearchProgress, SearchResult
from rlqopt.cleaning.spec import BoundSpec, CleaningSpec, parse_spec
from rlqopt.connectors import quote_ident
from rlqopt.connectors.base import Connector
from rlqopt.connectors.settings import get_settings
from rlqopt.server.jobs.store import Job
from rlqopt.server.jobs.worker import JobContext, JobFailed

SIMPLE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,62}$")

# Spec fields that name files on the server: fine for `rlqopt clean`, never for a remote caller.
_FILE_FIELDS = ("fd_file", "dc_file")


def parse_request_spec(spec: dict[str, Any]) -> CleaningSpec:
    """The cleaning package's spec reader (the one `rlqopt clean` uses), minus server-side file references."""
    for key in _FILE_FIELDS:
        if key in spec:
            raise SpecError(key, "file references are not accepted over HTTP; list the constraints inline")
    return parse_spec(spec)


_PANDAS_DTYPE = (
    (("int", "serial"), "Int64"),
    (("double", "real", "float", "numeric", "decimal"), "float64"),
    (("bool",), "boolean"),
    (("char", "text", "string", "varchar"), "string"),
)


def typed_empty_frame(columns: Sequence[tuple[str, str]]) -> pd.DataFrame:
    """An empty frame whose dtypes follow the catalog's column types, to check a spec without reading rows."""

    def dtype(sql_type: str) -> str:
        lowered = sql_type.lower()
        return next((d for keys, d in _PANDAS_DTYPE if any(k in lowered for k in keys)), "object")

    return pd.DataFrame({name: pd.Series(dtype=dtype(t)) for name, t in columns})


def bind_spec(spec: CleaningSpec, df: pd.DataFrame, payload: dict[str, Any]) -> BoundSpec:
    """Bind to the table, with the request's k, gamma and block_by (when given) over the spec's search section."""
    return _overridden(spec.bind(df), df, payload)


def _overridden(bound: BoundSpec, df: pd.DataFrame, payload: dict[str, Any]) -> BoundSpec:
    overrides = {key: payload[key] for key in ("k", "gamma", "block_by") if payload.get(key) is not None}
    if overrides.get("block_by") is not None and overrides["block_by"] not in df.columns:
        raise SpecError("block_by", f"unknown column {overrides['block_by']!r}")
    return replace(bound, config=replace(bound.config, **overrides))


def check_spec(spec: CleaningSpec, typed: pd.DataFrame, payload: dict[str, Any]) -> None:
    """What can be checked of a spec on the table's columns alone (`typed_empty_frame`): all of it but the rows
    its labels name, which the job checks when it binds against the rows it read (a bad one fails the job)."""
    bind_spec(replace(spec, labels=None), typed, payload)
    if spec.labels is not None:
        spec.labels.check(list(typed.columns))


def reserved_names(table: str, job_id: uuid.UUID, output: str | None) -> tuple[str, str]:
    """(cleaned copy, backup) names for a job; the suffix makes them unique per job."""
    suffix = job_id.hex[:8]
    stem = table[: 63 - len("_backup_") - len(suffix)]
    return output or f"{stem}_clean_{suffix}", f"{stem}_backup_{suffix}"


def _in_place(payload: dict[str, Any]) -> bool:
    return bool(payload["output"]["mode"] == "in_place")


def apply_statements(payload: dict[str, Any], program_sql: list[str]) -> list[str]:
    """The whole write as one transaction: copy (or back up) the source, then the compiled program."""
    source = quote_ident(payload["table"])
    if _in_place(payload):
        return [f"CREATE TABLE {quote_ident(payload['backup_table'])} AS SELECT * FROM {source}", *program_sql]
    return [f"CREATE TABLE {quote_ident(payload['output_table'])} AS SELECT * FROM {source}", *program_sql]


def marker_table(payload: dict[str, Any]) -> str:
    """The table whose existence proves the apply transaction committed."""
    return payload["backup_table"] if _in_place(payload) else payload["output_table"]


def target_table(payload: dict[str, Any]) -> str:
    return payload["table"] if _in_place(payload) else payload["output_table"]


def run_cleaning(job: Job, ctx: JobContext, connector: Connector) -> dict[str, Any]:
    payload = job.payload
    if job.checkpoint and job.checkpoint.get("phase") == "applying":
        return _resume_apply(job, ctx, connector)
    ctx.report("phase", phase="reading", table=payload["table"])
    df = connector.fetch_df(f"SELECT * FROM {quote_ident(payload['table'])}")

    def progress(p: SearchProgress) -> None:
        ctx.report(
            "progress",
            round=p.round,
            block=p.block,
            blocks_in_round=p.blocks_in_round,
            program_length=p.program_length,
            score=p.score,
        )

    workers = (payload.get("parallel") or {}).get("workers") or get_settings().parallel_workers
    reported: set[str] = set()
    searches = 0

    def searched(bound: BoundSpec) -> tuple[BoundSpec, SearchResult, Program]:
        nonlocal searches
        bound, searches = _overridden(bound, df, payload), searches + 1
        for rule in bound.soft_rules:
            if rule.message() not in reported:
                reported.add(rule.message())
                ctx.report("soft_rule", rule=rule.rule, share=rule.support.share, dropped=rule.dropped,
                           message=rule.message())  # fmt: skip
        ctx.report("phase", phase="searching", rows=len(df), workers_requested=max(workers, 1), search=searches)
        found = search_parallel(
            df, bound.quality, bound.templates, bound.config, workers=workers, on_progress=progress,
            should_stop=ctx.should_stop,
        )  # fmt: skip
        return bound, found, optimise(found.program, df)

    all_found: tuple[SearchResult, ...]
    try:
        spec = parse_request_spec(payload["spec"])
        if spec.labels is None:
            bound, found, program = searched(spec.bind(df))
            calibrated, all_found = False, (found,)
        else:  # as `rlqopt clean` does: the calibrated program only where it is better on the labelled cells
            choice = labelled_search(df, spec, searched, should_stop=ctx.should_stop)
            bound, found, program = choice.bound, choice.result, choice.program
            calibrated, all_found = choice.calibrated, choice.searches
    except SpecError as exc:
        raise JobFailed(f"spec does not fit the table as read: {exc}") from None
    summary = {
        "program": json.loads(program.to_json()),
        "text": str(program),
        "quality_before": found.score_before,
        "quality_after": found.score_after,
        "evaluations": sum(f.evaluations for f in all_found),  # of every search run
        "searches": len(all_found),
        "search_s": sum(f.seconds for f in all_found),
        "workers": found.workers,
        "workers_from_block": found.workers_from,  # None: searched in-process throughout
        "blocks": len(found.blocks),  # of the kept search
        "soft_rules": [rule.message() for rule in bound.soft_rules],
        "calibration": list(bound.calibration),
    }
    ctx.raise_if_stopped({**summary, "applied": False, "sql": []})  # stopped early: apply nothing
    program_sql = compile_sql(program, connector.dialect, table=target_table(payload))
    statements = apply_statements(payload, program_sql)
    result = {**summary, "sql": program_sql, "statements": statements, "dialect": connector.dialect}
    # Which spec the program was searched under, so that a resumed apply measures it with the same terms.
    ctx.checkpoint({"phase": "applying", "result": result, "calibrated": calibrated})
    ctx.report("phase", phase="applying", statements=len(statements))
    connector.execute_atomic(statements)
    return _measured(result, bound, connector, payload)


def _resume_apply(job: Job, ctx: JobContext, connector: Connector) -> dict[str, Any]:
    assert job.checkpoint is not None
    payload, result = job.payload, job.checkpoint["result"]
    if marker_table(payload) in connector.tables():
        ctx.report("phase", phase="recovered", detail="the apply transaction had committed before the crash")
    else:
        ctx.report("phase", phase="applying", statements=len(result["statements"]), resumed=True)
        connector.execute_atomic(result["statements"])
    # The spec is bound to the table as the search saw it: the untouched source, or the in-place backup; and
    # as the search chose it (calibrated by its labels or as written; a checkpoint from before the choice was
    # recorded binds it calibrated, as its search did).
    df = connector.fetch_df(
        f"SELECT * FROM {quote_ident(marker_table(payload) if _in_place(payload) else payload['table'])}"
    )
    spec = parse_request_spec(payload["spec"])
    bound = _overridden(bind_chosen(spec, df, bool(job.checkpoint.get("calibrated", True))), df, payload)
    return _measured(result, bound, connector, payload)


def _engine_scores(bound: BoundSpec, connector: Connector, table: str) -> dict[str, float]:
    """Each constraint's score measured by SQL inside the engine (terms SQL cannot express are left out)."""
    scores: dict[str, float] = {}
    for term in bound.quality.terms():
        value = term.measure(connector, table)
        if value is not None:
            name, n = term.name, 2
            while name in scores:  # two constraints of one kind share a name: number the later ones
                name, n = f"{term.name} ({n})", n + 1
            scores[name] = value
    return scores


def _measured(
    result: dict[str, Any], bound: BoundSpec, connector: Connector, payload: dict[str, Any]
) -> dict[str, Any]:
    """Add per-constraint scores measured in the engine before (on the original rows) and after (on the written table).

    They cross-check the pandas scores of the search against what the compiled SQL actually wrote.
    """
    original = marker_table(payload) if _in_place(payload) else payload["table"]
    return {
        **result,
        "applied": True,
        "engine_scores_before": _engine_scores(bound, connector, original),
        "engine_scores_after": _engine_scores(bound, connector, target_table(payload)),
    }
