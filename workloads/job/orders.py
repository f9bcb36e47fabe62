"""Random valid join orders for a JOB query, written as explicit JOIN syntax the engines will not reorder.

The workload report uses them to show how far a query's runtime moves with the join order, i.e. that
there is something to optimise. "Valid" means left-deep and free of cross products: each relation
joins one already in the tree through at least one join predicate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sqlglot
from sqlglot import exp

from rlqopt.connectors.base import Dialect


@dataclass(frozen=True)
class JoinGraph:
    """The relations (alias -> table), join predicates and remaining filters of a select-project-join query."""

    relations: dict[str, str]
    joins: list[exp.Expr]  # column = column across two aliases
    filters: list[exp.Expr]
    select: exp.Select


def _aliases(pred: exp.Expr) -> set[str]:
    return {c.table for c in pred.find_all(exp.Column)}


def join_graph(sql_text: str) -> JoinGraph:
    """Split a comma-join query (like every JOB query) into relations, join predicates and filters."""
    tree = sqlglot.parse_one(sql_text, read="postgres")
    explicit = [
        j for j in tree.args.get("joins") or [] if j.args.get("on") or j.args.get("using") or j.args.get("kind")
    ]
    if not isinstance(tree, exp.Select) or explicit:
        raise ValueError("expected a SELECT over a comma-separated FROM list")
    relations = {t.alias_or_name: t.name for t in tree.find_all(exp.Table)}
    where = tree.find(exp.Where)
    conjuncts = (
        list(where.this.flatten()) if where and isinstance(where.this, exp.And) else ([where.this] if where else [])
    )
    joins: list[exp.Expr] = [
        c
        for c in conjuncts
        if isinstance(c, exp.EQ) and isinstance(c.this, exp.Column) and isinstance(c.expression, exp.Column)
        and len(_aliases(c)) == 2
    ]  # fmt: skip
    filters = [c for c in conjuncts if all(c is not j for j in joins)]
    return JoinGraph(relations, joins, filters, tree)


def random_order(graph: JoinGraph, rng: np.random.Generator) -> list[str]:
    """A uniformly random start, then a random neighbour of the tree built so far at each step."""
    aliases = list(graph.relations)
    order = [aliases[int(rng.integers(len(aliases)))]]
    while len(order) < len(aliases):
        placed = set(order)
        frontier = sorted({a for j in graph.joins for a in _aliases(j) if a not in placed and _aliases(j) & placed})
        if not frontier:
            raise ValueError(f"join graph is disconnected: {sorted(set(aliases) - placed)} unreachable")
        order.append(frontier[int(rng.integers(len(frontier)))])
    return order


def with_join_order(graph: JoinGraph, order: list[str], dialect: Dialect = "postgres") -> str:
    """The query with its FROM list as ``a JOIN b ON … JOIN c ON …`` in `order`, filters left in WHERE."""
    if sorted(order) != sorted(graph.relations):
        raise ValueError(f"order {order} does not list the query's relations {sorted(graph.relations)}")

    # The FROM list's own table nodes, so a quoted name ("PostLinks") stays quoted.
    sources = {t.alias_or_name: t for t in graph.select.find_all(exp.Table)}

    def table(alias: str) -> exp.Expr:
        return sources[alias].copy()

    tree = graph.select.copy()
    tree.set("from_", exp.From(this=table(order[0])))
    placed = {order[0]}
    joins = []
    for alias in order[1:]:
        placed.add(alias)
        on = [j for j in graph.joins if _aliases(j) <= placed and alias in _aliases(j)]
        joins.append(exp.Join(this=table(alias), on=exp.and_(*on)))
    tree.set("joins", joins)
    tree.set("where", exp.Where(this=exp.and_(*graph.filters)) if graph.filters else None)
    return tree.sql(dialect=dialect)
