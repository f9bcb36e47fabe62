"""The oracle of the latency benchmark: how fast each query can run, over every plan anyone here could serve.

Per query, the candidates are the engine's own plan, the cost model's DPccp optimum (forced) and random
valid join orders (one QuickPick trial each: a random cross-product-free bushy tree, forced), each under
every hint set (`optimizer.arms.hints`). Each candidate runs once under a timeout of the best time seen so
far for that query (as Balsa bounds its exploration: a plan slower than the best known cannot be the
best), starting from native so the bound is tight from the start. The winner is then confirmed: it and
native run `repeats` times, interleaved, and the medians count. So the oracle shows how much there is to
find on this data, which is what the learned optimizer's savings are measured against.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass

from rlqopt.connectors import QueryTimeout
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.arms.hints import FORCED_ORDER, hint_sets
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import get_cost_model
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.enumerators.quickpick import quickpick
from rlqopt.optimizer.latency import LatencyQuery
from rlqopt.optimizer.plan import Plan

NATIVE_ORDER = "native"


@dataclass(frozen=True)
class OracleResult:
    query: str
    native_s: float  # median of `repeats`
    best: str  # "<order>/<hints>", e.g. "dpccp/no_nestloop"
    best_s: float  # median of `repeats` (native's median when native wins)
    candidates: int
    timeouts: int


def _orders(query: LatencyQuery, columns_of: object, random_orders: int) -> dict[str, str | None]:
    """Candidate join orders by name: native (None: the engine chooses), DPccp and random ones (SQL, forced)."""
    ctx: PlanningContext = query.ctx
    plans: dict[str, Plan] = {"dpccp": enumerate_plan("dpccp", ctx, get_cost_model("cm1")).plan}
    for seed in range(random_orders):
        plans[f"random{seed}"] = quickpick(ctx, get_cost_model("cout"), seed, trials=1)
    out: dict[str, str | None] = {NATIVE_ORDER: None}
    seen: set[str] = set()
    for name, plan in plans.items():
        sql = query.render(plan, columns_of, "postgres")  # type: ignore[arg-type]
        if sql not in seen:
            seen.add(sql)
            out[name] = sql
    return out


def _run(conn: PostgresConnector, sql: str, settings: dict[str, str], timeout_s: float) -> float | None:
    try:
        return conn.run_timed(sql, timeout_s, settings=settings).seconds
    except QueryTimeout:
        return None


def oracle(
    conn: PostgresConnector,
    query: LatencyQuery,
    columns_of: object,
    *,
    random_orders: int,
    repeats: int,
    timeout_s: float,
) -> OracleResult:
    """The fastest candidate of `query` (see the module docstring), confirmed against native by medians."""
    native_sql = query.native_sql("postgres")
    first = _run(conn, native_sql, {}, timeout_s)
    best_label, best_s = f"{NATIVE_ORDER}/default", first if first is not None else timeout_s
    candidates, timeouts = 1, int(first is None)
    texts: dict[str, tuple[str, dict[str, str]]] = {best_label: (native_sql, {})}
    for order, sql in _orders(query, columns_of, random_orders).items():
        for hints in hint_sets("postgres"):
            label = f"{order}/{hints.name}"
            if label in texts:
                continue
            settings = dict(hints.settings) | (dict(FORCED_ORDER["postgres"]) if sql is not None else {})
            text = sql if sql is not None else native_sql
            texts[label] = (text, settings)
            seconds = _run(conn, text, settings, min(timeout_s, best_s * 1.05 + 0.005))
            candidates += 1
            if seconds is None:
                timeouts += 1
            elif seconds < best_s:
                best_label, best_s = label, seconds
    native_runs, best_runs = [], []
    for _ in range(repeats):
        native_runs.append(_run(conn, native_sql, {}, timeout_s) or timeout_s)
        if best_label != f"{NATIVE_ORDER}/default":
            text, settings = texts[best_label]
            best_runs.append(_run(conn, text, settings, timeout_s) or timeout_s)
    native_s = statistics.median(native_runs)
    confirmed = statistics.median(best_runs) if best_runs else native_s
    if confirmed >= native_s:  # the single fast run did not hold up: native is as good as it gets
        return OracleResult(query.name, native_s, f"{NATIVE_ORDER}/default", native_s, candidates, timeouts)
    return OracleResult(query.name, native_s, best_label, confirmed, candidates, timeouts)
