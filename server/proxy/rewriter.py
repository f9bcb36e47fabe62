"""What the proxy asks of an optimizer, and the bookkeeping around each ask.

The protocol layer depends only on the small `Rewriter` protocol below, so it can be
tested with any rewriter; `PlanQueryRewriter` adapts `optimizer.api.plan_query` to it.
`Interceptor` adds what a proxy needs on top: a cheap pre-filter so the hot path
(pgbench-style point queries) never pays for SQL parsing, a cache, a planning-time
budget, counters, and one log line per decision.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import re
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from connectors import Connector
from server.proxy.metrics import ProxyMetrics

if TYPE_CHECKING:
    from server.active_model import PlannerChoice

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


class Rewriter(Protocol):
    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome: ...


# -- cheap text checks ---------------------------------------------------------

_LEADING_COMMENTS = re.compile(r"^(?:\s+|--[^\n]*\n?|/\*.*?\*/|\()*", re.S)
_POSITIONAL = re.compile(r"\$\d")


def is_candidate(sql: str, *, allow_params: bool) -> bool:
    """Could this be a SELECT over several relations? False negatives are fine, false positives cost a parse.

    It runs on every statement the proxy relays, so it sticks to C-speed string methods
    (a regular expression only when the text starts with a comment). Simple-protocol text
    never legitimately holds ``$n`` parameters, so those are left to the server to reject
    exactly as it would without the proxy.
    """
    text = sql.lower()
    if "," not in text and "join" not in text:  # no second relation anywhere: most statements stop here
        return False
    text = text.lstrip(" \t\r\n(")
    if text.startswith(("--", "/*")):
        text = _LEADING_COMMENTS.sub("", text, count=1)
    if not text.startswith(("select", "with")):
        return False
    at = text.find("from")
    if at < 0 or (text.find(",", at) < 0 and text.find("join", at) < 0):
        return False
    if ";" in text.rstrip().rstrip(";") or "pg_catalog." in text or "information_schema." in text:
        return False  # one statement only; catalog queries (psql's \d commands) are never worth planning
    return allow_params or _POSITIONAL.search(text) is None


_SWITCH = re.compile(
    r"^\s*(?:SET\s+(?:SESSION\s+)?rlqopt\.enabled\s*(?:=|\bTO\b)\s*'?(\w+)'?|RESET\s+rlqopt\.enabled)\s*;?\s*$", re.I
)
_TRUE = {"on", "true", "yes", "1", "default"}
_FALSE = {"off", "false", "no", "0"}


def session_switch(sql: str) -> bool | None:
    """The new value of the per-session ``rlqopt.enabled`` switch if `sql` sets it, else None."""
    found = _SWITCH.match(sql)
    if found is None:
        return None
    value = (found.group(1) or "default").lower()
    if value in _TRUE:
        return True
    if value in _FALSE:
        return False
    return None


_LITERALS = re.compile(r"'(?:[^']|'')*'|\b\d+(?:\.\d+)?\b")
_SPACE = re.compile(r"\s+")


def fingerprint(sql: str) -> str:
    """A short id for a statement's shape: literals and spacing do not change it, structure does."""
    normal = _SPACE.sub(" ", _LITERALS.sub("?", sql)).strip().lower()
    return hashlib.sha1(normal.encode()).hexdigest()[:12]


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
        from optimizer.api import default_estimator, plan_query  # the optimizer may be absent in a partial checkout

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

    def rewrite(self, sql: str, *, database: str) -> RewriteOutcome:
        start = time.perf_counter()
        try:
            with self._lock:  # planning runs on worker threads; open each database's connection once
                connector = self._connectors.get(database)
                if connector is None:
                    connector = self._connectors[database] = self._connector_for(database)
                    self._estimator_for(connector).catalog.warm()  # every table's statistics, off this path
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
        )
        reason = result.reason or ""
        if result.changed:
            return RewriteOutcome(result.sql, reason or f"{result.relations} relations reordered", result.planning_s)
        return RewriteOutcome(None, reason, result.planning_s, fallback=not _nothing_to_do(reason))

    def close(self) -> None:
        for connector in self._connectors.values():
            connector.close()
        self._connectors.clear()


