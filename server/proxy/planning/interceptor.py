"""The proxy's side of each statement: plan it (cached, within a budget), then let the guard pick what runs.

`Interceptor.decide` turns a client statement into a `Decision`: which arm runs (the native plan, the
learned join order, a hint set, or both), with what settings and under what time limit, or None to relay
the statement untouched. The session that runs it reports back with `finished`, which feeds the guard
its measurement and the recorder its capture. Planning never raises into the protocol layer: a planning
error or a planning time over budget runs the client's own text, counted and logged as a fallback.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import threading
from collections import Counter, OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace

from rlqopt.optimizer.arms.hints import FORCED_ORDER, Arm, Proposal
from rlqopt.optimizer.templates import template_id
from rlqopt.server.proxy.guard.policy import Guard, Variant
from rlqopt.server.proxy.guard.recorder import Recorder
from rlqopt.server.proxy.metrics import ProxyMetrics
from rlqopt.server.proxy.planning import explain
from rlqopt.server.proxy.planning.rewriter import RewriteOutcome, Rewriter
from rlqopt.server.proxy.planning.statement_text import is_candidate
from rlqopt.server.workloads.store import Execution

log = logging.getLogger("rlqopt.proxy")


@dataclass(frozen=True)
class Decision:
    """What runs for one client statement, and what to report when it is done."""

    proposal: Proposal
    timeout_s: float | None  # cancel the variant after this, then run the client's own text
    explore: bool
    template: str
    database: str
    original: str  # the client's text
    # An EXPLAIN's (`planning.explain`): the notice the client gets; the statement is neither counted nor measured.
    explain: explain.Note | None = None

    @property
    def arm(self) -> str:
        return self.proposal.label

    @property
    def untouched(self) -> bool:
        """Run the client's own bytes: the native plan with no settings of the proxy's."""
        return self.proposal.arm.is_native

    @property
    def forced(self) -> bool:
        """The text is a join order the engine must keep."""
        return self.proposal.arm.order == "learned"


def offered(sql: str, outcome: RewriteOutcome, dialect: str) -> tuple[Proposal, ...]:
    """The arms of a statement: the rewriter's own, or native and its rewrite (forced) when it gave none."""
    if outcome.proposals:
        return outcome.proposals
    native = Proposal(Arm("native"), sql, ())
    if outcome.sql is None:
        return (native,)
    return native, Proposal(Arm("learned"), outcome.sql, FORCED_ORDER.get(dialect, ()))


