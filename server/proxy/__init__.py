"""A PostgreSQL wire-protocol (v3) proxy that gives multi-join SELECTs the optimizer's join order.

Clients keep their driver and point it here instead of at the database. Each client
session gets its own upstream PostgreSQL connection (or, with the embedded backend,
its own DuckDB cursor); authentication is relayed, so the proxy never weakens it.
"""

from rlqopt.server.proxy.config import ProxyConfig
from rlqopt.server.proxy.metrics import ProxyMetrics
from rlqopt.server.proxy.planning.interceptor import Interceptor
from rlqopt.server.proxy.planning.rewriter import PlanQueryRewriter, RewriteOutcome, Rewriter
from rlqopt.server.proxy.server import ProxyServer, running_in_thread

__all__ = [
    "Interceptor",
    "PlanQueryRewriter",
    "ProxyConfig",
    "ProxyMetrics",
    "ProxyServer",
    "RewriteOutcome",
    "Rewriter",
    "running_in_thread",
]
