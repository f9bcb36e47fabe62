"""Golden join problems for the enumerators: brute-force optima, computed once and committed as a fixture.

The fixture (`tests/fixtures/optimizer/enumerator_golden.yaml`) holds each problem itself, sqlglot-style:
the query as SQL, and the catalog it runs on (table sizes, filtered rows, join selectivities, indexes),
not a generator seed, so it stays valid when `optimizer.synthetic.random_problem` changes; tests extract
the query's join graph from the SQL (`synthetic.problem`, through the planner's own extractor) and
compare the enumerators' costs to the stored optimum. Regenerate (only when the cost models change):

    .venv/bin/python -m tests.enumerator_golden
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import Any

import yaml

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import COST_MODELS, CostModel
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.synthetic import FixedEstimator, problem, problem_sql, random_problem

GOLDEN = Path(__file__).parent / "fixtures" / "optimizer" / "enumerator_golden.yaml"
# (relations, extra edges): trees, a few chords, near-cliques; small enough for the brute force below.
SHAPES = ((4, 0), (5, 0), (5, 3), (6, 1), (6, 8), (7, 0), (7, 4), (8, 2), (8, 12), (9, 3))


def brute_force(ctx: PlanningContext, model: CostModel, shape: str = "bushy", vertices: Sequence[int] = ()) -> float:
    """Cheapest cross-product-free plan of the given shape, by enumerating every split of every set.

    ``vertices`` (default: every relation on its own) are disjoint relation masks, each a fixed sub-plan
    of cost 0: the cost of finishing a partly contracted query. Sets are unions of vertices; a split's
    sides must be connected and joined by an edge.
    """
    graph = ctx.graph
    units = list(vertices) or [1 << i for i in range(graph.n)]
    fixed = set(units)

    def unions(mask: int) -> list[int]:  # the units inside ``mask``
        return [u for u in units if u & mask]

    @cache
    def best(mask: int) -> float:
        if mask in fixed:
            return 0.0
        inside = unions(mask)
        out = float("inf")
        for pick in range(1, (1 << len(inside)) - 1):
            sub = sum(u for k, u in enumerate(inside) if pick >> k & 1)
            rest = mask ^ sub
            if graph.connected(sub) and graph.connected(rest) and graph.neighbours(sub) & rest:
                leafy = {"bushy": True, "left": rest in fixed, "right": sub in fixed}[shape]
                if leafy:
                    out = min(out, best(sub) + best(rest) + model.join(ctx, sub, rest))
        return out

    return best(sum(units))


def spec_of(graph: QueryGraph, est: FixedEstimator) -> dict[str, Any]:
    """The arguments `synthetic.problem` rebuilds ``graph`` and ``est`` from, as plain YAML data."""
    tables = est.catalog.tables
    joins = []
    for e in graph.edges:
        assert e.columns is not None
        a, b = (e.columns[0].alias, e.columns[1].alias)
        if e.columns[0].column == "id":  # `a.b_id = b.id`: b is the side joined on its id
            a, b = b, a
        joins.append([a, b, est.selectivity[frozenset((a, b))]])
    indexed = {}
    for table, (_, _, index_cols) in tables.items():
        others = [b for a, b, _ in joins if a == table and f"{b}_id" in index_cols]
        if "id" in index_cols:
            others += [a for a, b, _ in joins if b == table]
        indexed[table] = sorted(others)
    return {
        "sql": problem_sql({t: rows for t, (rows, _, _) in tables.items()}, {(a, b): s for a, b, s in joins}),
        "base": {t: rows for t, (rows, _, _) in tables.items()},
        "filtered": dict(est.filtered),
        "joins": joins,
        "indexed": indexed,
    }


def problem_of(spec: dict[str, Any]) -> tuple[QueryGraph, FixedEstimator]:
    return problem(
        spec["base"],
        spec["filtered"],
        {(a, b): float(s) for a, b, s in spec["joins"]},
        {t: set(others) for t, others in spec["indexed"].items()},
        spec["sql"],
    )


def load_golden() -> list[dict[str, Any]]:
    cases: list[dict[str, Any]] = yaml.safe_load(GOLDEN.read_text())
    return cases


def generate() -> list[dict[str, Any]]:
    cases = []
    for seed, (n, extra) in enumerate(SHAPES):
        spec = spec_of(*random_problem(n, random.Random(1000 + seed), extra_edges=extra))
        ctx = PlanningContext(*problem_of(spec))
        optimum = {name: brute_force(ctx, model) for name, model in sorted(COST_MODELS.items())}
        left = {name: brute_force(ctx, model, "left") for name, model in sorted(COST_MODELS.items())}
        cases.append({"name": f"n{n}-extra{extra}", **spec, "optimum": optimum, "left_deep_optimum": left})
    return cases


if __name__ == "__main__":
    header = (
        "# Each query (SQL and its catalog) with its brute-force optimal plan cost per cost model, bushy and left-deep;"
        " written by `python -m tests.enumerator_golden`.\n"
    )
    GOLDEN.write_text(header + yaml.safe_dump(generate(), sort_keys=False, width=120, default_flow_style=None))
    print(f"wrote {GOLDEN}")
