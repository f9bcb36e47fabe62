"""The worker: claim a job, run its handler under a heartbeat, record the outcome.

A heartbeat thread refreshes the job's lease while the handler runs. Any worker (and the API's
reads) can then tell a job whose worker died: its lease goes stale, and `JobStore.reap_stale`
puts it back in the queue or fails it with the reason. The same heartbeat carries cancel
requests back to the handler, which polls `JobContext.should_stop()` between search steps.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import uuid
from collections.abc import Callable, Mapping
from typing import Any

from rlqopt.server.jobs.store import Job, JobStore

log = logging.getLogger("rlqopt.worker")


class JobCancelled(Exception):
    """Raised by a handler that stopped because cancel was requested; `result` is what it had so far."""

    def __init__(self, result: dict[str, Any] | None = None) -> None:
        super().__init__("cancelled")
        self.result = result


class JobFailed(Exception):
    """An expected failure whose message is the whole story (no traceback needed)."""


class JobInterrupted(Exception):
    """The handler stopped because its worker is shutting down or lost the lease; the job is not finished."""


class JobContext:
    """What a handler may do with its job: report progress, checkpoint, and ask whether to stop."""

    def __init__(self, store: JobStore, job: Job, worker_id: str, shutdown: threading.Event | None = None) -> None:
        self.store = store
        self.job = job
        self.worker_id = worker_id
        self.cancel_requested = threading.Event()
        self.lease_lost = threading.Event()
        self.shutdown = shutdown or threading.Event()
        if job.cancel_requested:
            self.cancel_requested.set()

    def should_stop(self) -> bool:
        return self.cancel_requested.is_set() or self.lease_lost.is_set() or self.shutdown.is_set()

    def raise_if_stopped(self, partial: dict[str, Any] | None = None) -> None:
        """Call after an anytime step returned early: turn the reason it stopped into the matching outcome."""
        if self.cancel_requested.is_set():
            raise JobCancelled(partial)
        if self.lease_lost.is_set():
            raise JobInterrupted("lost the job's lease (presumed dead and re-queued)")
        if self.shutdown.is_set():
            raise JobInterrupted("the worker is shutting down")

    def report(self, kind: str, **data: Any) -> None:
        self.store.report(self.job.id, self.worker_id, kind, data)

    def checkpoint(self, data: dict[str, Any]) -> None:
        self.store.save_checkpoint(self.job.id, self.worker_id, data)


Handler = Callable[[Job, JobContext], dict[str, Any]]


def default_worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"


class Worker:
    def __init__(
        self,
        store: JobStore,
        handlers: Mapping[str, Handler],
        *,
        heartbeat_s: float,
        stale_after_s: float,
        poll_s: float = 0.5,
        worker_id: str | None = None,
    ) -> None:
        if stale_after_s <= 2 * heartbeat_s:
            raise ValueError(f"stale_after_s ({stale_after_s}) must exceed twice heartbeat_s ({heartbeat_s})")
        self.store = store
        self.handlers = dict(handlers)
        self.heartbeat_s = heartbeat_s
        self.stale_after_s = stale_after_s
        self.poll_s = poll_s
        self.worker_id = worker_id or default_worker_id()
        # Set by `stop()`: the loop ends, and a running job stops at its next step and goes back to the queue.
        self.stopping = threading.Event()

    def stop(self) -> None:
        self.stopping.set()

    def run_forever(self) -> None:
        log.info("worker %s polling for %s jobs", self.worker_id, ", ".join(sorted(self.handlers)))
        while not self.stopping.is_set():
            try:
                ran = self.run_once()
            except Exception:
                log.exception("worker loop error; retrying")
                ran = False
            if not ran:
                self.stopping.wait(self.poll_s)

    def run_once(self) -> bool:
        """Reap stale jobs, then claim and run at most one; return whether one ran."""
        for stale in self.store.reap_stale(self.stale_after_s):
            log.warning("job %s: %s -> %s", stale.id, stale.error, stale.status)
        job = self.store.claim(self.worker_id, list(self.handlers))
        if job is None:
            return False
        self._run(job)
        return True

    def _run(self, job: Job) -> None:
        log.info("job %s (%s) claimed, attempt %d of %d", job.id, job.kind, job.attempts, job.max_attempts)
        ctx = JobContext(self.store, job, self.worker_id, self.stopping)
        done = threading.Event()
        beat = threading.Thread(target=self._heartbeat, args=(ctx, done), daemon=True, name=f"heartbeat-{job.id}")
        beat.start()
        status, result, error = "succeeded", None, None
        try:
            ctx.report("started", attempt=job.attempts, worker=self.worker_id)
            result = self.handlers[job.kind](job, ctx)
        except JobCancelled as exc:
            status, result, error = "cancelled", exc.result, "cancelled on request"
        except JobFailed as exc:
            status, error = "failed", str(exc)
        except JobInterrupted as exc:
            done.set()
            beat.join()
            if not ctx.lease_lost.is_set() and self.store.release(job.id, self.worker_id, str(exc)):
                log.info("job %s released back to the queue: %s", job.id, exc)
            else:
                log.warning("job %s: %s; its outcome is left to the worker that took it over", job.id, exc)
            return
        except Exception as exc:
            log.exception("job %s failed", job.id)
            status, error = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            done.set()
            beat.join()
        if not self.store.finish(job.id, self.worker_id, status, result=result, error=error):  # type: ignore[arg-type]
            log.warning("job %s: lease lost before it finished; its outcome (%s) was dropped", job.id, status)
        else:
            log.info("job %s %s%s", job.id, status, f": {error}" if error else "")

    def _heartbeat(self, ctx: JobContext, done: threading.Event) -> None:
        while not done.wait(self.heartbeat_s):
            try:
                cancel = self.store.heartbeat(ctx.job.id, self.worker_id)
            except Exception:
                log.exception("heartbeat for job %s failed", ctx.job.id)
                continue
            if cancel is None:
                ctx.lease_lost.set()
            elif cancel:
                ctx.cancel_requested.set()
