"""Requests and responses of the workloads router (the user's own query sets, and what the guard measured)."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field, model_validator

from rlqopt.server.api.schemas.models import WORKLOAD_NAME
from rlqopt.server.workloads.store import WorkloadRecord


class ImportRequest(BaseModel):
    """A workload's queries: a list of statements, or one text of ;-separated statements (as in a .sql file)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(pattern=WORKLOAD_NAME, description="Name to store the workload under.")
    queries: list[str] | None = Field(None, min_length=1, max_length=100_000, description="One statement each.")
    sql: str | None = Field(None, min_length=1, description="Statements separated by ';'.")
    replace: bool = Field(False, description="Overwrite a workload of the same name.")

    @model_validator(mode="after")
    def _one_source(self) -> ImportRequest:
        if (self.queries is None) == (self.sql is None):
            raise ValueError("give exactly one of queries (a list of statements) and sql (;-separated statements)")
        return self


class WorkloadView(BaseModel):
    name: str
    source: str
    dialect: str
    database: str
    schema_fingerprint: str
    queries: int
    templates: int
    created_at: datetime
    updated_at: datetime

    @classmethod
    def of(cls, r: WorkloadRecord) -> WorkloadView:
        return cls(
            name=r.name, source=r.source, dialect=r.dialect, database=r.database,
            schema_fingerprint=r.schema_fingerprint, queries=r.queries, templates=r.templates,
            created_at=r.created_at, updated_at=r.updated_at,
        )  # fmt: skip


class ImportedView(WorkloadView):
    reorderable: int = Field(description="Queries the optimizer can reorder on the service's database.")
    left_as_written: dict[str, int] = Field(description="Why the others are left as written, with how many.")


class QueryView(BaseModel):
    name: str
    template: str
    sql: str
    native_ms: float | None = Field(description="The guard's geometric-mean latency of the native plan.")
    chosen: str = Field(description="The arm the guard serves now (native unless a variant is faster).")
    chosen_ms: float | None
    runs: int


class WorkloadDetail(WorkloadView):
    query_list: list[QueryView]
