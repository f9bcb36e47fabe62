"""Extraction and rewrite: golden fixtures, pass-through reasons, and result equality on both real engines."""

from __future__ import annotations

import math
import re
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import sqlglot
import yaml
from sqlglot import exp

from rlqopt.connectors import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.plan_tree import canonical
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.api import plan_query
from rlqopt.optimizer.extract import Unsupported, extract
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.plan import Join, Leaf, Plan
from rlqopt.optimizer.rewrite import apply_plans
from tests.fixtures.optimizer import small_tables

FIXTURES = Path(__file__).parent / "fixtures" / "optimizer"

small_duck = small_tables.small_duck
small_pg = small_tables.small_pg


SCHEMA = {name: list(df.columns) for name, df in small_tables.frames().items()}


@pytest.mark.parametrize(
    "case", yaml.safe_load((FIXTURES / "extract_cases.yaml").read_text()), ids=lambda c: c["sql"][:50]
)
def test_extract_cases(case: dict[str, Any]) -> None:
    tree = sqlglot.parse_one(case["sql"], read="postgres")
    assert isinstance(tree, exp.Select)
    if "reason" in case:
        with pytest.raises(Unsupported, match=case["reason"]):
            extract(tree, SCHEMA.get)
        return
    graph = extract(tree, SCHEMA.get).graph
    aliases = [r.alias for r in graph.relations]
    assert aliases == case["relations"]
    assert [[aliases[e.left], aliases[e.right], e.op] for e in graph.edges] == case["edges"]
    for alias, count in case.get("local", {}).items():
        assert len(graph.relations[graph.index(alias)].predicates) == count
    assert len(graph.residual) == case.get("residual", 0)


def _plan(spec: Any, graph: QueryGraph) -> Plan:
    if isinstance(spec, str):
        return Leaf(graph.index(spec))
    return Join(_plan(spec[0], graph), _plan(spec[1], graph))


@pytest.mark.parametrize("case", yaml.safe_load((FIXTURES / "rewrite_cases.yaml").read_text()), ids=lambda c: c["name"])
def test_golden_rewrites(case: dict[str, Any]) -> None:
    tree = sqlglot.parse_one(case["sql"], read="postgres")
    assert isinstance(tree, exp.Select)
    block = extract(tree, SCHEMA.get)
    assert apply_plans(tree, [(block, _plan(case["plan"], block.graph))], "postgres") == case["expected"]


# Queries whose rewrites must return exactly the original result on both engines.
EQUALITY_QUERIES = [
    # plain comma joins, with an aggregate
    "SELECT count(*), min(t.title) FROM title AS t, movie_companies AS mc, company_name AS cn, cast_info AS ci "
    "WHERE t.id = mc.movie_id AND cn.id = mc.company_id AND ci.movie_id = t.id AND cn.country_code = '[us]'",
    # duplicates and NULLs in the output, a non-equi edge, ORDER BY a full key
    "SELECT t.id, mc.id AS mc_id, ci.id AS ci_id FROM title AS t, movie_companies AS mc, cast_info AS ci "
    "WHERE t.id = mc.movie_id AND ci.movie_id = mc.movie_id AND ci.person_id < mc.company_id * 3 "
    "AND t.production_year > 1990 ORDER BY t.id, mc.id, ci.id",
    # an outer join unit, GROUP BY / HAVING / ORDER BY / LIMIT
    "SELECT kt.kind, count(*) AS n FROM title AS t LEFT JOIN kind_type AS kt ON kt.id = t.kind_id, "
    "movie_companies AS mc, company_name AS cn WHERE t.id = mc.movie_id AND cn.id = mc.company_id "
    "GROUP BY kt.kind HAVING count(*) > 1 ORDER BY n DESC, kt.kind NULLS FIRST LIMIT 5",
    # a derived table with its own join block, DISTINCT, and a correlated EXISTS
    "SELECT DISTINCT s.title, cn.country_code FROM (SELECT t.id, t.title FROM title AS t, movie_companies AS mc, "
    "company_name AS cn2, kind_type AS kt WHERE t.id = mc.movie_id AND mc.company_id = cn2.id AND kt.id = t.kind_id) "
    "AS s, movie_companies AS mc, company_name AS cn WHERE s.id = mc.movie_id AND mc.company_id = cn.id "
    "AND EXISTS (SELECT 1 FROM cast_info AS ci WHERE ci.movie_id = s.id AND ci.note IS NOT NULL)",
    # a CTE and IN-subquery with its own join block, explicit INNER JOIN ... ON with a local predicate
    "WITH busy AS (SELECT movie_id FROM cast_info GROUP BY movie_id HAVING count(*) > 3) "
    "SELECT t.production_year, count(*) FROM title AS t INNER JOIN movie_companies AS mc ON t.id = mc.movie_id "
    "AND mc.note IS NOT NULL JOIN company_name AS cn ON cn.id = mc.company_id WHERE t.id IN (SELECT b.movie_id "
    "FROM busy AS b) AND t.kind_id IN (SELECT kt.id FROM kind_type AS kt, title AS t2, cast_info AS ci2 "
    "WHERE kt.id = t2.kind_id AND ci2.movie_id = t2.id AND ci2.note = '(voice)') GROUP BY t.production_year",
    # unqualified columns and an OR join predicate
    "SELECT count(*) FROM title, movie_companies, company_name WHERE title.id = movie_id AND "
    "(company_id = company_name.id OR (country_code IS NULL AND company_id = company_name.id + 1))",
]


