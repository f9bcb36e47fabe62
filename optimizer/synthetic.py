"""Join problems with given cardinalities, no engine needed.

The thesis's cost-model experiments depend on the estimator only through
sub-join sizes, so a graph with fixed base sizes and per-edge selectivities
(independence assumed) is enough to exercise enumerators and cost models, and
to build random workloads whose optimum is known by brute force.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from sqlglot import exp, parse_one

from rlqopt.optimizer.cardinality import Estimate
from rlqopt.optimizer.extract import extract
from rlqopt.optimizer.graph import QueryGraph, bits


@dataclass(frozen=True)
class FixedCatalog:
    """Tables as (rows, columns, indexed columns)."""

    tables: dict[str, tuple[int, tuple[str, ...], frozenset[str]]]

    def columns(self, table: str) -> list[str] | None:
        return list(self.tables[table][1]) if table in self.tables else None

    def rows(self, table: str) -> int:
        return self.tables[table][0]

    def ndv(self, table: str, column: str) -> int:
        return self.tables[table][0]

    def indexed(self, table: str) -> frozenset[str]:
        return self.tables[table][2]


@dataclass(frozen=True)
class FixedEstimator:
    """Rows = Π filtered rows × Π selectivity of each joined pair of aliases within the set."""

    catalog: FixedCatalog
    filtered: dict[str, float]
    selectivity: dict[frozenset[str], float]
    name: str = field(default="fixed")

    def prepare(self, graph: QueryGraph) -> None:
        return None

    def estimate(self, graph: QueryGraph, mask: int) -> Estimate:
        rows = 1.0
        for i in bits(mask):
            rows *= self.filtered[graph.relations[i].alias]
        for e in {frozenset((e.left, e.right)) for e in graph.edges_within(mask)}:
            a, b = sorted(e)
            rows *= self.selectivity[frozenset((graph.relations[a].alias, graph.relations[b].alias))]
        return Estimate(max(1.0, rows), "fixed")


def problem_sql(base: dict[str, int], joins: dict[tuple[str, str], float]) -> str:
    """The query of a `problem`: its tables in a FROM list, and each join `(a, b)` as `a.b_id = b.id`."""
    preds = [f"{a}.{b}_id = {b}.id" for a, b in joins]
    return f"SELECT 1 FROM {', '.join(base)} WHERE {' AND '.join(preds)}"


def problem(
    base: dict[str, int],
    filtered: dict[str, float],
    joins: dict[tuple[str, str], float],
    indexed: dict[str, set[str]] | None = None,
    sql: str | None = None,
) -> tuple[QueryGraph, FixedEstimator]:
    """A graph over tables named like their aliases, joined `a.b_id = b.id`-style on each edge.

    `indexed` maps a table to the other tables whose join column on its side is indexed. The graph is
    extracted from `sql` (default `problem_sql`'s text), as the planner extracts a user's query.
    """
    cols: dict[str, set[str]] = {t: {"id"} for t in base}
    index_cols: dict[str, set[str]] = {t: set() for t in base}
    for a, b in joins:
        cols[a].add(f"{b}_id")
    for table, others in (indexed or {}).items():
        for other in others:
            index_cols[table].add("id" if (other, table) in joins else f"{other}_id")
    catalog = FixedCatalog({t: (rows, tuple(sorted(cols[t])), frozenset(index_cols[t])) for t, rows in base.items()})
    select = parse_one(problem_sql(base, joins) if sql is None else sql)
    assert isinstance(select, exp.Select)
    graph = extract(select, catalog.columns).graph
    sel = {frozenset(pair): s for pair, s in joins.items()}
    found = {frozenset((e.columns[0].alias, e.columns[1].alias)) for e in graph.edges if e.columns is not None}
    if found != set(sel) or len(graph.edges) != len(sel):
        raise ValueError(f"the query joins {sorted(map(sorted, found))}, the statistics {sorted(map(sorted, sel))}")
    return graph, FixedEstimator(catalog, dict(filtered), sel)


def random_problem(n: int, rng: random.Random, extra_edges: int = 0) -> tuple[QueryGraph, FixedEstimator]:
    """A random connected problem: a random spanning tree plus `extra_edges` chords, sizes log-uniform."""
    names = [f"r{i}" for i in range(n)]
    base = {t: int(10 ** rng.uniform(1, 6)) for t in names}
    filtered = {t: max(1.0, base[t] * 10 ** rng.uniform(-2, 0)) for t in names}
    joins: dict[tuple[str, str], float] = {}
    for i in range(1, n):
        j = rng.randrange(i)
        joins[(names[i], names[j])] = 1.0 / max(base[names[i]], base[names[j]]) * 10 ** rng.uniform(0, 1)
    for _ in range(extra_edges):
        i, j = rng.sample(range(n), 2)
        if (names[i], names[j]) not in joins and (names[j], names[i]) not in joins:
            joins[(names[i], names[j])] = 10 ** rng.uniform(-4, 0)
    indexed: dict[str, set[str]] = {t: set() for t in names}
    for a, b in joins:
        if rng.random() < 0.5:
            indexed[a].add(b)  # a.b_id
        if rng.random() < 0.8:
            indexed[b].add(a)  # b.id
    return problem(base, filtered, joins, indexed)
