"""Requests and responses of the cleaning router."""

from __future__ import annotations

import uuid
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from rlqopt.server.api.schemas.jobs import JobView
from rlqopt.server.jobs.store import Job

Mode = Literal["new_table", "in_place"]


class OutputSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    mode: Mode = Field("new_table", description="Write a cleaned copy (default), or clean in place keeping a backup.")
    table: str | None = Field(
        None, min_length=1, max_length=63, description="Name of the cleaned copy (new_table mode); must not exist."
    )


class ParallelSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    workers: int = Field(
        ge=1,
        le=512,
        description="Ray workers searching blocks at once (docs/scale-out.md): the program is the serial one; "
        "tables below the server's parallel_min_rows setting are searched serially, and without Ray installed "
        "every job is.",
    )


class CleaningRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    table: str = Field(min_length=1, max_length=63, description="Table to clean; must exist in the engine's catalog.")
    spec: dict[str, Any] = Field(
        description=(
            "The cleaning spec, as for `rlqopt clean`: `constraints` (the quality function's terms: fd, dc, domain, "
            "pattern, type, range, zscore, mad, correlation, ...) and `templates` (find_replace, conditional_assign, "
            "clip, default, regex_normalise, delete_row, merge_duplicates, ...)."
        )
    )
    k: int = Field(3, ge=1, le=8, description="Maximum program length per block.")
    gamma: float = Field(1.0, gt=0, le=1, description="Frontier width: keep programs scoring >= gamma x best.")
    block_by: str | None = Field(
        None, description="Partition attribute for block-wise search (default: by violations)."
    )
    output: OutputSpec = Field(default_factory=lambda: OutputSpec())
    parallel: ParallelSpec | None = Field(None, description="Search on Ray workers (default: the server's setting).")


class CleaningJobView(JobView):
    table: str
    mode: Mode
    output_table: str | None
    backup_table: str | None
    quality_before: float | None = Field(description="Quality of the source table (the search's pandas score).")
    quality_after: float | None = Field(description="Quality after the program (the search's pandas score).")
    engine_scores_before: dict[str, float] | None = Field(
        description="Each SQL-expressible constraint's score, measured in the engine on the original rows."
    )
    engine_scores_after: dict[str, float] | None = Field(
        description="The same, measured on the table the program wrote."
    )
    soft_rules: list[str] | None = Field(
        description="One line per FD the table does not support as written, e.g. 'rule A ⇒ B holds on 61% of "
        "its groups: treated as soft' (docs/cleaning.md, soft constraints)."
    )
    calibration: list[str] | None = Field(
        None,
        description="With labels in the spec: one line per judgement the labels made, and which program was kept "
        "(the calibrated one, or the one searched without labels where it is no worse on the labelled cells).",
    )

    @classmethod
    def of_cleaning(cls, job: Job) -> CleaningJobView:
        result = job.result or {}
        base = JobView.of(job).model_dump()
        return cls(
            **base,
            table=job.payload["table"],
            mode=job.payload["output"]["mode"],
            output_table=job.payload.get("output_table"),
            backup_table=job.payload.get("backup_table"),
            quality_before=result.get("quality_before"),
            quality_after=result.get("quality_after"),
            engine_scores_before=result.get("engine_scores_before"),
            engine_scores_after=result.get("engine_scores_after"),
            soft_rules=result.get("soft_rules"),
            calibration=result.get("calibration"),
        )


class ProgramView(BaseModel):
    job_id: uuid.UUID
    status: str
    text: str = Field(description="The program, one numbered transformation per line.")
    program: dict[str, Any] = Field(description="The program as JSON (`Program.from_json` reads it back).")
    sql: list[str] = Field(description="The compiled statements, run in one transaction.")
    dialect: str
    applied: bool
