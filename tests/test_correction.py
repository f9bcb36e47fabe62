"""Cardinality corrections learned from executions: observations read off real plans, factors fitted, sizes corrected.

The observations are checked against the truth (each observed sub-join counted with SQL), on both engines; the
fit against a planted error; the corrected estimator against its definition.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from rlqopt.connectors import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.api import default_estimator
from rlqopt.optimizer.cardinality import subjoin_sql
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.correction import (
    CorrectedEstimator,
    Observation,
    SelectivityCorrection,
    duckdb_observations,
    edge_key,
    fit_correction,
    postgres_observations,
)
from rlqopt.optimizer.learned import query_graph

# Correlated on purpose: b.tag determines a.grp for the rows it joins, so an independence estimate is off.
SCHEMA = [
    "DROP TABLE IF EXISTS corr_a",
    "DROP TABLE IF EXISTS corr_b",
    "DROP TABLE IF EXISTS corr_c",
    "CREATE TABLE corr_a AS SELECT g AS id, g % 10 AS grp FROM generate_series(1, 4000) AS t(g)",
    "CREATE TABLE corr_b AS SELECT g AS id, g AS a_id, (g % 10) * 7 AS tag FROM generate_series(1, 4000) AS t(g)",
    "CREATE TABLE corr_c AS SELECT g AS id, g % 4000 + 1 AS b_id FROM generate_series(1, 20000) AS t(g)",
]
QUERY = (
    "SELECT count(*) FROM corr_a a, corr_b b, corr_c c "
    "WHERE a.id = b.a_id AND c.b_id = b.id AND b.tag = 21 AND a.grp = 3"
)


def _load(conn: Connector) -> None:
    for statement in SCHEMA:
        conn.execute(statement)
    if conn.dialect == "postgres":
        conn.execute("ANALYZE corr_a, corr_b, corr_c")


@pytest.fixture
def engines(pg: PostgresConnector, duck: DuckDBConnector) -> list[Connector]:
    for conn in (pg, duck):
        _load(conn)
    return [pg, duck]


def test_observed_sizes_are_the_true_sub_join_sizes(engines: list[Connector]) -> None:
    for conn in engines:
        graph = query_graph(QUERY, "postgres", default_estimator(conn).catalog.columns)
        raw = conn.explain_analyze(QUERY)
        observed = postgres_observations(graph, raw) if conn.dialect == "postgres" else duckdb_observations(graph, raw)
        joins = [o for o in observed if o.mask & (o.mask - 1)]
        assert joins, f"{conn.dialect}: no join was observed"
        for obs in observed:
            sql, dropped = subjoin_sql(graph, obs.mask, conn.dialect)
            assert dropped == 0
            assert obs.rows == conn.fetch(sql).rows[0][0], (conn.dialect, bin(obs.mask))


def test_a_planted_error_is_learned_and_corrects_the_estimate(pg: PostgresConnector) -> None:
    _load(pg)
    estimator = default_estimator(pg)
    graph = query_graph(QUERY, "postgres", estimator.catalog.columns)
    ctx = PlanningContext(graph, estimator)
    edge = next(e for e in graph.edges if {graph.relations[e.left].alias, graph.relations[e.right].alias} == {"a", "b"})
    # Every observation of a sub-join over that edge is 20x the estimate; the rest are exact.
    observed = [Observation(m, ctx.rows(m) * (20.0 if (m & edge.mask) == edge.mask else 1.0))
                for m in (edge.mask, graph.full_mask, 1, 2, 4)]  # fmt: skip
    correction = fit_correction([(graph, observed, ctx.rows)], estimator.name, alpha=1e-3)
    factor = correction.factors[f"e:{edge_key(graph, edge)}"]
    assert factor == pytest.approx(math.log(20.0), rel=0.05)
    corrected = PlanningContext(graph, CorrectedEstimator(estimator, correction))
    assert corrected.rows(edge.mask) == pytest.approx(20 * ctx.rows(edge.mask), rel=0.06)


def test_a_correction_for_another_estimator_is_refused(pg: PostgresConnector) -> None:
    with pytest.raises(ValueError, match="fitted for estimator"):
        CorrectedEstimator(default_estimator(pg), SelectivityCorrection("textbook", {}, 0))


def test_a_correction_round_trips_through_its_file(tmp_path: Path) -> None:
    folder = tmp_path
    correction = SelectivityCorrection("statistics", {"e:a.id=b.a_id": 1.5, "r:a|eq(grp)": -0.25}, 12)
    correction.save(folder)
    assert SelectivityCorrection.load(folder) == correction
    assert SelectivityCorrection.load(folder / "nowhere") is None
