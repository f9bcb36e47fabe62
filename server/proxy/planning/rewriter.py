"""What the proxy asks of an optimizer: a statement's rewrite and its arms.

The protocol layer depends only on the small `Rewriter` protocol below, so it can be
tested with any rewriter; `PlanQueryRewriter` adapts `optimizer.api.plan_query` to it,
and offers the guard every arm of the statement (`optimizer.arms`) with the model's
predicted latency for each, when the planning model has an arm model. What a proxy
needs on top (a cache, a budget, the guard) is `server.proxy.planning.interceptor`.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from rlqopt.connectors import Connector
from rlqopt.optimizer.arms.hints import Proposal, proposals
from rlqopt.optimizer.plan import render

if TYPE_CHECKING:
    from rlqopt.optimizer.api import Rewrite
    from rlqopt.server.active_model import PlannerChoice

log = logging.getLogger("rlqopt.proxy")


@dataclass(frozen=True)
class RewriteOutcome:
    """`sql` is the text to run instead, or None to keep the original.

    `fallback` separates "something went wrong, the original ran instead" (counted and
    logged as a fallback) from "nothing to do" (too few relations, not a SELECT).
    """

    sql: str | None
    reason: str
    planning_s: float
    fallback: bool = False
    # Every arm of the statement, native first (empty: native and `sql` forced, the interceptor's default).
    proposals: tuple[Proposal, ...] = ()
    join_order: str = ""  # the rewrite's join tree by alias, e.g. "(c JOIN (n JOIN r))" (what EXPLAIN's notice says)


class Rewriter(Protocol):
    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome: ...


# -- the adapter for optimizer.api.plan_query -----------------------------------

_NOTHING_TO_DO = re.compile(r"^(?:\d+ relations < \d+|not a query.*|no SELECT block)$")


def _nothing_to_do(reason: str) -> bool:
    """True when plan_query declined because the statement simply has nothing to reorder."""
    return all(_NOTHING_TO_DO.match(part.strip()) for part in reason.split(";"))


class PlanQueryRewriter:
    """Rewrites through `optimizer.api.plan_query`, with one statistics connector per database.

    The proxy relays the client's own authentication, so it cannot borrow the client's
    session for catalog statistics; `connector_for(database)` opens the proxy's own side
    connection instead, once per database.
    """

    def __init__(
        self,
        connector_for: Callable[[str], Connector],
        *,
        dialect: str,
        enumerator: str = "dpccp",
        cost_model: str = "cm1",
        min_relations: int = 3,
        choose: Callable[[Connector], PlannerChoice | None] | None = None,
    ) -> None:
        from rlqopt.optimizer.api import (  # the optimizer may be absent in a partial checkout
            default_estimator,
            plan_query,
        )

        self._plan_query = plan_query
        self._estimator_for = default_estimator
        self._connector_for = connector_for
        self._connectors: dict[str, Connector] = {}
        self._lock = threading.Lock()
        self.dialect = dialect
        self.enumerator = enumerator
        self.cost_model = cost_model
        self.min_relations = min_relations
        self._choose = choose  # e.g. server.active_model.ActiveModel(store).choice: the active learned model, if any

    def connector(self, database: str) -> Connector:
        """The proxy's own connection to `database`, opened (and its statistics warmed) on first use."""
        with self._lock:  # planning runs on worker threads; open each database's connection once
            connector = self._connectors.get(database)
            if connector is None:
                connector = self._connectors[database] = self._connector_for(database)
                self._estimator_for(connector).catalog.warm()  # every table's statistics, off this path
        return connector

    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome:
        start = time.perf_counter()
        try:
            connector = self.connector(database)
        except Exception as exc:
            return RewriteOutcome(None, f"no statistics connection: {exc}", time.perf_counter() - start, True)
        choice = self._choose(connector) if self._choose is not None else None
        result = self._plan_query(
            sql,
            dialect=self.dialect,
            connector=connector,
            enumerator=choice.enumerator if choice else self.enumerator,
            cost_model=choice.cost_model if choice else self.cost_model,
            min_relations=self.min_relations,
            estimator=choice.estimator if choice else None,
        )
        reason = result.reason or ""
        if not result.changed:
            return RewriteOutcome(None, reason, result.planning_s, fallback=not _nothing_to_do(reason))
        offered = proposals(connector.dialect, sql, result.sql)
        if choice is not None and choice.arms is not None:
            offered, why = self._predicted(connector, offered, result, choice)
            reason = reason or why
        order = "; ".join(render(b.plan, b.graph, "JOIN") for b in result.blocks if b.plan and b.graph)
        return RewriteOutcome(
            result.sql, reason or f"{result.relations} relations reordered", time.perf_counter() - start,
            proposals=tuple(offered), join_order=order,
        )  # fmt: skip

    def _predicted(
        self, connector: Connector, offered: list[Proposal], result: Rewrite, choice: PlannerChoice
    ) -> tuple[list[Proposal], str]:
        """The arms with the arm model's predictions (one EXPLAIN each), or as they were if the engine refuses one."""
        largest = max((b for b in result.blocks if b.graph is not None), key=lambda b: b.relations, default=None)
        if largest is None or largest.graph is None or choice.arms is None:
            return offered, ""
        from rlqopt.optimizer.arms.predict import with_predictions  # numpy and torch: only once a model has arms
        from rlqopt.optimizer.context import PlanningContext

        ctx = PlanningContext(largest.graph, choice.estimator or self._estimator_for(connector))
        try:
            return with_predictions(connector, offered, ctx, choice.arms), ""
        except Exception as exc:  # an arm the engine cannot plan must not stop the statement from being served
            log.warning("arm predictions failed, the guard explores without them: %s: %s", type(exc).__name__, exc)
            return offered, f"no arm predictions ({type(exc).__name__})"

    def close(self) -> None:
        for connector in self._connectors.values():
            connector.close()
        self._connectors.clear()


def side_connector_factory(
    backend: str, *, stats_dsn: str, duckdb_path: str | None, external_access: bool = False
) -> Callable[[str], Connector]:
    """How the proxy opens its own statistics connection for a client's database.

    PostgreSQL: the configured DSN with the client's database name swapped in (the
    proxy's own credentials, never the client's). DuckDB: the served file itself, with
    the served database's options (`external_access` as the backend's), which DuckDB
    requires of every connection to a file the process has open.
    """

    def for_postgres(database: str) -> Connector:
        from psycopg.conninfo import conninfo_to_dict, make_conninfo

        from rlqopt.connectors.postgres import PostgresConnector

        info = conninfo_to_dict(stats_dsn)
        if database:
            info["dbname"] = database
        return PostgresConnector(make_conninfo(**info), max_size=2)  # type: ignore[arg-type]

    def for_duckdb(_database: str) -> Connector:
        from rlqopt.connectors.duckdb import DuckDBConnector

        assert duckdb_path is not None
        return DuckDBConnector(duckdb_path, external_access=external_access)

    return for_duckdb if backend == "duckdb" else for_postgres
