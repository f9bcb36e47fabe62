"""Requests and responses of the models router (training the learned join optimizer)."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from rlqopt.server.jobs.store import ModelRecord

WORKLOAD_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$"
CostModelName = Literal["cm1", "cm2", "cm3", "cout"]
Objective = Literal["cm1", "cm2", "cm3", "cout", "latency"]


class LatencyOptions(BaseModel):
    """How objective latency executes plans (optimizer.latency.LatencyConfig; see docs/latency.md)."""

    model_config = ConfigDict(extra="forbid")

    rounds: int = Field(1, ge=1, le=10, description="Rounds of executing plans, then fine-tuning on them.")
    plans_per_query: int = Field(
        3, ge=1, le=20, description="Plans per training query and round: the model's own, then epsilon-greedy walks."
    )
    repeats: int = Field(3, ge=1, le=20, description="Runs per plan; the median counts.")
    timeout_s: float = Field(10.0, gt=0, le=3600, description="Per execution; a timed-out run counts as this.")
    updates: int = Field(500, ge=10, le=200_000, description="Gradient steps per fine-tuning round.")
    queries: int | None = Field(None, ge=1, le=100_000, description="Execute plans of the first N training queries.")
    arms: bool = Field(True, description="PostgreSQL: run each hint-set arm of the training queries, learn which wins.")
    correct_cardinalities: bool = Field(True, description="Fit a cardinality correction from EXPLAIN ANALYZE.")
    time_budget_s: float | None = Field(
        None, gt=0, description="Seconds for the phases that run training queries, shared among them."
    )


class TrainRequest(BaseModel):
    """The options of `rlqopt train`, which the job runs against the service's engine."""

    model_config = ConfigDict(extra="forbid")

    workload: str = Field(
        "job",
        pattern=WORKLOAD_NAME,
        description="A stored workload (GET /v1/workloads), or job or tpch; its tables must be loaded in the engine.",
    )
    objective: Objective = Field(
        "cm1",
        description="The cost model the learned planner minimises, or latency: pre-train on cost_model, "
        "then fine-tune on measured executions of its plans.",
    )
    cost_model: CostModelName | None = Field(
        None, description="objective latency: the cost model it is pre-trained on (default cm1)."
    )
    latency: LatencyOptions | None = Field(None, description="objective latency: how plans are executed.")
    split: Literal["none", "random", "cv"] = Field(
        "random",
        description="none: train on every query; random: a fifth of the templates held out (job: its fixed 90/23 "
        "split, tpch: held-out parameters); cv: 4 folds of templates.",
    )
    fold: int = Field(0, ge=0, le=3, description="Held-out fold for split=cv.")
    train_queries: int | None = Field(None, ge=2, le=100_000, description="Use only the first N training queries.")
    episodes: int = Field(3, ge=1, le=50, description="Sampling walks per training query.")
    updates: int = Field(4000, ge=10, le=200_000, description="Gradient steps.")
    seed: int = Field(0, ge=0)
    sf: float = Field(0.01, gt=0, le=1000, description="tpch: the scale factor the query parameters are drawn for.")

    @field_validator("cost_model", "latency")
    @classmethod
    def _only_with_latency(cls, value: object, info: ValidationInfo) -> object:
        """objective names the cost model itself unless it is latency; a second, different one would be ignored."""
        if value is not None and info.data.get("objective") != "latency":
            raise ValueError(f"{info.field_name} applies to objective latency only")
        return value


class ModelView(BaseModel):
    id: uuid.UUID
    job_id: uuid.UUID | None
    workload: str
    split: str
    objective: str
    metrics: dict[str, Any]
    created_at: datetime
    active: bool

    @classmethod
    def of(cls, m: ModelRecord) -> ModelView:
        return cls(
            id=m.id,
            job_id=m.job_id,
            workload=m.workload,
            split=m.split,
            objective=m.objective,
            metrics=m.metrics,
            created_at=m.created_at,
            active=m.active,
        )
