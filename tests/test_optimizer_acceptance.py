"""Acceptance: the rewrite returns exactly the original result on every JOB and TPC-H query, on both engines.

JOB runs on the synthetic IMDB (sf 0.005), TPC-H on sf 0.01, each under the
plans of three enumerators. Results are compared as multisets, or as lists
where the query has ORDER BY; floats are compared to 6 decimals because a
different join order sums them in a different order. JOB's queries select
only MIN()s, one row whatever the join returns (an empty join gives a row of
NULLs), so they are compared with the MIN()s taken off: every joined row.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import sqlglot
from sqlglot import exp

from rlqopt.connectors import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.optimizer.api import plan_query
from rlqopt.optimizer.catalog import Catalog
from rlqopt.optimizer.rewrite import find_blocks

ENUMERATORS = ("dpccp", "left_deep", "geqo")
NONEMPTY_JOB = 95  # JOB queries with rows at sf 0.005: 98 of 113 when measured (the generator is seeded)

# The loaded engines (imdb_small_*, tpch_*) are the shared session fixtures of tests/workload_fixtures.py.


def _normalise(rows: list[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    return [tuple(round(float(v), 6) if isinstance(v, float) and math.isfinite(v) else v for v in r) for r in rows]


def _without_min(sql: str, dialect: str) -> str:
    """The query with each selected MIN(x) replaced by x: the rows the aggregate would have summarised."""
    tree = sqlglot.parse_one(sql, read=dialect)
    for selected in tree.expressions:
        if isinstance(selected, exp.Alias) and isinstance(selected.this, exp.Min):
            selected.set("this", selected.this.this)
    return tree.sql(dialect=dialect)


def _check_workload(conn: Connector, queries: dict[str, str], min_relations: int) -> tuple[int, int]:
    """Run every query and its rewrites; return how many (query, enumerator) rewrites were checked, and how many
    queries returned rows."""
    checked, nonempty, failures = 0, 0, []
    for name, sql in queries.items():
        original = _normalise(conn.fetch(sql).rows)
        nonempty += bool(original)
        ordered = sqlglot.parse_one(sql, read=conn.dialect).args.get("order") is not None
        for enumerator in ENUMERATORS:
            rw = plan_query(
                sql, dialect=conn.dialect, connector=conn, enumerator=enumerator, min_relations=min_relations
            )
            if not rw.changed:
                continue
            got = _normalise(conn.run_with_join_order(rw.sql).rows)
            if (got != original) if ordered else (Counter(got) != Counter(original)):
                failures.append(f"{name}/{enumerator}")
            checked += 1
    assert not failures, f"rewrites changed the result: {failures}"
    return checked, nonempty


def _job(dialect: str, job_dir: Path) -> dict[str, str]:
    from rlqopt.workloads.job.queries import load_queries

    return load_queries(job_dir, dialect=dialect)  # type: ignore[arg-type]


def _tpch(dialect: str) -> dict[str, str]:
    from rlqopt.workloads.tpch import validation_queries

    return {str(k): v for k, v in validation_queries(dialect, 0.01).items()}  # type: ignore[arg-type]


@pytest.mark.parametrize("engine", ["duckdb", "postgres"])
def test_job_rewrites_keep_results(engine: str, request: pytest.FixtureRequest, job_dir: Path) -> None:
    conn: Connector = request.getfixturevalue("imdb_small_duck" if engine == "duckdb" else "imdb_small_pg")
    queries = {name: _without_min(sql, conn.dialect) for name, sql in _job(engine, job_dir).items()}
    assert len(queries) == 113
    checked, nonempty = _check_workload(conn, queries, min_relations=3)
    assert checked == 113 * len(ENUMERATORS)  # every JOB query is rewritten under every enumerator
    assert nonempty >= NONEMPTY_JOB, nonempty  # and most compare real rows


@pytest.mark.parametrize("engine", ["duckdb", "postgres"])
def test_tpch_rewrites_keep_results(engine: str, request: pytest.FixtureRequest) -> None:
    conn: Connector = request.getfixturevalue("tpch_duck" if engine == "duckdb" else "tpch_pg")
    queries = _tpch(engine)
    assert len(queries) == 22
    # Templates with a join block of two or more relations: all but 1, 4, 6, 13, 15 and 22.
    checked, nonempty = _check_workload(conn, queries, min_relations=2)
    assert checked >= 16 * len(ENUMERATORS) and nonempty == len(queries)


def test_every_job_query_has_a_connected_graph_of_all_its_relations(job_dir: Path) -> None:
    conn = DuckDBConnector(":memory:")
    conn.execute((job_dir / "schema.sql").read_text())
    catalog = Catalog(conn)
    sizes = []
    for name, sql in _job("postgres", job_dir).items():
        tree = sqlglot.parse_one(sql, read="postgres")
        assert isinstance(tree, exp.Select)
        (found,) = find_blocks(tree, catalog.columns)
        assert found.block is not None, (name, found.reason)
        graph = found.block.graph
        assert graph.n == 1 + len(tree.args.get("joins") or []), name  # every FROM item is a vertex
        assert len(graph.components()) == 1, name
        assert not graph.residual, name
        sizes.append(graph.n)
    conn.close()
    assert min(sizes) == 4 and max(sizes) == 17
    assert sum(sizes) / len(sizes) == pytest.approx(8.65, abs=0.01)  # the published JOB mean


def test_every_tpch_block_is_understood_except_cte_references(tpch_duck: DuckDBConnector) -> None:
    catalog = Catalog(tpch_duck)
    reasons = set()
    for sql in _tpch("duckdb").values():
        for found in find_blocks(sqlglot.parse_one(sql, read="duckdb"), catalog.columns):
            if found.block is None:
                reasons.add(found.reason)
    assert reasons == {"unknown table 'revenue0' (a CTE or a table the engine does not have)"}
