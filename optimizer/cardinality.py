"""Cardinality estimators for connected sub-joins, behind one interface.

- `TextbookEstimator` (a): exact filtered base-table counts, counted once and
  cached, times 1/max(NDV) per equi-join equivalence class — the thesis's
  "perfect single-table selectivities" setting. Its catalog counts exact NDVs.
- `StatisticsEstimator`: the same join rule over the engine's statistics and
  estimated (never counted) filtered rows; nothing it asks scans a table, so it
  is what serving plans with (`optimizer.api.default_estimator`).
- `EngineEstimator` (b): the engine's own row estimate (EXPLAIN) of the sub-join.
- `TrueCardinalityEstimator` (c): the true size, counted on the engine and
  cached on disk, for evaluating plans rather than for planning.

Every `Estimate` names its source, so a report can say where a number came from.
Predicates holding query parameters ($1, ...) cannot be evaluated ahead of
execution, and calls to functions sqlglot does not know are never run on the
optimizer's connection: estimators leave both out and apply
`PARAM_SELECTIVITY` for each instead.
"""

from __future__ import annotations

import hashlib
import sqlite3
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from sqlglot import exp

from rlqopt.connectors import Connector, get_settings
from rlqopt.connectors.base import TableSample
from rlqopt.optimizer.catalog import Catalog, TableFacts
from rlqopt.optimizer.graph import ColumnRef, QueryGraph, bits

PARAM_SELECTIVITY = 0.1
# Textbook defaults (Selinger) for join predicates the NDV rule cannot handle.
DEFAULT_SELECTIVITY = {"=": 0.005, "!=": 0.995, "<": 1 / 3, ">": 1 / 3, "<=": 1 / 3, ">=": 1 / 3, "other": 1 / 3}


@dataclass(frozen=True)
class Estimate:
    rows: float
    source: str


class Estimator(Protocol):
    """Rows of the connected sub-join of `graph` over the relations in `mask`."""

    @property
    def name(self) -> str: ...

    @property
    def catalog(self) -> TableFacts: ...

    def prepare(self, graph: QueryGraph) -> None:
        """Fetch per-relation facts up front, so that planning time measures planning, not I/O."""

    def estimate(self, graph: QueryGraph, mask: int) -> Estimate: ...


def has_param(node: exp.Expr) -> bool:
    return any(isinstance(n, exp.Parameter | exp.Placeholder) for n in node.walk())


def evaluable(node: exp.Expr) -> bool:
    """Whether an estimator may run this predicate ahead of the query.

    Not when it holds parameters (no values yet), nor when it calls a function sqlglot does not know
    (`exp.Anonymous`): estimators run on the optimizer's own connection, which must never execute a
    client's arbitrary function calls with its privileges.
    """
    return not any(isinstance(n, exp.Parameter | exp.Placeholder | exp.Anonymous) for n in node.walk())


def _where(preds: list[exp.Expr], dialect: str) -> tuple[str, int]:
    """A WHERE clause of the `evaluable` predicates, and how many it left out."""
    kept = [p.sql(dialect) for p in preds if evaluable(p)]
    return (" WHERE " + " AND ".join(f"({p})" for p in kept) if kept else ""), len(preds) - len(kept)


def subjoin_sql(graph: QueryGraph, mask: int, dialect: str, select: str = "count(*)") -> tuple[str, int]:
    """SQL counting the sub-join over `mask`, and how many predicates it had to leave out (see `evaluable`)."""
    sources: list[str] = []
    preds: list[exp.Expr] = []
    for i in bits(mask):
        rel = graph.relations[i]
        sources.append(rel.source.sql(dialect))
        preds += rel.predicates
    preds += [e.predicate for e in graph.edges_within(mask)]
    where, dropped = _where(preds, dialect)
    return f"SELECT {select} FROM {', '.join(sources)}{where}", dropped


