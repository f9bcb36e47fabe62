"""Optimizer: rewrite a SELECT with a chosen join order, and EXPLAIN the original and the rewrite side by side.

The statement is parsed and its tables checked against the catalog before the optimizer sees it,
so a bad request gets a 422 naming `sql` rather than an "unchanged" answer with a buried reason;
the SELECT is never executed, only EXPLAINed. Planning also reads the named tables' statistics
(`Connector.stats`): catalog queries, an ANALYZE of a PostgreSQL table never analysed, and on
DuckDB a bounded sample in a temporary table that the query's predicates are counted on.

With `model`, a trained model plans instead of the named enumerator. A model id
the client names must work (404/422 otherwise); 'active' follows the proxy's rule
instead, falling back to the enumerator, and the response says which planned.
"""

from __future__ import annotations

import uuid

from fastapi import APIRouter, Depends, Request
from sqlglot import exp, parse
from sqlglot.errors import SqlglotError
from starlette.concurrency import run_in_threadpool

from rlqopt.connectors.base import Connector, ConnectorError, ExplainResult
from rlqopt.connectors.identifiers import Names
from rlqopt.optimizer.api import Rewrite, default_estimator, plan_query
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import COST_MODELS, plan_cost
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.plan import Leaf, Plan
from rlqopt.rl import ModelLoadError
from rlqopt.server.active_model import PlannerChoice, active_choice, classical, model_choice
from rlqopt.server.api.auth import require_token
from rlqopt.server.api.problems import Problem, responses
from rlqopt.server.api.schemas.optimizer import (
    Alternative,
    EngineExplain,
    ExplainResponse,
    OptimizeRequest,
    OptimizeResponse,
    PlanNode,
    PlanOptions,
)
from rlqopt.server.api.state import ApiState, get_state

router = APIRouter(prefix="/v1", tags=["optimizer"], dependencies=[Depends(require_token)])


def check_select(sql: str, connector: Connector) -> None:
    """422 unless `sql` is one query over tables the catalog knows (CTE names excepted)."""
    try:
        statements = [s for s in parse(sql, read=connector.dialect) if s is not None]
    except SqlglotError as exc:
        raise Problem(422, "Invalid SQL", f"cannot parse: {str(exc).splitlines()[0]}", field="body.sql") from None
    if len(statements) != 1 or not isinstance(statements[0], exp.Query):
        kinds = ", ".join(s.key.upper() for s in statements) or "nothing"
        raise Problem(422, "Invalid SQL", f"expected one SELECT statement, got {kinds}", field="body.sql")
    statement = statements[0]
    ctes = {cte.alias_or_name for cte in statement.find_all(exp.CTE)}
    known = Names(connector.dialect, connector.tables())  # bound as the engine binds: unquoted names fold
    for table in statement.find_all(exp.Table):
        quoted = isinstance(table.this, exp.Identifier) and bool(table.this.quoted)
        if table.name not in ctes and known.find(table.name, quoted=quoted) is None:
            raise Problem(422, "Unknown table", f"table {table.name!r} does not exist", field="body.sql")


def plan_tree(plan: Plan | None, graph: QueryGraph | None) -> PlanNode | None:
    if plan is None or graph is None:
        return None
    if isinstance(plan, Leaf):
        rel = graph.relations[plan.rel]
        return PlanNode(relation=rel.alias, table=rel.table)
    return PlanNode(left=plan_tree(plan.left, graph), right=plan_tree(plan.right, graph))


def _largest_graph(rewrite: Rewrite) -> QueryGraph | None:
    planned = [b for b in rewrite.blocks if b.plan is not None and b.plan is rewrite.plan]
    return planned[0].graph if planned else None


def _costs(rewrite: Rewrite, connector: Connector) -> dict[str, float]:
    graph = _largest_graph(rewrite)
    if rewrite.plan is None or graph is None:
        return {}
    ctx = PlanningContext(graph, default_estimator(connector))
    return {name: plan_cost(rewrite.plan, model, ctx) for name, model in COST_MODELS.items()}


