"""Off the relay's path: captured executions and the guard's statistics, written to the workload store in batches.

The proxy hands each measured execution to `Recorder.offer`, which only samples it and appends it to a
bounded queue (a full queue drops the record and counts it: capture must never slow a query down). One
thread wakes every ``flush_interval_s``, writes the queued executions (and the statements new to the
capture workload) in one transaction, and saves the guard arms that changed, so the guard's state
survives a restart. `close` flushes what is left.
"""

from __future__ import annotations

import logging
import random
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import psycopg

from rlqopt.connectors import ConnectorError
from rlqopt.server.proxy.guard.policy import Guard
from rlqopt.server.workloads.importing import ImportedQuery, inline_params
from rlqopt.server.workloads.store import Execution, WorkloadStore

log = logging.getLogger("rlqopt.proxy")


@dataclass(frozen=True)
class CaptureConfig:
    enabled: bool = False  # opt-in: record the reorderable statements clients run
    sample: float = 0.1  # share of executions recorded
    queue_max: int = 10_000  # executions waiting for the writer; beyond it they are dropped (and counted)
    keep_per_template: int = 100  # newest executions kept per template
    max_queries: int = 10_000  # statements kept per captured workload
    workload: str = "captured-{database}"  # the workload captured statements go to, per database
    flush_interval_s: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.sample <= 1.0:
            raise ValueError(f"capture sample must lie in [0, 1], got {self.sample}")
        if min(self.queue_max, self.keep_per_template, self.max_queries) < 1 or self.flush_interval_s <= 0:
            raise ValueError("capture queue_max, keep_per_template, max_queries and flush_interval_s must be > 0")


class Recorder:
    def __init__(
        self,
        store: WorkloadStore,
        guard: Guard | None,
        config: CaptureConfig,
        *,
        dialect: str,
        fingerprint_of: Callable[[str], str],
        seed: int = 0,
    ) -> None:
        self._store = store
        self._guard = guard
        self.config = config
        self._dialect = dialect
        self._fingerprint_of = fingerprint_of  # database -> schema fingerprint, for a capture workload's record
        self._queue: deque[Execution] = deque()
        self._lock = threading.Lock()
        self._rng = random.Random(seed)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.dropped = 0
        self.written = 0
        self._thread = threading.Thread(target=self._run, name="rlqopt-recorder", daemon=True)
        self._thread.start()

    def offer(self, execution: Execution) -> None:
        """Queue one execution if capture is on and the sample takes it; never blocks, never raises."""
        if not self.config.enabled or self._rng.random() >= self.config.sample:
            return
        with self._lock:
            if len(self._queue) >= self.config.queue_max:
                self.dropped += 1
                return
            self._queue.append(execution)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.config.flush_interval_s)
            self._wake.clear()
            self.flush()

    def flush(self) -> None:
        """Write what is queued and the guard's changed arms; a store that is down loses this batch, logged."""
        with self._lock:
            batch = list(self._queue)
            self._queue.clear()
        arms = self._guard.take_dirty() if self._guard is not None else []
        try:
            if batch:
                self._store.record_executions(batch, keep_per_template=self.config.keep_per_template)
                for database in sorted({e.database for e in batch}):
                    statements = {_plannable(e, self._dialect): e.template for e in batch if e.database == database}
                    self._store.add_captured(
                        self.config.workload.format(database=database),
                        [ImportedQuery("", sql, template) for sql, template in statements.items()],
                        dialect=self._dialect, database=database, schema_fingerprint=self._fingerprint_of(database),
                        max_queries=self.config.max_queries,
                    )  # fmt: skip
                self.written += len(batch)
            self._store.save_arms(arms)
        except (psycopg.Error, ConnectorError) as exc:
            log.warning("could not write %d captured executions and %d guard arms: %s", len(batch), len(arms), exc)

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=10)
        self.flush()


def _plannable(execution: Execution, dialect: str) -> str:
    """The captured statement as a workload query: its parameters, if any, written in."""
    return execution.sql if not execution.params else inline_params(execution.sql, execution.params, dialect)
