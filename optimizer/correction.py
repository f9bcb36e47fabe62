"""Learning cardinality corrections from executions (LEO-style adjustment factors; thesis §5.4).

An estimator's sub-join sizes are wrong in systematic ways: columns that are correlated, join keys whose
fan-out is skewed, filters the statistics misjudge. Every executed plan shows the truth: EXPLAIN ANALYZE
reports the rows each join and each scan actually produced. With y(M) = log(actual(M) / estimate(M)) for
the sub-join over the relations M, the correction is additive in log space,

    y(M) ~ sum over relations r in M of  b[key(r)]  +  sum over join edges e inside M of  w[key(e)],

where a relation's key is its table and the shape of its local filter (columns and operators, no literals)
and an edge's key is the pair of columns it joins. The factors are fitted by ridge regression over every
observation of a workload, so they carry over to queries that share join keys and filter shapes with the
training ones, and they shrink toward 0 (no correction) where the data says little. `CorrectedEstimator`
multiplies a base estimator's sizes by exp(sum of the factors), so every cost model, enumerator and the DQ
featurizer see corrected cardinalities without knowing it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlglot import exp

from rlqopt.optimizer.cardinality import Estimate, Estimator
from rlqopt.optimizer.catalog import TableFacts
from rlqopt.optimizer.engine_plans import PlanNode, postgres_plan
from rlqopt.optimizer.graph import Edge, QueryGraph, Relation, bits

CORRECTION_NAME = "correction.json"
MAX_LOG_FACTOR = 12.0  # e^12 ~ 1.6e5: a factor beyond this is an outlier, not a correction


# ---------------------------------------------------------------- keys


def relation_key(rel: Relation) -> str:
    """The table and the shape of its local filter: which columns, compared how (literals left out)."""
    shapes = []
    for pred in rel.predicates:
        node = pred.unnest() if isinstance(pred, exp.Paren) else pred
        columns = sorted({c.name.lower() for c in node.find_all(exp.Column)})
        shapes.append(f"{type(node).__name__.lower()}({','.join(columns)})")
    name = "+".join(sorted(t or f"derived:{a}" for a, t in rel.tables)) if rel.kind != "table" else str(rel.table)
    return f"{name.lower()}|{'&'.join(sorted(shapes))}"


def edge_key(graph: QueryGraph, edge: Edge) -> str:
    """The two columns an edge joins (by base table), order-free; a non-column edge by its tables and operator."""
    left, right = graph.relations[edge.left], graph.relations[edge.right]
    if edge.columns is None:
        tables = sorted(str(r.table or r.alias).lower() for r in (left, right))
        return f"{edge.op}:{tables[0]}:{tables[1]}"
    sides = []
    for ref in edge.columns:
        rel = graph.relations[graph.index(ref.alias)]
        table = dict(rel.tables).get(ref.alias) or ref.alias
        sides.append(f"{table.lower()}.{ref.column.lower()}")
    a, b = sorted(sides)
    return f"{a}{edge.op}{b}"


def _terms(graph: QueryGraph, mask: int) -> list[str]:
    """The factor keys that apply to the sub-join over `mask` (relations prefixed r:, edges e:).

    A relation without local predicates gets no term: its size is the table's row count, which the catalog knows.
    """
    terms = [f"r:{relation_key(graph.relations[i])}" for i in bits(mask) if graph.relations[i].predicates]
    terms += [f"e:{edge_key(graph, e)}" for e in graph.edges_within(mask)]
    return terms


# ---------------------------------------------------------------- observations


@dataclass(frozen=True)
class Observation:
    """One sub-join's true size in one query: the relations (a bitmask of the query's graph) and the rows."""

    mask: int
    rows: float


_PG_EARLY_STOP = {"Merge Join", "Limit"}  # may stop reading their inputs before the inputs are exhausted


def postgres_observations(graph: QueryGraph, plan: dict[str, Any]) -> list[Observation]:
    """The actual rows of the joins and scans of a PostgreSQL ``EXPLAIN (ANALYZE, FORMAT JSON)`` plan.

    A count is a sub-join's size only if the node ran once (once per process below a Gather) and to the end,
    unparameterised: a node on the inner side of a nested loop is evaluated per outer row (its rows are per
    probe, filtered by the join), and the inputs of a merge join or a limit may be read only in part. A node
    whose relations are not all vertices of the graph (a subquery's) is skipped.
    """
    out: list[Observation] = []

    def visit(node: PlanNode, complete: bool, processes: int) -> None:
        if node.kind in ("Gather", "Gather Merge"):  # below it each worker and the leader run a copy
            processes = node.workers + 1
        sized = node.alias is not None or (node.is_join and node.mask is not None and node.mask & (node.mask - 1))
        if node.mask and node.actual_rows is not None and complete and sized and node.loops in (1, processes):
            out.append(Observation(node.mask, node.actual_rows * (node.loops or 1)))  # parallel: rows per process
        below = complete and node.kind not in _PG_EARLY_STOP
        for child in node.children:
            # a nested loop's inner side is parameterised by the outer row: its counts are per probe
            visit(child, below and not (node.kind == "Nested Loop" and child.relationship == "Inner"), processes)

    visit(postgres_plan(graph, plan), True, 1)
    return out


def duckdb_observations(graph: QueryGraph, profile: dict[str, Any]) -> list[Observation]:
    """The joins' actual rows in DuckDB's ``EXPLAIN (ANALYZE, FORMAT JSON)`` profile.

    DuckDB names scanned tables, not aliases, and pushes join filters into scans (a scan's count is not the
    relation's filtered size), so only join outputs count, and only where each table appears once in the graph.
    """
    tables: dict[str, list[int]] = {}
    for i, rel in enumerate(graph.relations):
        if rel.table is not None:
            tables.setdefault(rel.table.split(".")[-1].lower(), []).append(i)
    out: list[Observation] = []

    def visit(node: dict[str, Any]) -> int | None:
        masks = [visit(child) for child in node.get("children", [])]
        table = node.get("extra_info", {}).get("Table")
        if isinstance(table, str):
            hits = tables.get(table.split(".")[-1].lower(), [])
            return 1 << hits[0] if len(hits) == 1 else None
        if not masks or any(m is None for m in masks):
            return None
        mask = 0
        for m in masks:
            mask |= m  # type: ignore[operator]
        if "JOIN" in str(node.get("type", "")).upper() and mask & (mask - 1):
            out.append(Observation(mask, float(node.get("intermediate_rows", 0))))
        return mask

    operators = profile.get("operator") if "operator" in profile else [profile]
    for root in operators or []:
        visit(root)
    return out


# ---------------------------------------------------------------- the correction


@dataclass(frozen=True)
class SelectivityCorrection:
    """Log factors by key (see the module docstring) and the base estimator they correct."""

    base: str
    factors: dict[str, float] = field(default_factory=dict)
    observations: int = 0

    def save(self, directory: Path) -> Path:
        path = Path(directory) / CORRECTION_NAME
        payload = {"base": self.base, "observations": self.observations, "factors": self.factors}
        path.write_text(json.dumps(payload, indent=1, sort_keys=True))
        return path

    @classmethod
    def load(cls, directory: Path) -> SelectivityCorrection | None:
        """The correction saved beside a model, or None when the model has none."""
        path = Path(directory) / CORRECTION_NAME
        if not path.is_file():
            return None
        data = json.loads(path.read_text())
        return cls(str(data["base"]), {str(k): float(v) for k, v in data["factors"].items()}, int(data["observations"]))


def fit_correction(
    samples: Iterable[tuple[QueryGraph, Sequence[Observation], Callable[[int], float]]],
    base: str,
    alpha: float = 1.0,
) -> SelectivityCorrection:
    """Ridge regression of log(actual / estimate) on the factor keys, over (graph, observations, estimate) triples.

    ``estimate(mask)`` is the base estimator's rows for the graph (`PlanningContext.rows` of a context built on
    it). Keys seen only once are fitted too: the ridge penalty keeps a lone observation from getting its full
    log-ratio unless nothing else explains it.
    """
    from sklearn.linear_model import Ridge

    index: dict[str, int] = {}
    rows: list[list[int]] = []
    targets: list[float] = []
    for graph, observed, estimate in samples:
        for obs in observed:
            terms = [index.setdefault(t, len(index)) for t in _terms(graph, obs.mask)]
            rows.append(terms)
            targets.append(math.log(max(obs.rows, 1.0)) - math.log(max(estimate(obs.mask), 1.0)))
    if not targets:
        return SelectivityCorrection(base, {}, 0)
    design = np.zeros((len(rows), len(index)))
    for k, terms in enumerate(rows):
        for t in terms:
            design[k, t] += 1.0
    y = np.clip(np.array(targets), -MAX_LOG_FACTOR, MAX_LOG_FACTOR)
    model = Ridge(alpha=alpha, fit_intercept=False).fit(design, y)
    factors = {key: float(model.coef_[i]) for key, i in index.items() if abs(model.coef_[i]) > 1e-6}
    return SelectivityCorrection(base, factors, len(targets))


class CorrectedEstimator:
    """A base estimator's sub-join sizes times exp(the correction's factors for that sub-join)."""

    def __init__(self, base: Estimator, correction: SelectivityCorrection) -> None:
        if correction.base != base.name:
            raise ValueError(f"the correction was fitted for estimator {correction.base!r}, not {base.name!r}")
        self.base = base
        self.correction = correction
        self.name = f"{base.name}+correction"

    @property
    def catalog(self) -> TableFacts:
        return self.base.catalog

    def prepare(self, graph: QueryGraph) -> None:
        self.base.prepare(graph)

    def estimate(self, graph: QueryGraph, mask: int) -> Estimate:
        rows = self.rows_function(graph)(mask)
        return Estimate(rows, f"{self.base.name} corrected by {self.correction.observations} observed sub-joins")

    def rows_function(self, graph: QueryGraph) -> Callable[[int], float]:
        """The base's rows times the factors, with the per-relation and per-edge factors looked up once per graph."""
        fast = getattr(self.base, "rows_function", None)
        base_rows: Callable[[int], float] = (
            fast(graph) if fast is not None else lambda mask: self.base.estimate(graph, mask).rows
        )
        factors = self.correction.factors
        rel = [factors.get(f"r:{relation_key(r)}", 0.0) if r.predicates else 0.0 for r in graph.relations]
        edges = [(e.mask, factors.get(f"e:{edge_key(graph, e)}", 0.0)) for e in graph.edges]
        edges = [(m, f) for m, f in edges if f]

        def rows(mask: int) -> float:
            total = sum(rel[i] for i in bits(mask)) + sum(f for m, f in edges if m & mask == m)
            total = max(-MAX_LOG_FACTOR, min(MAX_LOG_FACTOR, total))
            return max(1.0, base_rows(mask) * math.exp(total))

        return rows
