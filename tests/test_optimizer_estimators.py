"""Cardinality estimators on real engines, and the hypothesis property test over random tables."""

from __future__ import annotations

from pathlib import Path

import pytest
import sqlglot
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlglot import exp

from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.cardinality import (
    PARAM_SELECTIVITY,
    EngineEstimator,
    StatisticsEstimator,
    TextbookEstimator,
    TrueCardinalityEstimator,
    subjoin_sql,
)
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import COST_MODELS
from rlqopt.optimizer.enumerators import ENUMERATORS, enumerate_plan
from rlqopt.optimizer.extract import extract
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.plan import validate
from tests.fixtures.optimizer import small_tables

small_duck = small_tables.small_duck
small_pg = small_tables.small_pg

THREE_WAY = (
    "SELECT 1 FROM title AS t, movie_companies AS mc, cast_info AS ci "
    "WHERE t.id = mc.movie_id AND t.id = ci.movie_id AND mc.movie_id = ci.movie_id AND t.production_year > 2000"
)


def graph_of(sql: str, est: TextbookEstimator | EngineEstimator | TrueCardinalityEstimator) -> QueryGraph:
    tree = sqlglot.parse_one(sql, read="postgres")
    assert isinstance(tree, exp.Select)
    return extract(tree, est.catalog.columns).graph


def count(conn: DuckDBConnector | PostgresConnector, sql: str) -> int:
    return int(conn.fetch(sql).rows[0][0])


def test_textbook_filtered_counts_are_exact_and_joins_follow_the_ndv_rule(small_duck: DuckDBConnector) -> None:
    est = TextbookEstimator(small_duck)
    graph = graph_of(THREE_WAY, est)
    t, mc = graph.index("t"), graph.index("mc")
    rows_t = count(small_duck, "SELECT count(*) FROM title WHERE production_year > 2000")
    assert est.estimate(graph, 1 << t).rows == rows_t
    assert est.estimate(graph, 1 << mc).rows == 900
    ndv = {
        "t": min(300, rows_t),
        "mc": count(small_duck, "SELECT count(DISTINCT movie_id) FROM movie_companies"),
        "ci": count(small_duck, "SELECT count(DISTINCT movie_id) FROM cast_info"),
    }
    pair = est.estimate(graph, (1 << t) | (1 << mc))
    assert pair.rows == pytest.approx(rows_t * 900 / max(ndv["t"], ndv["mc"]))
    assert "textbook" in pair.source
    # Three equalities over one equivalence class count as two: the k-1 largest NDVs divide.
    big, mid, _ = sorted(ndv.values(), reverse=True)
    assert est.estimate(graph, graph.full_mask).rows == pytest.approx(rows_t * 900 * 1500 / (big * mid))


def test_parameterised_predicates_get_the_default_selectivity(small_duck: DuckDBConnector) -> None:
    est = TextbookEstimator(small_duck)
    graph = graph_of(THREE_WAY.replace("> 2000", "> $1"), est)
    assert est.estimate(graph, 1 << graph.index("t")).rows == pytest.approx(300 * PARAM_SELECTIVITY)
    _, dropped = subjoin_sql(graph, graph.full_mask, "duckdb")
    assert dropped == 1


def test_unknown_functions_are_never_run_by_the_estimator(small_duck: DuckDBConnector) -> None:
    est = TextbookEstimator(small_duck)
    # DuckDB would fail on this made-up function: the estimator must not send it at all.
    graph = graph_of(THREE_WAY.replace("t.production_year > 2000", "no_such_fn(t.production_year) > 1"), est)
    sql, dropped = subjoin_sql(graph, graph.full_mask, "duckdb")
    assert dropped == 1 and "no_such_fn" not in sql
    assert est.estimate(graph, 1 << graph.index("t")).rows == pytest.approx(300 * PARAM_SELECTIVITY)


def test_engine_estimate_is_the_explain_estimate(small_pg: PostgresConnector) -> None:
    est = EngineEstimator(small_pg)
    graph = graph_of(THREE_WAY, est)
    sql, _ = subjoin_sql(graph, graph.full_mask, "postgres", select="1")
    got = est.estimate(graph, graph.full_mask)
    assert got.rows == max(1.0, small_pg.explain(sql).rows)
    assert got.source == "postgres EXPLAIN"


