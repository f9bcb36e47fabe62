"""Executors for database replicas: one Ray actor per replica, each holding its own connector, as Balsa runs
its query executions on several PostgreSQL instances at once.

`Replicas.map(fn, work)` calls ``fn(connector, *args)`` for every tuple of `work`, each on whichever replica
is free next, and returns the results in the order of `work`, so what a caller builds from them does not
depend on which replica was faster. An actor whose process dies is restarted (``max_restarts``) and the
call it was running is retried on it (``max_task_retries``): the connector is re-opened by the restarted
actor's constructor. Without Ray, `InProcessReplicas` calls the same functions on connectors in this process,
one after another.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Protocol, TypeVar

from psycopg.conninfo import conninfo_to_dict

from rlqopt.connectors.base import Connector
from rlqopt.connectors.scaleout.runtime import ray_available, start
from rlqopt.connectors.settings import get_settings

T = TypeVar("T")
log = logging.getLogger(__name__)


class Replicas(Protocol):
    def map(self, fn: Callable[..., T], work: Sequence[tuple[Any, ...]]) -> list[T]: ...


@dataclass
class InProcessReplicas:
    connectors: Sequence[Connector]

    def map(self, fn: Callable[..., T], work: Sequence[tuple[Any, ...]]) -> list[T]:
        return [fn(self.connectors[i % len(self.connectors)], *args) for i, args in enumerate(work)]


class _Replica:
    """The actor: a PostgreSQL connector of its own (one connection: a replica runs one plan at a time)."""

    def __init__(self, dsn: str) -> None:
        from rlqopt.connectors.postgres import PostgresConnector

        self.connector = PostgresConnector(dsn, max_size=1)

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        return fn(self.connector, *args)

    def pid(self) -> int:
        import os

        return os.getpid()


class RayReplicas:
    def __init__(self, dsns: Sequence[str], restarts: int = 3) -> None:
        import ray

        if not dsns:
            raise ValueError("RayReplicas needs at least one replica DSN")
        start(len(dsns))
        # An executor waits on its database rather than computing, so it holds no CPU a search task needs.
        actor = ray.remote(num_cpus=0, max_restarts=restarts, max_task_retries=restarts)(_Replica)
        self.actors: list[Any] = [actor.remote(dsn) for dsn in dsns]

    def map(self, fn: Callable[..., T], work: Sequence[tuple[Any, ...]]) -> list[T]:
        from ray.util import ActorPool

        pool = ActorPool(self.actors)
        return list(pool.map(lambda a, args: a.call.remote(fn, *args), list(work)))

    def pids(self) -> list[int]:
        import ray

        return list(ray.get([a.pid.remote() for a in self.actors]))

    def close(self) -> None:
        import ray

        for a in self.actors:
            ray.kill(a, no_restart=True)


def replica_dsns() -> list[str]:
    """The ``replica_dsns`` setting as a list (comma-separated DSNs)."""
    return [d.strip() for d in get_settings().replica_dsns.split(",") if d.strip()]


def replicas_for(connector: Connector) -> Replicas | None:
    """The configured replicas if each holds the schema `connector` reads, else None (training runs serially):
    the setting is process-wide, and plans run on another database would give wrong labels or row counts."""
    dsns = replica_dsns()
    if len(dsns) < 2 or not ray_available():
        return None
    from rlqopt.connectors.fingerprint import schema_fingerprint
    from rlqopt.connectors.postgres import PostgresConnector

    wanted = schema_fingerprint(connector)
    for dsn in dsns:
        with PostgresConnector(dsn, max_size=1) as replica:
            if schema_fingerprint(replica) != wanted:
                host, db = conninfo_to_dict(dsn).get("host", ""), conninfo_to_dict(dsn).get("dbname", "")
                log.warning("replica %s/%s holds another schema than the training database: running serially", host, db)
                return None
    return replicas_from_settings()


@lru_cache(maxsize=1)
def replicas_from_settings() -> Replicas | None:
    """One actor per configured replica when Ray is installed and at least two are configured, else None;
    the actors live as long as the process, so each training round reuses their connections."""
    dsns = replica_dsns()
    if len(dsns) < 2 or not ray_available():
        return None
    return RayReplicas(dsns, get_settings().parallel_task_retries)