class TextbookEstimator:
    """(a) Exact filtered base counts with 1/max(NDV) join selectivity per equivalence class.

    Equality edges are grouped into equivalence classes (JOB states
    `t.id = mc.movie_id`, `t.id = mi.movie_id` and `mc.movie_id = mi.movie_id`
    together); a class over k columns contributes the product of the k-1
    largest 1/NDV factors, so redundant transitive predicates are not counted
    twice. NDVs are capped by the relation's filtered row count.
    """

    name = "textbook"
    source = "textbook: exact filtered counts × 1/max(NDV)"

    def __init__(self, connector: Connector, catalog: Catalog | None = None) -> None:
        self.connector = connector
        self.catalog = catalog or Catalog(connector, exact=True)
        self._counts: dict[str, float] = {}
        self._prepared: weakref.WeakKeyDictionary[QueryGraph, _Prepared] = weakref.WeakKeyDictionary()

    def prepare(self, graph: QueryGraph) -> None:
        self._prepare(graph)

    def _count(self, sql: str) -> float:
        if sql not in self._counts:
            self._counts[sql] = float(self.connector.fetch(sql).rows[0][0])
        return self._counts[sql]

    def _filtered(self, graph: QueryGraph, rel: int) -> float:
        """Rows of relation `rel` after its local predicates: counted exactly (parameterised ones estimated)."""
        sql, dropped = subjoin_sql(graph, 1 << rel, self.connector.dialect)
        return self._count(sql) * PARAM_SELECTIVITY**dropped

    def _prepare(self, graph: QueryGraph) -> _Prepared:
        prepared = self._prepared.get(graph)
        if prepared is not None:
            return prepared
        rows = [self._filtered(graph, i) for i in range(graph.n)]

        def ndv(ref: ColumnRef) -> float:
            rel = graph.index(ref.alias)
            table = dict(graph.relations[rel].tables)[ref.alias]
            cap = max(1.0, rows[rel])
            return cap if table is None else min(float(self.catalog.ndv(table, ref.column)), cap)

        columns: dict[ColumnRef, int] = {}
        equi: list[tuple[int, int, int]] = []
        others: list[tuple[int, float]] = []
        ndvs: list[float] = []
        for e in graph.edges:
            if e.op == "=" and e.columns is not None:
                ids = []
                for ref in e.columns:
                    if ref not in columns:
                        columns[ref] = len(ndvs)
                        ndvs.append(max(1.0, ndv(ref)))
                    ids.append(columns[ref])
                equi.append((e.mask, ids[0], ids[1]))
            elif e.op == "!=" and e.columns is not None:
                others.append((e.mask, 1.0 - 1.0 / max(ndv(e.columns[0]), ndv(e.columns[1]), 2.0)))
            else:
                others.append((e.mask, DEFAULT_SELECTIVITY[e.op]))
        prepared = _Prepared(rows, equi, others, ndvs)
        self._prepared[graph] = prepared
        return prepared

    def filtered_rows(self, graph: QueryGraph, rel: int) -> float:
        """Rows of one relation after its local predicates, as `_filtered` found them."""
        return self._prepare(graph).rows[rel]

    def estimate(self, graph: QueryGraph, mask: int) -> Estimate:
        """Union-find over the equality edges inside ``mask``, dividing as classes merge (`rows_function`)."""
        return Estimate(self._prepare(graph).rows_of(mask), self.source)

    def rows_function(self, graph: QueryGraph) -> Callable[[int], float]:
        """``estimate(graph, mask).rows`` as a bare function of the mask, for `PlanningContext`'s memo.

        DP asks for it once per connected subset (hundreds of thousands of times at 17 relations),
        so the per-call graph lookup and the `Estimate` record are left out of that path.
        """
        return self._prepare(graph).rows_of


class StatisticsEstimator(TextbookEstimator):
    """The textbook join rule over the engine's statistics, for serving: nothing it asks scans a table.

    Rows and NDVs come from `Connector.stats` through a catalog that refreshes a table's statistics
    when the table changes. A relation's rows after its local predicates are the engine's estimate:
    on PostgreSQL the planner's (EXPLAIN of the relation with its predicates, which reads pg_stats'
    histograms and most common values); on DuckDB, whose optimizer guesses a fixed selectivity per
    filter, the predicates counted on the table's bounded sample (`TableStats.sample`) and scaled to
    the table's rows. A relation without a sample (a view, a derived table, an outer-join unit) gets
    EXPLAIN on either engine. Estimates are not kept across queries: a graph's are computed once,
    when it is prepared, so a refreshed table is planned with its new statistics.
    """

    name = "statistics"
    source = "statistics: engine estimates of filtered rows × 1/max(NDV)"

    def __init__(self, connector: Connector, catalog: Catalog | None = None) -> None:
        super().__init__(connector, catalog or Catalog(connector))

    def _filtered(self, graph: QueryGraph, rel: int) -> float:
        relation = graph.relations[rel]
        dialect = self.connector.dialect
        stats = self.catalog.stats(relation.table) if relation.table is not None else None
        if stats is not None and not relation.predicates:
            return float(stats.rows)
        if stats is None or stats.sample is None:
            sql, dropped = subjoin_sql(graph, 1 << rel, dialect, select="1")
            return max(1.0, self.connector.explain(sql).rows) * PARAM_SELECTIVITY**dropped
        where, dropped = _where(list(relation.predicates), dialect)
        counted = self.connector.fetch(
            f"SELECT count(*) FROM {_on_sample(relation.source, stats.sample).sql(dialect)}{where}"
        )
        matched = float(counted.rows[0][0])
        if stats.sample.rows < stats.rows:  # none sampled passing is rarer than one in the sample, not impossible
            matched = max(matched, 0.5)
        share = matched / stats.sample.rows if stats.sample.rows else 0.0
        return share * stats.rows * PARAM_SELECTIVITY**dropped


def _on_sample(source: exp.Expr, sample: TableSample) -> exp.Expr:
    """The FROM item `source` (a table) reading `sample` instead, under the alias the predicates use."""
    table = source.copy()
    table.set("alias", table.args.get("alias") or exp.TableAlias(this=table.this.copy()))
    table.set("this", exp.to_identifier(sample.relation, quoted=True))
    table.set("db", None)
    table.set("catalog", None)
    return table


