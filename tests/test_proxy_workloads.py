"""Every JOB query (synthetic IMDB) and every TPC-H query through the proxy with interception on.

Each result must equal the direct result, and the proxy's log must show that the
statement was rewritten exactly when `plan_query` (same connector, same defaults)
rewrites it.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import psycopg
import pytest
import sqlglot
from psycopg.conninfo import conninfo_to_dict, make_conninfo

from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.api import plan_query
from rlqopt.optimizer.templates import template_id
from rlqopt.server.proxy import PlanQueryRewriter, ProxyConfig, ProxyServer, running_in_thread
from rlqopt.server.proxy.planning.rewriter import side_connector_factory


@contextmanager
def _proxy_for(conn: PostgresConnector) -> Iterator[str]:
    info = conninfo_to_dict(conn.dsn)
    # The guard off: every rewrite runs, so every rewrite's rows are checked against the original's.
    config = ProxyConfig(
        listen_port=0, upstream_port=int(info.get("port") or 5432), planning_budget_s=30.0, guard=False
    )
    rewriter = PlanQueryRewriter(
        side_connector_factory("postgres", stats_dsn=conn.dsn, duckdb_path=None), dialect="postgres"
    )
    with running_in_thread(ProxyServer(config, rewriter=rewriter)) as server:
        yield make_conninfo(**{**info, "host": "127.0.0.1", "port": server.port})  # type: ignore[arg-type]
    rewriter.close()


def _normalise(rows: list[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    # A different join order sums floats in a different order.
    return [tuple(round(v, 6) if isinstance(v, float) and math.isfinite(v) else v for v in r) for r in rows]


def _run_all(conn: PostgresConnector, queries: dict[str, str], caplog: pytest.LogCaptureFixture) -> set[str]:
    """Run each query directly and through the proxy; return the names the proxy logged as rewritten."""
    caplog.set_level(logging.INFO, logger="rlqopt.proxy")
    mismatched = []
    with _proxy_for(conn) as via, psycopg.connect(conn.dsn) as direct, psycopg.connect(via) as proxied:
        for name, text in queries.items():
            expected = _normalise(direct.execute(text.encode()).fetchall())
            direct.rollback()
            got = _normalise(proxied.execute(text.encode()).fetchall())
            proxied.rollback()
            ordered = sqlglot.parse_one(text, read="postgres").args.get("order") is not None
            if (got != expected) if ordered else (Counter(got) != Counter(expected)):
                mismatched.append(name)
    assert not mismatched, f"results differ through the proxy: {mismatched}"
    return {name for name, text in queries.items() if _rewrite_logged(caplog, text)}


def _rewrite_logged(caplog: pytest.LogCaptureFixture, text: str) -> bool:
    return any(r.getMessage().startswith(f"rewrite original={template_id(text)} ") for r in caplog.records)


def _rewritten_by_plan_query(conn: PostgresConnector, queries: dict[str, str]) -> set[str]:
    return {name for name, text in queries.items() if plan_query(text, dialect="postgres", connector=conn).changed}


def test_every_job_query_through_the_proxy(
    imdb_small_pg: PostgresConnector, caplog: pytest.LogCaptureFixture, job_dir: Path
) -> None:
    from rlqopt.workloads.job.queries import load_queries

    queries = load_queries(job_dir, dialect="postgres")
    assert len(queries) == 113
    rewritten = _run_all(imdb_small_pg, queries, caplog)
    assert rewritten == set(queries)  # every JOB query has 4 or more relations and is rewritten


def test_every_tpch_query_through_the_proxy(tpch_pg: PostgresConnector, caplog: pytest.LogCaptureFixture) -> None:
    from rlqopt.workloads.tpch import validation_queries

    queries = {f"q{k}": v for k, v in validation_queries("postgres", 0.01).items()}
    assert len(queries) == 22
    rewritten = _run_all(tpch_pg, queries, caplog)
    expected = _rewritten_by_plan_query(tpch_pg, queries)
    assert rewritten == expected
    assert len(expected) >= 10  # the templates with a join block of three or more relations