class Interceptor:
    """Decides, per statement, what runs; never raises into the protocol layer."""

    def __init__(
        self,
        rewriter: Rewriter,
        metrics: ProxyMetrics,
        *,
        budget_s: float,
        dialect: str = "postgres",
        cache_size: int = 1024,
        workers: int = 2,
        guard: Guard | None = None,
        recorder: Recorder | None = None,
    ) -> None:
        self._rewriter = rewriter
        self._metrics = metrics
        self._budget_s = budget_s
        self._dialect = dialect
        self.guard = guard
        self.recorder = recorder
        self._cache: OrderedDict[tuple[str, str], RewriteOutcome] = OrderedDict()
        self._cache_size = cache_size
        self._cache_lock = threading.Lock()  # late planning results arrive on a worker thread
        self._planning: dict[tuple[str, str], Future[RewriteOutcome]] = {}  # (database, text) being planned now
        self._planning_templates: Counter[tuple[str, str]] = Counter()  # (database, template): its jobs in flight
        self._pool = ThreadPoolExecutor(
            max_workers=workers, thread_name_prefix="rlqopt-plan", initializer=_background_priority
        )

    def _remember(self, key: tuple[str, str], template: tuple[str, str], job: Future[RewriteOutcome]) -> None:
        with self._cache_lock:
            if self._planning.get(key) is job:
                del self._planning[key]
            self._planning_templates[template] -= 1
            if self._planning_templates[template] <= 0:
                del self._planning_templates[template]
            if job.cancelled():
                return
            self._cache[key] = job.result()
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)

    def _job(
        self, key: tuple[str, str], template: str, *, one_per_template: bool = False
    ) -> Future[RewriteOutcome] | None:
        """The planning of `key`'s text: the one in progress, or a new one (an execution that stops waiting for it
        and the next one of the same text must not plan it twice). Its outcome is cached when it ends.

        `one_per_template`: None instead of a new job while another text of `template` is being planned (a caller
        that need not wait: new literals on every execution must not queue a job each on the shared pool)."""
        pending = (key[0], template)
        with self._cache_lock:
            job = self._planning.get(key)
            if job is not None:
                return job
            cached = self._cache.get(key)
            if cached is not None:  # it ended since the caller looked in the cache: not planned again
                done: Future[RewriteOutcome] = Future()
                done.set_result(cached)
                return done
            if one_per_template and pending in self._planning_templates:
                return None
            job = self._planning[key] = self._pool.submit(self._plan, key[1], key[0])
            self._planning_templates[pending] += 1
        job.add_done_callback(lambda f: self._remember(key, pending, f))
        return job

    def _plan(self, sql: str, database: str) -> RewriteOutcome:
        try:
            return self._rewriter.rewrite(sql, database=database)
        except Exception as exc:  # a rewriter bug must never reach a client
            return RewriteOutcome(None, f"optimizer error: {type(exc).__name__}: {exc}", 0.0, fallback=True)

    def _prefetch(self, sql: str, database: str, template: str) -> None:
        """Plan `sql` off the request path, logged and counted as planning is when it ends. One job per template at
        a time (`_job`'s `one_per_template`): a burst of a new template (new literals, many sessions) must not queue
        planning jobs that would push other statements' planning over its budget on the shared pool."""
        key = (database, sql)
        with self._cache_lock:
            if key in self._cache:
                return
        job = self._job(key, template, one_per_template=True)
        if job is not None:
            job.add_done_callback(lambda f: None if f.cancelled() else self._log(sql, f.result(), False))

    async def _outcome(
        self, sql: str, database: str, template: str, budget_s: float, *, can_go_native: bool
    ) -> tuple[RewriteOutcome | None, bool]:
        """The planning outcome of `sql` and whether it was cached; None when it is not ready within `budget_s`
        (it goes on planning, and the next run of the same text finds it cached). `can_go_native`: the caller runs
        native when the plan is not ready, so it starts no job while another text of the template is planned."""
        key = (database, sql)
        with self._cache_lock:
            outcome = self._cache.get(key)
        if outcome is not None:
            return outcome, True
        job = self._job(key, template, one_per_template=can_go_native)
        if job is None:
            return None, False
        # A caller that runs native meanwhile leaves the plan to finish for the next run (shielded); one that falls
        # back to the client's text cancels it if it has not started, so a planner slower than the budget does not
        # pile up jobs nobody waits for.
        waiting = asyncio.wrap_future(job)
        try:
            return await asyncio.wait_for(asyncio.shield(waiting) if can_go_native else waiting, budget_s), False
        except TimeoutError:
            return None, False
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if job.cancelled() and (task is None or not task.cancelling()):
                return None, False  # another waiter's time ran out first and cancelled the shared job
            raise

    async def decide(self, sql: str, *, database: str, allow_params: bool, can_retry: bool) -> Decision | None:
        """What to run for `sql`: None to relay it untouched and unmeasured (nothing to reorder, or a fallback).

        `can_retry`: the session can re-run the client's text if a variant runs out of time (a simple Query
        outside a transaction block), so the guard may try variants it has not measured yet.

        An EXPLAIN of a statement is decided as that statement would be now, and runs as the chosen arm with
        the client's EXPLAIN in front (`server.proxy.planning.explain`).
        """
        wrapped = explain.split(sql)
        statement = sql if wrapped is None else wrapped.statement
        if not is_candidate(statement, allow_params=allow_params):
            return None
        template = template_id(statement)
        budget_s = self._budget_s
        if wrapped is None and self.guard is not None:
            if self.guard.unmeasured(database, template):
                # Native runs first whatever the planner offers, so this execution need not wait for planning: it
                # plans in the background, and a later execution of the same text finds the arms cached.
                self._prefetch(statement, database, template)
                return self._native(statement, database, template, sql, can_retry)
            # The guard can always run native, so waiting for a plan may cost this execution only a small share
            # of what native costs: a cold plan (a new text, a first model load) goes on in the background.
            native_s = self.guard.native_seconds(database, template)
            if native_s is not None:
                budget_s = min(budget_s, self.guard.config.plan_wait_share * native_s)
        can_go_native = wrapped is None and self.guard is not None
        outcome, cached = await self._outcome(statement, database, template, budget_s, can_go_native=can_go_native)
        if outcome is None:
            if can_go_native:
                self._metrics.add(guard_plans_not_ready=1)
                log.debug("planning not ready within %.1f ms: the native plan runs", budget_s * 1000)
                return self._native(statement, database, template, sql, can_retry)
            outcome = RewriteOutcome(None, f"planning over budget: {budget_s:g}s", budget_s, True)
        self._log(statement, outcome, cached)
        arms = offered(statement, outcome, self._dialect)
        if len(arms) == 1:
            return None
        if self.guard is None:  # every statement runs as the planner's rewrite (forced, no hints), as before the guard
            chosen = next((p for p in arms if p.arm == Arm("learned")), None)
            if chosen is None:
                return None
            timeout_s, explore, reason = None, False, ""
        else:
            choice = self.guard.choose(
                database, template, [Variant(p.label, p.predicted, p.uncertainty) for p in arms[1:]],
                can_retry=can_retry, preview=wrapped is not None, text=statement,
            )  # fmt: skip
            chosen = next(p for p in arms if p.label == choice.arm)
            timeout_s, explore, reason = choice.timeout_s, choice.explore, choice.reason
        if explore:
            self._metrics.add(guard_explorations=1)
        if wrapped is None:
            return Decision(chosen, timeout_s, explore, template, database, sql)
        note = explain.note(chosen, dialect=self._dialect, join_order=outcome.join_order, reason=reason)
        shown = replace(chosen, sql=wrapped.prefix + chosen.sql)  # no time limit: an EXPLAIN is not re-run
        return Decision(shown, None, False, template, database, sql, note)

    def _native(self, statement: str, database: str, template: str, sql: str, can_retry: bool) -> Decision:
        """The native plan, measured: the guard counts the execution and records its latency."""
        assert self.guard is not None
        self.guard.choose(database, template, (), can_retry=can_retry, text=statement)
        return Decision(Proposal(Arm("native"), statement, ()), None, False, template, database, sql)

    def started(self, decision: Decision) -> None:
        """The session runs `decision` now (counted here, where both backends pass)."""
        if not decision.untouched and decision.explain is None:
            self._metrics.add(rewritten=1)

    def finished(
        self, decision: Decision, seconds: float | None, *, rows: int | None = None,
        params: list[str | None] | None = None,
    ) -> None:  # fmt: skip
        """`decision` ran in `seconds` (None: it ran out of time and the client's text ran instead)."""
        if decision.explain is not None:  # an EXPLAIN (even ANALYZE) is no sample of the statement's latency
            return
        if seconds is None:
            self._metrics.add(guard_timeouts=1)
            log.warning("guard: arm %s of template %s ran out of time; banned, the native plan ran",
                        decision.arm, decision.template)  # fmt: skip
        if self.guard is not None:
            self.guard.record(decision.database, decision.template, decision.arm, seconds, text=decision.original)
        if self.recorder is not None:
            self.recorder.offer(Execution(
                decision.database, decision.template, decision.original, params, decision.arm, seconds, rows,
                timed_out=seconds is None,
            ))  # fmt: skip

    def _log(self, sql: str, outcome: RewriteOutcome, cached: bool) -> None:
        planning_ms = 0.0 if cached else outcome.planning_s * 1000
        if outcome.sql is not None:
            if not cached:
                self._metrics.add(planning_s_total=outcome.planning_s)
            log.info(
                "rewrite original=%s rewritten=%s planning_ms=%.2f cached=%s reason=%s",
                template_id(sql), template_id(outcome.sql), planning_ms, cached, outcome.reason,
            )  # fmt: skip
        elif outcome.fallback:
            self._metrics.fallback(outcome.reason.split(":")[0])
            log.warning(
                "fallback original=%s planning_ms=%.2f cached=%s reason=%s",
                template_id(sql), planning_ms, cached, outcome.reason,
            )  # fmt: skip
        else:
            log.debug("unchanged original=%s reason=%s", template_id(sql), outcome.reason)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        if self.recorder is not None:
            self.recorder.close()


PLANNING_NICE = 10  # planning threads' nice above the process's: about a tenth of the CPU when the relay wants it


def _background_priority() -> None:
    """Planning threads run at a lower CPU priority (Linux sets it per thread): on a busy machine the sessions'
    relaying and the statements the server runs for them go first, planning takes what is left."""
    with contextlib.suppress(AttributeError, OSError):
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + PLANNING_NICE))
