"""A PostgreSQL wire-protocol (v3) proxy that gives multi-join SELECTs the optimizer's join order.

Clients keep their driver and point it here instead of at the database. Each client
session gets its own upstream PostgreSQL connection (or, with the embedded backend,
its own DuckDB cursor); authentication is relayed, so the proxy never weakens it.
"""

from server.proxy.config import ProxyConfig
from server.proxy.interceptor import Interceptor
from server.proxy.metrics import ProxyMetrics
from server.proxy.rewriter import PlanQueryRewriter, RewriteOutcome, Rewriter
from server.proxy.server import ProxyServer, running_in_thread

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
