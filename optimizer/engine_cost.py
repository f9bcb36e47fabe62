"""The engine's own cost of a forced plan: EXPLAIN's total cost of the join with its order fixed.

Unlike CM1-CM3 this is not a sum of per-join terms, so no DP can optimise it;
it prices finished plans (the benchmark's fifth column). On PostgreSQL it is
the planner's Total Cost with `join_collapse_limit=1`, operators still chosen
by the planner (there is no pg_hint_plan here); DuckDB has no cost model and
reports its summed estimated cardinalities instead (see `ExplainResult`).
"""

from __future__ import annotations

from sqlglot import exp

from rlqopt.connectors import Connector
from rlqopt.optimizer.cardinality import has_param
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.plan import Plan
from rlqopt.optimizer.rewrite import render_from


def forced_join_sql(plan: Plan, graph: QueryGraph, dialect: str) -> str:
    """The block's join alone: the plan's FROM with the relations' local predicates."""
    local = [p for rel in graph.relations for p in rel.predicates]
    where = f" WHERE {exp.and_(*[p.copy() for p in local]).sql(dialect)}" if local else ""
    return f"SELECT 1 FROM {render_from(plan, graph, dialect)}{where}"


def engine_cost(plan: Plan, graph: QueryGraph, connector: Connector) -> float:
    sql = forced_join_sql(plan, graph, connector.dialect)
    predicates = [p for rel in graph.relations for p in rel.predicates] + [e.predicate for e in graph.edges]
    if any(has_param(p) for p in predicates):
        raise ValueError("the engine cannot cost a plan whose predicates hold unbound parameters")
    return connector.explain_with_join_order(sql).cost