@dataclass
class _Prepared:
    """Per-graph facts for the textbook estimator: filtered rows, equality edges by column id, other edges."""

    rows: list[float]
    equi: list[tuple[int, int, int]]
    others: list[tuple[int, float]]
    ndvs: list[float]

    def rows_of(self, mask: int) -> float:
        """The textbook estimate of the sub-join over ``mask``: one union-find pass over the equality edges.

        Merging two classes whose smallest NDVs are m_a and m_b divides by max(m_a, m_b): that turns
        the parts' products of all but their smallest NDV into the merged class's (1/max(NDV) for
        a single edge). So the class rule costs one pass over the edges, with no per-class grouping
        or sorting. Parents and class minima live in per-call copies of flat lists (a column is a
        root when it is its own parent), which is cheaper in CPython than dictionaries.
        """
        base = self.rows
        rows = 1.0
        rest = mask
        while rest:  # the product in ascending relation order, as `bits` yields them
            low_bit = rest & -rest
            rows *= base[low_bit.bit_length() - 1]
            rest ^= low_bit
        parent: list[int] | None = None
        low: list[float] = self.ndvs  # copied before the first write
        for emask, a, b in self.equi:
            if emask & mask != emask:
                continue
            if parent is None:
                parent, low = list(range(len(low))), list(low)
            while parent[a] != a:
                a = parent[a]
            while parent[b] != b:
                b = parent[b]
            if a != b:  # divide by the larger class minimum, keep the smaller (NDVs are >= 1, never NaN)
                ndv_a, ndv_b = low[a], low[b]
                if ndv_a >= ndv_b:
                    rows /= ndv_a
                else:
                    rows /= ndv_b
                    low[b] = ndv_a
                parent[a] = b
        for emask, sel in self.others:
            if emask & mask == emask:
                rows *= sel
        return max(1.0, rows)


class EngineEstimator:
    """(b) The engine's own estimate: EXPLAIN of the sub-join, cached per SQL text."""

    name = "engine"

    def __init__(self, connector: Connector, catalog: Catalog | None = None) -> None:
        self.connector = connector
        self.catalog = catalog or Catalog(connector, exact=True)
        self._memo: dict[str, float] = {}

    def prepare(self, graph: QueryGraph) -> None:
        for i in range(graph.n):
            self.estimate(graph, 1 << i)

    def estimate(self, graph: QueryGraph, mask: int) -> Estimate:
        sql, dropped = subjoin_sql(graph, mask, self.connector.dialect, select="1")
        if sql not in self._memo:
            self._memo[sql] = max(1.0, self.connector.explain(sql).rows)
        return Estimate(self._memo[sql] * PARAM_SELECTIVITY**dropped, f"{self.connector.dialect} EXPLAIN")


def _namespace(connector: Connector) -> str:
    """Which database a count belongs to; a DSN is hashed so no credentials reach the cache file."""
    ident = str(getattr(connector, "path", None) or getattr(connector, "dsn", "") or id(connector))
    return f"{connector.dialect}:{hashlib.sha256(ident.encode()).hexdigest()[:16]}"


class TrueCardinalityEstimator:
    """(c) True sub-join sizes, counted on the engine and cached in SQLite on disk.

    The cache key is the database's namespace plus the counting SQL, so a
    different database (or changed predicates) never reuses a stale count.
    """

    name = "true"

    def __init__(
        self,
        connector: Connector,
        catalog: Catalog | None = None,
        *,
        cache_path: Path | None = None,
        namespace: str | None = None,
    ) -> None:
        self.connector = connector
        self.catalog = catalog or Catalog(connector, exact=True)
        self.namespace = namespace or _namespace(connector)
        self.cache_path = cache_path or get_settings().data_dir / "cardinalities.sqlite"
        self.cache_path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.cache_path)
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS counts (namespace TEXT, sql TEXT, rows REAL, PRIMARY KEY (namespace, sql))"
        )
        self._memo: dict[str, float] = {}

    def prepare(self, graph: QueryGraph) -> None:
        for i in range(graph.n):
            self.estimate(graph, 1 << i)

    def estimate(self, graph: QueryGraph, mask: int) -> Estimate:
        sql, dropped = subjoin_sql(graph, mask, self.connector.dialect)
        if dropped:
            raise ValueError("true cardinalities need every predicate: bind parameters, avoid unknown functions")
        if sql not in self._memo:
            row = self._db.execute(
                "SELECT rows FROM counts WHERE namespace = ? AND sql = ?", (self.namespace, sql)
            ).fetchone()
            if row is None:
                rows = float(self.connector.fetch(sql).rows[0][0])
                with self._db:
                    self._db.execute("INSERT OR REPLACE INTO counts VALUES (?, ?, ?)", (self.namespace, sql, rows))
            else:
                rows = float(row[0])
            self._memo[sql] = rows
        return Estimate(max(1.0, self._memo[sql]), f"true count on {self.connector.dialect}")

    def close(self) -> None:
        self._db.close()
