"""What a training asks for and where it reports: the request, its errors, and the progress sink.

The CLI's flags and the API's body both map onto a `TrainingRequest`; the training job sends it to a child
process as a dict. `Progress` is what `optimizer.training.pipeline.train_model` reports to: rich bars in the
CLI, throttled events in a job.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, Protocol

from rlqopt.optimizer.cost_models import get_cost_model
from rlqopt.optimizer.latency import LatencyConfig
from rlqopt.optimizer.learned import TrainConfig
from rlqopt.optimizer.training.workload import SPLITS

Objective = Literal["cost", "latency"]


class RequestError(ValueError):
    """A training option is invalid; ``option`` names it (the CLI's flag without dashes, the API's field)."""

    def __init__(self, option: str, message: str) -> None:
        super().__init__(message)
        self.option = option


class MissingTablesError(ValueError):
    """No query of the workload can be planned on this database: its tables are missing or named differently."""


class TrainingStopped(Exception):
    """The stop predicate said stop; raised between steps, nothing is saved."""


@dataclass(frozen=True)
class TrainingRequest:
    """Everything `train_model` needs besides the database and the workload; CLI flags and API body map onto it."""

    workload: str = "job"  # the workload's name, for the record (the caller resolves it to a `Workload`)
    cost_model: str = "cm1"  # what the planner minimises, or (objective latency) what it is pre-trained on
    objective: Objective = "cost"
    split: str = "random"
    fold: int = 0
    train_queries: int | None = None
    cardinality_features: bool = True
    train: TrainConfig = field(default_factory=TrainConfig)
    latency: LatencyConfig = field(default_factory=LatencyConfig)
    latency_queries: int | None = None  # objective latency: execute plans of only the first N training queries

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise RequestError("split", f"split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if self.objective not in ("cost", "latency"):
            raise RequestError("objective", f"objective must be 'cost' or 'latency', got {self.objective!r}")
        if self.fold < 0:
            raise RequestError("fold", f"fold must be >= 0, got {self.fold}")
        try:
            get_cost_model(self.cost_model)
        except ValueError as exc:
            raise RequestError("cost-model", str(exc)) from None

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["train"] = self.train.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainingRequest:
        train = dict(data["train"])
        train["hidden"] = tuple(train["hidden"])
        return cls(**{**data, "train": TrainConfig(**train), "latency": LatencyConfig(**data["latency"])})


class Progress(Protocol):
    """Where `train_model` reports: a phase with the number of steps it has, then one call per step."""

    def phase(self, name: str, total: int) -> None: ...

    def advance(self) -> None: ...


class ThrottledProgress:
    """A `Progress` that emits (kind, data) records: each phase start, then at most one "progress" per interval."""

    def __init__(self, emit: Callable[[str, dict[str, Any]], None], interval_s: float = 1.0) -> None:
        self.emit = emit
        self.interval_s = interval_s
        self.name, self.total, self.done, self._last = "", 0, 0, 0.0

    def phase(self, name: str, total: int) -> None:
        self.name, self.total, self.done, self._last = name, total, 0, time.monotonic()
        self.emit("phase", {"phase": name, "total": total})

    def advance(self) -> None:
        self.done += 1
        now = time.monotonic()
        if self.done == self.total or now - self._last >= self.interval_s:
            self._last = now
            self.emit("progress", {"phase": self.name, "done": self.done, "total": self.total})
