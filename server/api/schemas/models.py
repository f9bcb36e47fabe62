"""Requests and responses of the models router (training the learned join optimizer)."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.jobs.store import ModelRecord

Workload = Literal["job", "tpch"]
Objective = Literal["cm1", "cm2", "cm3", "latency"]


class TrainRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    workload: Workload = Field(description="Query workload to train on (queries are read from the shared workloads).")
    split: Literal["random", "template"] = Field("random", description="How queries are split into train and test.")
    objective: Objective = Field("cm1", description="A cost model to minimise, or measured latency on the engine.")
    train_queries: int = Field(50, ge=2, le=500, description="Number of training queries.")
    seed: int = Field(0, ge=0)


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
