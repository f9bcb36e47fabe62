"""Proxy configuration as one frozen dataclass, built by the CLI or by tests."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from rlqopt.server.proxy.duckdb.auth import DuckAuth


@dataclass(frozen=True)
class ProxyConfig:
    """Where the proxy listens, what it fronts, and the limits that keep a bad client from hurting others.

    `message_timeout_s` bounds how long a half-received message may stay incomplete, so a
    client that sends a truncated message and stalls gets an error instead of holding a
    session open forever; idle time between messages is not limited.

    `c_relay` lets the C relay thread (offload.py) forward the traffic of sessions that need
    no editing; off, every byte goes through the Python relay (same results, more CPU).

    `duck_auth` (duckdb/auth.py) holds the embedded backend's logins (trust only on loopback, checked here so a
    bad combination fails at start, not at the first client); `duck_external_access` lets its
    clients reach the host's files and extensions through SQL.

    `guard` puts the serving guard between planning and execution: a template runs natively
    until a variant is measured faster with confidence, and exploration stays under
    `guard_explore_share` of all executions.
    """

    backend: Literal["postgres", "duckdb"] = "postgres"
    listen_host: str = "127.0.0.1"
    listen_port: int = 6432
    upstream_host: str = "127.0.0.1"
    upstream_port: int = 5432
    duckdb_path: Path | None = None
    duck_auth: DuckAuth = field(default_factory=DuckAuth)
    duck_external_access: bool = False
    tls_cert: Path | None = None
    tls_key: Path | None = None
    max_message_bytes: int = 64 * 1024 * 1024
    message_timeout_s: float = 30.0
    connect_timeout_s: float = 5.0
    intercept: bool = True
    planning_budget_s: float = 2.0
    rewrite_cache_size: int = 1024
    c_relay: bool = True
    # The serving guard (server/proxy/guard/policy.py): choose each template's arm by measured latency, native first.
    # Off, every statement the optimizer can reorder runs as its rewrite.
    guard: bool = True
    guard_explore_share: float = 0.05

    def __post_init__(self) -> None:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("TLS needs both tls_cert and tls_key (got only one)")
        if self.backend == "duckdb" and self.duckdb_path is None:
            raise ValueError("the duckdb backend needs duckdb_path")
        if self.backend == "duckdb":
            self.duck_auth.check_listen(self.listen_host)
        if self.max_message_bytes < 1024:
            raise ValueError(f"max_message_bytes={self.max_message_bytes} is too small to carry a query")
        if not 0.0 <= self.guard_explore_share <= 1.0:
            raise ValueError(f"guard_explore_share must lie in [0, 1], got {self.guard_explore_share}")
        for name in ("message_timeout_s", "connect_timeout_s", "planning_budget_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