def _normalise(rows: list[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    return [tuple(round(v, 6) if isinstance(v, float) and math.isfinite(v) else v for v in r) for r in rows]


def assert_same_result(original: list[tuple[Any, ...]], rewritten: list[tuple[Any, ...]], ordered: bool) -> None:
    a, b = _normalise(original), _normalise(rewritten)
    if ordered:
        assert a == b
    else:
        assert Counter(a) == Counter(b)


@pytest.mark.parametrize("engine", ["duckdb", "postgres"])
@pytest.mark.parametrize("query", EQUALITY_QUERIES, ids=lambda q: q[:40])
def test_rewrites_return_the_original_result(engine: str, query: str, request: pytest.FixtureRequest) -> None:
    conn: Connector = request.getfixturevalue("small_duck" if engine == "duckdb" else "small_pg")
    original = conn.fetch(query).rows
    ordered = sqlglot.parse_one(query, read="postgres").args.get("order") is not None
    for enumerator in ("dpccp", "left_deep", "right_deep", "quickpick", "geqo"):
        for cost_model in ("cm1", "cm2", "cm3"):
            rw = plan_query(query, dialect=engine, connector=conn, enumerator=enumerator, cost_model=cost_model)
            assert rw.changed, rw.reason
            assert_same_result(original, conn.run_with_join_order(rw.sql).rows, ordered)


def _tables(plan: Plan, graph: QueryGraph) -> Any:
    if isinstance(plan, Leaf):
        return graph.relations[plan.rel].table
    return (_tables(plan.left, graph), _tables(plan.right, graph))


def test_forced_order_is_the_planned_order(small_duck: DuckDBConnector, small_pg: PostgresConnector) -> None:
    query = EQUALITY_QUERIES[0]
    for conn in (small_duck, small_pg):
        rw = plan_query(query, dialect=conn.dialect, connector=conn, enumerator="right_deep", cost_model="cm2")
        assert rw.plan is not None and rw.blocks[0].graph is not None
        graph = rw.blocks[0].graph

        assert canonical(conn.explain_with_join_order(rw.sql).join_tree) == canonical(_tables(rw.plan, graph))


def test_parameters_survive(small_pg: PostgresConnector) -> None:
    query = (
        "SELECT count(*) FROM title AS t, movie_companies AS mc, company_name AS cn "
        "WHERE t.id = mc.movie_id AND cn.id = mc.company_id AND t.production_year > $1 AND cn.country_code = $2"
    )
    rw = plan_query(query, dialect="postgres", connector=small_pg)
    assert rw.changed and "$1" in rw.sql and "$2" in rw.sql
    params = [1990, "[us]"]
    original = small_pg.fetch(query.replace("$1", "%s").replace("$2", "%s"), params).rows
    rewritten = small_pg.fetch(rw.sql.replace("$1", "%s").replace("$2", "%s"), params).rows
    assert original == rewritten


@pytest.mark.parametrize(
    ("query", "reason"),
    [
        ("SELECT 1 +", "cannot parse"),
        ("SELECT t.title FROM title AS t, movie_companies AS mc WHERE t.id = mc.movie_id", "2 relations < 3"),
        (
            "SELECT count(*) FROM title AS t, company_name AS cn, kind_type AS kt WHERE t.kind_id = kt.id",
            "disconnected",
        ),
        ("SELECT * FROM title AS t, movie_companies AS mc, company_name AS cn", "SELECT \\*"),
        ("INSERT INTO kind_type VALUES (99, 'x')", "not a query"),
        ("SELECT 1; SELECT 2", "one statement"),
    ],
)
def test_pass_through_with_reason(small_duck: DuckDBConnector, query: str, reason: str) -> None:
    rw = plan_query(query, dialect="duckdb", connector=small_duck)
    assert not rw.changed and rw.sql == query
    assert rw.reason is not None and re.search(reason, rw.reason), rw.reason


def test_bad_names_are_reported_not_raised(small_duck: DuckDBConnector) -> None:
    rw = plan_query("SELECT 1", dialect="duckdb", connector=small_duck, enumerator="nope")
    assert not rw.changed and "unknown enumerator 'nope'" in (rw.reason or "")
    rw = plan_query("SELECT 1", dialect="duckdb", connector=small_duck, cost_model="cm9")
    assert not rw.changed and "unknown cost model 'cm9'" in (rw.reason or "")


def test_engine_cost_is_explain_cost_of_the_forced_plan(small_pg: PostgresConnector) -> None:
    from rlqopt.optimizer.engine_cost import engine_cost, forced_join_sql

    rw = plan_query(EQUALITY_QUERIES[0], dialect="postgres", connector=small_pg, enumerator="dpccp")
    graph = rw.blocks[0].graph
    assert graph is not None and rw.plan is not None
    worst = plan_query(EQUALITY_QUERIES[0], dialect="postgres", connector=small_pg, enumerator="right_deep")
    assert worst.plan is not None
    for plan in (rw.plan, worst.plan):
        sql = forced_join_sql(plan, graph, "postgres")
        assert engine_cost(plan, graph, small_pg) == small_pg.explain_with_join_order(sql).cost > 0
        assert canonical(small_pg.explain_with_join_order(sql).join_tree) == canonical(_tables(plan, graph))


def test_a_rewritten_query_can_be_planned_again(small_duck: DuckDBConnector) -> None:
    """Parenthesised inner joins (the rewriter's own bushy output) flatten back into one join graph."""
    bushy = (
        "SELECT COUNT(*) FROM cast_info AS ci JOIN title AS t ON ci.movie_id = t.id JOIN (movie_companies AS mc "
        "JOIN company_name AS cn ON cn.id = mc.company_id) ON t.id = mc.movie_id"
    )
    again = plan_query(bushy, dialect="duckdb", connector=small_duck, enumerator="right_deep", cost_model="cm2")
    assert again.changed and again.relations == 4
    assert Counter(small_duck.fetch(bushy).rows) == Counter(small_duck.run_with_join_order(again.sql).rows)
