"""Requests and responses of the optimizer router."""

from __future__ import annotations

import uuid
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from rlqopt.optimizer.cost_models import COST_MODELS
from rlqopt.optimizer.enumerators import ENUMERATORS

_MAX_SQL = 100_000


def _enumerator(name: str) -> str:
    if name.lower() not in ENUMERATORS:
        raise ValueError(f"unknown enumerator {name!r}; choose one of {', '.join(ENUMERATORS)}")
    return name.lower()


def _cost_model(name: str) -> str:
    if name.lower() not in COST_MODELS:
        raise ValueError(f"unknown cost model {name!r}; choose one of {', '.join(COST_MODELS)}")
    return name.lower()


def _model(value: str) -> str:
    if value == "active":
        return value
    try:
        return str(uuid.UUID(value))
    except ValueError:
        raise ValueError(f"model must be 'active' or a model id (a UUID), got {value!r}") from None


EnumeratorName = Annotated[str, AfterValidator(_enumerator)]
CostModelName = Annotated[str, AfterValidator(_cost_model)]
ModelChoice = Annotated[str, AfterValidator(_model)]


class PlanOptions(BaseModel):
    """What both /optimize and /explain take: the statement and how to plan it."""

    model_config = ConfigDict(extra="forbid")

    sql: str = Field(min_length=1, max_length=_MAX_SQL, description="One SELECT statement.")
    enumerator: EnumeratorName = Field("dpccp", description=f"Join enumerator: one of {', '.join(ENUMERATORS)}.")
    cost_model: CostModelName = Field("cm1", description=f"Cost model to minimise: one of {', '.join(COST_MODELS)}.")
    min_relations: int = Field(3, ge=2, le=64, description="Blocks with fewer relations are left as written.")
    model: ModelChoice | None = Field(
        None,
        description="Plan with a trained model instead of `enumerator`: a model id, or 'active' for the active model "
        "(falling back to `enumerator` when none is active or it cannot be loaded). The model's own cost model is "
        "used; an explicit, different `cost_model` is refused.",
    )


class OptimizeRequest(PlanOptions):
    compare: list[EnumeratorName] = Field(
        default_factory=list, max_length=len(ENUMERATORS), description="Other enumerators to run for comparison."
    )


class PlanNode(BaseModel):
    """A join tree: a leaf names a relation (alias and base table); an inner node joins `left` and `right`."""

    relation: str | None = None
    table: str | None = None
    left: PlanNode | None = None
    right: PlanNode | None = None


class Alternative(BaseModel):
    enumerator: str
    sql: str
    changed: bool
    reason: str | None
    cost: float | None = Field(description="Estimated cost under the request's cost model.")
    planning_ms: float
    plan: PlanNode | None


class PlannerUsed(BaseModel):
    """Which planner produced the rewrite, so a client asking for a model can tell whether it got one."""

    planner: str = Field(description="What planned the statement: 'learned', or the classical enumerator's name.")
    model_id: uuid.UUID | None = Field(description="The trained model that planned it, when one did.")
    planner_note: str | None = Field(description="Why the requested model was not used, when it was not.")


class OptimizeResponse(PlannerUsed):
    sql: str = Field(description="The rewritten statement (the original text when unchanged).")
    changed: bool
    reason: str | None = Field(description="Why the statement was left as written, when it was.")
    dialect: str
    enumerator: str
    cost_model: str
    planning_ms: float
    relations: int = Field(description="Relations in the largest reordered block.")
    plan: PlanNode | None = Field(description="The join tree of the largest reordered block.")
    costs: dict[str, float] = Field(description="Estimated cost of that plan under every cost model.")
    compare: list[Alternative] = []


class EngineExplain(BaseModel):
    sql: str
    forced_join_order: bool = Field(description="Whether the engine was told to keep the written join order.")
    rows: float = Field(description="The engine's estimated result rows.")
    cost: float = Field(description="The engine's estimated cost (DuckDB: the sum of estimated cardinalities).")
    join_tree: Any = Field(description="Join shape the engine will run: a table name, or a [left, right] pair.")
    plan: Any = Field(description="The engine's EXPLAIN (FORMAT JSON) output, as it gave it.")


class ExplainResponse(PlannerUsed):
    changed: bool
    reason: str | None
    dialect: str
    original: EngineExplain
    rewrite: EngineExplain