def choose_planner(body: PlanOptions, state: ApiState) -> tuple[PlannerChoice, str | None]:
    """The planner the request asks for, and why the requested model was not used when it was not."""
    requested = classical(body.enumerator, body.cost_model)
    if body.model is None:
        return requested, None
    if body.model == "active":
        found, why = active_choice(state.store.active_model(), state.connector)
        if found is None:
            return requested, why
        choice = found
    else:
        record = state.store.get_model(uuid.UUID(body.model))
        if record is None:
            raise Problem(404, "Not found", f"no model {body.model}", field="body.model")
        try:
            choice = model_choice(record, state.connector)
        except ModelLoadError as exc:
            raise Problem(422, "Model cannot be used", str(exc), field="body.model") from None
    if "cost_model" in body.model_fields_set and body.cost_model != choice.cost_model:
        raise Problem(
            422,
            "Cost model mismatch",
            f"model {choice.model_id} was trained for cost model {choice.cost_model!r}, not {body.cost_model!r}",
            field="body.cost_model",
        )
    return choice, None


def _plan(body: PlanOptions, connector: Connector, choice: PlannerChoice) -> Rewrite:
    return plan_query(
        body.sql,
        dialect=connector.dialect,
        connector=connector,
        enumerator=choice.enumerator,
        cost_model=choice.cost_model,
        min_relations=body.min_relations,
        estimator=choice.estimator,  # a latency-trained model's corrected cardinalities
    )


def _optimize(body: OptimizeRequest, state: ApiState) -> OptimizeResponse:
    connector = state.connector
    check_select(body.sql, connector)
    choice, note = choose_planner(body, state)
    rewrite = _plan(body, connector, choice)
    alternatives = []
    for name in body.compare:
        alt = _plan(body, connector, classical(name, choice.cost_model))
        alternatives.append(
            Alternative(
                enumerator=name,
                sql=alt.sql,
                changed=alt.changed,
                reason=alt.reason,
                cost=alt.cost,
                planning_ms=alt.planning_s * 1000,
                plan=plan_tree(alt.plan, _largest_graph(alt)),
            )
        )
    return OptimizeResponse(
        sql=rewrite.sql,
        changed=rewrite.changed,
        reason=rewrite.reason,
        dialect=connector.dialect,
        enumerator=body.enumerator,
        planner=choice.planner,
        model_id=choice.model_id,
        planner_note=note,
        cost_model=choice.cost_model,
        planning_ms=rewrite.planning_s * 1000,
        relations=rewrite.relations,
        plan=plan_tree(rewrite.plan, _largest_graph(rewrite)),
        costs=_costs(rewrite, connector),
        compare=alternatives,
    )


@router.post("/optimize", response_model=OptimizeResponse, responses=responses(401, 404, 413, 422))
async def optimize(body: OptimizeRequest, request: Request) -> OptimizeResponse:
    """Rewrite the statement with the chosen join order; run the rewrite with the engine's join reordering off."""
    return await run_in_threadpool(_optimize, body, get_state(request))


def _explain(body: PlanOptions, state: ApiState) -> ExplainResponse:
    connector = state.connector
    check_select(body.sql, connector)
    choice, note = choose_planner(body, state)
    rewrite = _plan(body, connector, choice)
    try:
        original = connector.explain(body.sql)
        rewritten = connector.explain_with_join_order(rewrite.sql)
    except ConnectorError as exc:
        raise Problem(422, "Engine rejected the statement", str(exc), field="body.sql") from None
    return ExplainResponse(
        planner=choice.planner,
        model_id=choice.model_id,
        planner_note=note,
        changed=rewrite.changed,
        reason=rewrite.reason,
        dialect=connector.dialect,
        original=_engine_explain(body.sql, original, forced_join_order=False),
        rewrite=_engine_explain(rewrite.sql, rewritten, forced_join_order=True),
    )


def _engine_explain(sql: str, result: ExplainResult, *, forced_join_order: bool) -> EngineExplain:
    return EngineExplain(
        sql=sql,
        forced_join_order=forced_join_order,
        rows=result.rows,
        cost=result.cost,
        join_tree=result.join_tree,
        plan=result.raw,
    )


@router.post("/explain", response_model=ExplainResponse, responses=responses(401, 404, 413, 422))
async def explain(body: PlanOptions, request: Request) -> ExplainResponse:
    """The engine's EXPLAIN of the original (its own join order) and of the rewrite (the written order forced)."""
    return await run_in_threadpool(_explain, body, get_state(request))
