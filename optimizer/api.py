"""`plan_query`: the one entry point the proxy and the HTTP service call.

It never raises on SQL it cannot handle: any block it cannot reorder safely is
left as written and the statement comes back unchanged with the reason, so
the caller can always forward the original text.

The join order comes from a classical enumerator named in the registry, or from
any callable with the enumerators' signature (a learned planner's
`LearnedPlanner.enumerator()`), so callers plan with a trained model through the
same entry point and get the same reasons back when a block is left alone.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import sqlglot
from sqlglot import exp
from sqlglot.errors import ParseError

from rlqopt.connectors import Connector
from rlqopt.optimizer.cardinality import Estimator, StatisticsEstimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel, get_cost_model, plan_cost
from rlqopt.optimizer.enumerators import Enumerator, enumerate_plan, get_enumerator
from rlqopt.optimizer.extract import Block
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.plan import Plan, validate
from rlqopt.optimizer.rewrite import PLACEHOLDER, apply_plans, find_blocks

_DEFAULT_ESTIMATORS: weakref.WeakKeyDictionary[Connector, StatisticsEstimator] = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class BlockPlan:
    """One SELECT block's outcome: planned (plan and cost set) or left as written (reason set)."""

    relations: int
    graph: QueryGraph | None
    plan: Plan | None
    cost: float | None
    reason: str | None


@dataclass(frozen=True)
class Rewrite:
    sql: str
    changed: bool
    reason: str | None
    planning_s: float
    plan: Plan | None  # the plan of the largest rewritten block
    relations: int  # relations in the largest block
    cost: float | None = None
    blocks: tuple[BlockPlan, ...] = ()


def default_estimator(connector: Connector) -> StatisticsEstimator:
    """One statistics estimator per connector, so its catalog is reused (and kept current) across queries.

    Serving plans with it: it never scans a table. Harnesses that need exact counts pass a
    `TextbookEstimator` to `plan_query` instead. `default_estimator(c).catalog.warm()` reads every
    table's statistics in the background when a connection opens.
    """
    est = _DEFAULT_ESTIMATORS.get(connector)
    if est is None:
        est = _DEFAULT_ESTIMATORS[connector] = StatisticsEstimator(connector)
    return est


def _plan_block(enumerator: str | Enumerator, ctx: PlanningContext, model: CostModel) -> tuple[Plan, float]:
    """The plan and its cost; a caller-supplied search is validated, since nothing else vouches for its output."""
    if isinstance(enumerator, str):
        result = enumerate_plan(enumerator, ctx, model)
        return result.plan, result.cost
    plan = enumerator(ctx, model, 0)
    validate(plan, ctx.graph)
    return plan, plan_cost(plan, model, ctx)


def plan_query(
    sql: str,
    *,
    dialect: str,
    connector: Connector,
    enumerator: str | Enumerator = "dpccp",
    cost_model: str = "cm1",
    min_relations: int = 3,
    estimator: Estimator | None = None,
) -> Rewrite:
    """Reorder the joins of every reorderable block of `sql`.

    `enumerator` is a registry name or a search with the enumerators' signature (ctx, cost model, seed) -> Plan;
    an error a search raises leaves the statement unchanged with an "optimizer error: ..." reason.
    """
    start = time.perf_counter()

    def unchanged(reason: str, blocks: tuple[BlockPlan, ...] = (), relations: int = 0) -> Rewrite:
        return Rewrite(sql, False, reason, time.perf_counter() - start, None, relations, None, blocks)

    try:
        if isinstance(enumerator, str):
            get_enumerator(enumerator)
        model = get_cost_model(cost_model)
    except ValueError as exc:
        return unchanged(str(exc))
    if PLACEHOLDER in sql:
        return unchanged(f"the text contains the reserved name {PLACEHOLDER!r}")
    try:
        statements = sqlglot.parse(sql, read=dialect)
    except (ParseError, ValueError) as exc:  # ValueError: unknown dialect
        return unchanged(f"cannot parse: {str(exc).splitlines()[0]}")
    present = [s for s in statements if s is not None]
    if len(present) != 1:
        return unchanged(f"expected one statement, got {len(present)}")
    statement = present[0]
    if not isinstance(statement, exp.Query):
        return unchanged(f"not a query: {statement.key.upper()}")
    try:
        est = estimator or default_estimator(connector)
        found = find_blocks(statement, est.catalog.columns)
        outcomes: list[BlockPlan] = []
        planned: list[tuple[Block, Plan]] = []
        for item in found:
            block = item.block
            if block is None:
                outcomes.append(BlockPlan(0, None, None, None, item.reason))
                continue
            graph = block.graph
            if graph.n < min_relations:
                outcomes.append(BlockPlan(graph.n, graph, None, None, f"{graph.n} relations < {min_relations}"))
            elif len(graph.components()) > 1:
                outcomes.append(BlockPlan(graph.n, graph, None, None, "join graph is disconnected (cross product)"))
            else:
                plan, cost = _plan_block(enumerator, PlanningContext(graph, est), model)
                outcomes.append(BlockPlan(graph.n, graph, plan, cost, None))
                planned.append((block, plan))
        blocks = tuple(outcomes)
        largest = max(blocks, key=lambda b: b.relations, default=None)
        relations = largest.relations if largest else 0
        if not planned:
            reasons = "; ".join(dict.fromkeys(b.reason for b in blocks if b.reason))
            return unchanged(reasons or "no SELECT block", blocks, relations)
        new_sql = apply_plans(statement, planned, dialect)
    except Exception as exc:  # the contract is "never raise": the caller forwards the original text
        return unchanged(f"optimizer error: {type(exc).__name__}: {exc}")
    best = max((b for b in blocks if b.plan is not None), key=lambda b: b.relations)
    return Rewrite(new_sql, True, None, time.perf_counter() - start, best.plan, best.relations, best.cost, blocks)