def test_statistics_estimator_counts_on_the_sample_or_asks_the_planner(
    small_duck: DuckDBConnector, small_pg: PostgresConnector
) -> None:
    duck, exact = StatisticsEstimator(small_duck), TextbookEstimator(small_duck)
    graph = graph_of(THREE_WAY, duck)
    t = graph.index("t")
    # These tables are smaller than a sample, so DuckDB samples them whole: the sample's count is exact.
    assert duck.estimate(graph, 1 << t).rows == exact.estimate(graph_of(THREE_WAY, exact), 1 << t).rows
    pg = StatisticsEstimator(small_pg)
    pg_graph = graph_of(THREE_WAY, pg)
    sql, _ = subjoin_sql(pg_graph, 1 << pg_graph.index("t"), "postgres", select="1")
    assert pg.estimate(pg_graph, 1 << pg_graph.index("t")).rows == small_pg.explain(sql).rows  # the planner's
    for est, g in ((duck, graph), (pg, pg_graph)):
        assert "statistics" in est.estimate(g, g.full_mask).source
        rows = est.rows_function(g)  # the fast path gives the same numbers
        assert all(rows(m) == est.estimate(g, m).rows for m in range(1, g.full_mask + 1) if g.connected(m))
    with_param = graph_of(THREE_WAY.replace("> 2000", "> $1"), duck)
    assert duck.estimate(with_param, 1 << with_param.index("t")).rows == pytest.approx(300 * PARAM_SELECTIVITY)


def test_true_cardinalities_are_counted_and_cached_on_disk(tmp_path: Path) -> None:
    conn = DuckDBConnector(":memory:")
    small_tables.load(conn)
    cache = tmp_path / "cards.sqlite"
    est = TrueCardinalityEstimator(conn, cache_path=cache, namespace="small")
    graph = graph_of(THREE_WAY, est)
    sql, _ = subjoin_sql(graph, graph.full_mask, "duckdb")
    truth = count(conn, sql)
    assert est.estimate(graph, graph.full_mask).rows == max(1, truth)
    est.close()
    conn.execute("DELETE FROM cast_info")  # a fresh estimator must answer from the disk cache, not the engine
    again = TrueCardinalityEstimator(conn, cache_path=cache, namespace="small")
    assert again.estimate(graph_of(THREE_WAY, again), graph.full_mask).rows == max(1, truth)
    other = TrueCardinalityEstimator(conn, cache_path=cache, namespace="another database")
    assert other.estimate(graph_of(THREE_WAY, other), graph.full_mask).rows == 1  # counted anew: 0 rows, floored
    for e in (again, other):
        e.close()
    conn.close()


@st.composite
def join_problems(draw: st.DrawFn) -> tuple[list[list[int]], list[tuple[int, int]], list[int]]:
    """Per table a list of join-key values; edges of a random connected graph; a filter threshold per table."""
    n = draw(st.integers(2, 6))
    sizes = [draw(st.integers(1, 40)) for _ in range(n)]
    keys = [[draw(st.integers(0, 9)) for _ in range(size)] for size in sizes]
    edges = [(draw(st.integers(0, i - 1)), i) for i in range(1, n)]
    extra = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=3))
    edges += [(a, b) for a, b in extra if a < b and (a, b) not in edges]
    filters = [draw(st.integers(0, 10)) for _ in range(n)]
    return keys, edges, filters


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(join_problems())
def test_property_every_enumerator_valid_and_dpccp_cheapest(
    problem: tuple[list[list[int]], list[tuple[int, int]], list[int]],
) -> None:
    keys, edges, filters = problem
    conn = DuckDBConnector(":memory:")
    try:
        for i, values in enumerate(keys):
            conn.execute(f"CREATE TABLE r{i} (id integer PRIMARY KEY, k integer, v integer)")
            conn.execute(
                f"INSERT INTO r{i} SELECT i, (i * 7 + {i}) % {max(1, len(values) // 2)}, v FROM "
                f"(SELECT unnest(range({len(values)})) AS i, unnest({values}) AS v)"
            )
        preds = [f"r{a}.v = r{b}.{'k' if (a + b) % 2 else 'v'}" for a, b in edges]
        preds += [f"r{i}.k < {f}" for i, f in enumerate(filters) if f < 10]
        sql = f"SELECT count(*) FROM {', '.join(f'r{i}' for i in range(len(keys)))} WHERE {' AND '.join(preds)}"
        est = TextbookEstimator(conn)
        graph = graph_of(sql, est)
        for model in COST_MODELS.values():
            ctx = PlanningContext(graph, est)
            results = {name: enumerate_plan(name, ctx, model, seed=1) for name in ENUMERATORS}
            for result in results.values():
                validate(result.plan, graph)
            best = results["dpccp"].cost
            assert all(best <= r.cost * (1 + 1e-9) for r in results.values()), {n: r.cost for n, r in results.items()}
    finally:
        conn.close()