# -- the proxy's side of each decision ------------------------------------------


class Interceptor:
    """Decides, per statement, whether to run a rewrite; never raises into the protocol layer."""

    def __init__(
        self,
        rewriter: Rewriter,
        metrics: ProxyMetrics,
        *,
        budget_s: float,
        cache_size: int = 1024,
        workers: int = 2,
    ) -> None:
        self._rewriter = rewriter
        self._metrics = metrics
        self._budget_s = budget_s
        self._cache: OrderedDict[tuple[str, str], RewriteOutcome] = OrderedDict()
        self._cache_size = cache_size
        self._cache_lock = threading.Lock()  # late planning results arrive on a worker thread
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="rlqopt-plan")

    def _remember(self, key: tuple[str, str], job: Future[RewriteOutcome]) -> None:
        if job.cancelled():
            return
        with self._cache_lock:
            self._cache[key] = job.result()
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)

    def _plan(self, sql: str, database: str) -> RewriteOutcome:
        try:
            return self._rewriter.rewrite(sql, database=database)
        except Exception as exc:  # a rewriter bug must never reach a client
            return RewriteOutcome(None, f"optimizer error: {type(exc).__name__}: {exc}", 0.0, fallback=True)

    async def rewrite(self, sql: str, *, database: str, allow_params: bool) -> str | None:
        """The SQL to run instead of `sql`, or None to forward the original bytes."""
        if not is_candidate(sql, allow_params=allow_params):
            return None
        key = (database, sql)
        with self._cache_lock:
            outcome = self._cache.get(key)
        cached = outcome is not None
        if outcome is None:
            job: Future[RewriteOutcome] = self._pool.submit(self._plan, sql, database)
            # A late answer is still worth keeping: the next run of the same text gets it.
            job.add_done_callback(lambda f: self._remember(key, f))
            try:
                outcome = await asyncio.wait_for(asyncio.wrap_future(job), self._budget_s)
            except TimeoutError:
                outcome = RewriteOutcome(None, f"planning over budget: {self._budget_s:g}s", self._budget_s, True)
        self._record(sql, outcome, cached)
        return outcome.sql

    def _record(self, sql: str, outcome: RewriteOutcome, cached: bool) -> None:
        planning_ms = 0.0 if cached else outcome.planning_s * 1000
        if outcome.sql is not None:
            self._metrics.add(rewritten=1, planning_s_total=0.0 if cached else outcome.planning_s)
            log.info(
                "rewrite original=%s rewritten=%s planning_ms=%.2f cached=%s reason=%s",
                fingerprint(sql),
                fingerprint(outcome.sql),
                planning_ms,
                cached,
                outcome.reason,
            )
        elif outcome.fallback:
            self._metrics.fallback(outcome.reason.split(":")[0])
            log.warning(
                "fallback original=%s planning_ms=%.2f cached=%s reason=%s",
                fingerprint(sql),
                planning_ms,
                cached,
                outcome.reason,
            )
        else:
            log.debug("unchanged original=%s reason=%s", fingerprint(sql), outcome.reason)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


def side_connector_factory(backend: str, *, stats_dsn: str, duckdb_path: str | None) -> Callable[[str], Connector]:
    """How the proxy opens its own statistics connection for a client's database.

    PostgreSQL: the configured DSN with the client's database name swapped in (the
    proxy's own credentials, never the client's). DuckDB: the served file itself.
    """

    def for_postgres(database: str) -> Connector:
        from psycopg.conninfo import conninfo_to_dict, make_conninfo

        from connectors.postgres import PostgresConnector

        info = conninfo_to_dict(stats_dsn)
        if database:
            info["dbname"] = database
        return PostgresConnector(make_conninfo(**info), max_size=2)  # type: ignore[arg-type]

    def for_duckdb(_database: str) -> Connector:
        from connectors.duckdb import DuckDBConnector

        assert duckdb_path is not None
        return DuckDBConnector(duckdb_path)

    return for_duckdb if backend == "duckdb" else for_postgres
