"""Requests and responses of the models router (training the learned join optimizer)."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.jobs.store import ModelRecord

# What `rlqopt train` supports; training on measured latency is not implemented there yet.
Workload = Literal["job", "tpch"]
Objective = Literal["cm1", "cm2", "cm3", "cout"]


class TrainRequest(BaseModel):
    """The options of `rlqopt train`, which the job runs against the service's engine."""

    model_config = ConfigDict(extra="forbid")

    workload: Workload = Field("job", description="Query workload (its tables must be loaded in the engine).")
    objective: Objective = Field("cm1", description="The cost model the learned planner minimises.")
    split: Literal["random", "cv"] = Field(
        "random",
        description="random: job's fixed 90/23 split, tpch's held-out parameters; cv: 4-fold (tpch: over templates).",
    )
    fold: int = Field(0, ge=0, le=3, description="Held-out fold for split=cv.")
    train_queries: int | None = Field(None, ge=2, le=113, description="Use only the first N training queries.")
    episodes: int = Field(3, ge=1, le=50, description="Sampling walks per training query.")
    updates: int = Field(4000, ge=10, le=200_000, description="Gradient steps.")
    seed: int = Field(0, ge=0)
    sf: float = Field(0.01, gt=0, le=1000, description="tpch: the scale factor the query parameters are drawn for.")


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
