"""The serving guard: per query template, run the native plan or a variant (a learned join order, a hint set,
or both), chosen by *measured* latency, so that no template stays slower than the engine's own plan.

Each arm's log-latency has a normal posterior. Native's comes from its own runs only; it is the default, and
the first run of every template is native, so every comparison has a measured baseline. A variant starts
from the model's prediction (its predicted log(latency / native latency); 0 without a model) with a wide
prior, and each of its runs pulls it toward what was measured:

* **exploit**: a variant replaces native only while it is faster with confidence: its posterior mean plus
  ``confidence`` standard deviations (its own and native's) lies below native's mean. So a strong
  prediction is tried once native is known, a measured win is kept, and a variant measured slower falls
  back to native on its own (its mean moves above native's).
* **explore**: Thompson sampling over the arms proposes a different arm now and then; it runs only while
  exploration stays within ``explore_share`` of all executions, and only where a failed try can be retried
  with the native plan (see `Choice.timeout_s`).
* **timeouts**: a variant runs under a timeout of ``timeout_factor`` x native's latency; one that times out
  is banned for good, and the caller re-runs the statement natively. Where the caller cannot re-run a
  statement (a prepared statement, a transaction block), no limit is set, so only a variant that already
  ran (and was measured faster) is chosen there: an unmeasured one could be slower without bound.

The guard itself is pure bookkeeping (no I/O); `server.proxy.recorder` persists its statistics, so its
choices survive restarts.
"""

from __future__ import annotations

import math
import random
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from server.workloads.store import ArmRow

NATIVE = "native"


@dataclass(frozen=True)
class GuardConfig:
    explore_share: float = 0.05  # at most this share of all executions explore
    timeout_factor: float = 2.0  # a variant is cancelled after this many times native's latency...
    min_timeout_s: float = 0.05  # ...but never sooner than this
    prior_sd: float = 0.7  # how far a prediction may be off, in log-latency, when the model does not say
    min_prior_sd: float = 0.3  # the narrowest prior a model's own uncertainty may give
    noise_sd: float = 0.15  # one execution's log-latency noise, the floor of the measured one
    confidence: float = 1.0  # standard deviations a variant must be faster by to replace native
    max_templates: int = 10_000  # templates beyond this run natively, unmeasured
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.explore_share <= 1.0:
            raise ValueError(f"explore_share must lie in [0, 1], got {self.explore_share}")
        if self.timeout_factor <= 1.0:
            raise ValueError(f"timeout_factor must be > 1 (a variant must get at least native's time), got "
                             f"{self.timeout_factor}")  # fmt: skip
        if min(self.min_timeout_s, self.prior_sd, self.noise_sd) <= 0 or self.confidence < 0:
            raise ValueError("min_timeout_s, prior_sd and noise_sd must be > 0, confidence >= 0")


@dataclass
class ArmStats:
    runs: int = 0
    log_sum: float = 0.0
    log_sq_sum: float = 0.0
    timeouts: int = 0
    banned: bool = False

    def add(self, seconds: float) -> None:
        x = math.log(max(seconds, 1e-6))
        self.runs += 1
        self.log_sum += x
        self.log_sq_sum += x * x

    @property
    def mean(self) -> float:
        return self.log_sum / self.runs

    def spread(self) -> float | None:
        """Sample standard deviation of the log-latencies (None below two runs)."""
        if self.runs < 2:
            return None
        var = (self.log_sq_sum - self.log_sum**2 / self.runs) / (self.runs - 1)
        return math.sqrt(max(var, 0.0))


@dataclass(frozen=True)
class Variant:
    """An arm the caller can run for this statement, the model's predicted log(latency / native latency), and how
    far that may be off (None: the guard's default prior width)."""

    arm: str
    predicted: float | None = None
    uncertainty: float | None = None


@dataclass(frozen=True)
class Choice:
    arm: str
    timeout_s: float | None  # run the variant under this limit, then natively if it ran out; None: no limit
    explore: bool
    reason: str


@dataclass
class _Template:
    arms: dict[str, ArmStats] = field(default_factory=dict)

    def stats(self, arm: str) -> ArmStats:
        found = self.arms.get(arm)
        if found is None:
            found = self.arms[arm] = ArmStats()
        return found


@dataclass(frozen=True)
class _Posterior:
    mean: float
    var: float


class Guard:
    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self._templates: dict[tuple[str, str], _Template] = {}
        self._lock = threading.Lock()  # choices come from the event loop, results from planning threads too
        self._rng = random.Random(self.config.seed)
        self._dirty: set[tuple[str, str, str]] = set()
        self.executions = 0
        self.explorations = 0
        self.timeouts = 0

    # -- choosing -----------------------------------------------------------------

    def choose(
        self, database: str, template: str, variants: Sequence[Variant], *, can_retry: bool, preview: bool = False
    ) -> Choice:
        """The arm to run for one execution of `template`; `can_retry`: a timed-out variant can be re-run natively.

        `preview`: the arm an execution would exploit now, for an EXPLAIN, which is no execution: nothing is
        counted, nothing explored, no template added (the exploration budget is a share of real executions).
        """
        cfg = self.config
        with self._lock:
            if not preview:
                self.executions += 1
            state = self._templates.get((database, template))
            if state is None:
                if preview:
                    return Choice(NATIVE, None, False, "native is measured first")
                if len(self._templates) >= cfg.max_templates:
                    return Choice(NATIVE, None, False, "too many templates tracked")
                state = self._templates[(database, template)] = _Template()
            native = state.stats(NATIVE)
            if native.runs == 0:
                return Choice(NATIVE, None, False, "native is measured first")
            live = [v for v in variants if not state.stats(v.arm).banned]
            if not live:
                return Choice(NATIVE, None, False, "no variant left")
            posts = self._posteriors(native, {v.arm: (v.predicted, v.uncertainty) for v in live}, state)
            # Without a retry an arm's run is not bounded by a limit: only arms that ran before may be exploited.
            trusted = posts if can_retry else {a: p for a, p in posts.items() if state.stats(a).runs}
            exploit, _ = self._exploit(native, trusted)
            timeout = max(cfg.min_timeout_s, cfg.timeout_factor * math.exp(native.mean))
            if not preview and can_retry and self.explorations + 1 <= cfg.explore_share * self.executions:
                draws = {arm: self._rng.gauss(p.mean, math.sqrt(p.var)) for arm, p in posts.items()}
                draws[NATIVE] = self._rng.gauss(native.mean, self._noise(native) / math.sqrt(native.runs))
                pick = min(draws, key=draws.__getitem__)
                if pick != exploit and pick != NATIVE:
                    self.explorations += 1
                    return Choice(pick, timeout, True, "exploring")
            if exploit == NATIVE:
                return Choice(NATIVE, None, False, "no variant is faster with confidence")
            return Choice(exploit, timeout if can_retry else None, False, "faster with confidence")

    def _noise(self, native: ArmStats) -> float:
        spread = native.spread()
        return max(self.config.noise_sd, spread if spread is not None else 0.0)

    def _posteriors(
        self, native: ArmStats, predicted: dict[str, tuple[float | None, float | None]], state: _Template
    ) -> dict[str, _Posterior]:
        """Each variant's normal prior at native's mean plus its prediction (as wide as the prediction's uncertainty),
        updated by its runs (known noise)."""
        noise = self._noise(native)
        out = {}
        for arm, (guess, uncertainty) in predicted.items():
            stats = state.stats(arm)
            prior_mean = native.mean + (guess or 0.0)
            sd = self.config.prior_sd if uncertainty is None or guess is None else max(
                self.config.min_prior_sd, uncertainty
            )  # fmt: skip
            precision = 1.0 / sd**2 + stats.runs / noise**2
            mean = (prior_mean / sd**2 + stats.log_sum / noise**2) / precision
            out[arm] = _Posterior(mean, 1.0 / precision)
        return out

    def _exploit(self, native: ArmStats, posts: dict[str, _Posterior]) -> tuple[str, float]:
        """The fastest variant that beats native with confidence (its sd and native's), else native; and its mean."""
        base_var = self._noise(native) ** 2 / native.runs
        chosen, best = NATIVE, native.mean
        for arm, post in posts.items():
            if post.mean + self.config.confidence * math.sqrt(post.var + base_var) < native.mean and post.mean < best:
                chosen, best = arm, post.mean
        return chosen, best

    # -- learning -----------------------------------------------------------------

    def record(self, database: str, template: str, arm: str, seconds: float | None) -> None:
        """One finished execution of `arm` (`seconds` None: it timed out, and the arm is banned)."""
        with self._lock:
            state = self._templates.get((database, template))
            if state is None:
                return
            stats = state.stats(arm)
            if seconds is None:
                stats.timeouts += 1
                stats.banned = True
                self.timeouts += 1
            else:
                stats.add(seconds)
            self._dirty.add((database, template, arm))

    # -- persistence and reporting --------------------------------------------------

    def load(self, rows: Iterable[ArmRow]) -> None:
        with self._lock:
            for r in rows:
                state = self._templates.setdefault((r.database, r.template), _Template())
                state.arms[r.arm] = ArmStats(r.runs, r.log_sum, r.log_sq_sum, r.timeouts, r.banned)

    def take_dirty(self) -> list[ArmRow]:
        """The arms changed since the last call, as rows to save (their totals: the last write wins)."""
        with self._lock:
            dirty, self._dirty = self._dirty, set()
            rows = []
            for database, template, arm in sorted(dirty):
                s = self._templates[(database, template)].arms[arm]
                rows.append(ArmRow(database, template, arm, s.runs, s.log_sum, s.log_sq_sum, s.timeouts, s.banned))
            return rows

    def report(self) -> dict[str, TemplateReport]:
        """`template_report` of this guard's statistics, keyed by template (databases are not told apart)."""
        with self._lock:
            out = {}
            for (_, template), state in self._templates.items():
                native = state.arms.get(NATIVE)
                runs = sum(a.runs for a in state.arms.values())
                banned = sum(a.banned for a in state.arms.values())
                if native is None or native.runs == 0:
                    out[template] = TemplateReport(None, NATIVE, None, runs, banned)
                    continue
                measured: dict[str, tuple[float | None, float | None]] = {
                    arm: (None, None) for arm, a in state.arms.items() if arm != NATIVE and a.runs and not a.banned
                }
                chosen, mean = self._exploit(native, self._posteriors(native, measured, state))
                out[template] = TemplateReport(math.exp(native.mean), chosen, math.exp(mean), runs, banned)
            return out

    def rows(self) -> list[ArmRow]:
        with self._lock:
            return [
                ArmRow(d, t, arm, s.runs, s.log_sum, s.log_sq_sum, s.timeouts, s.banned)
                for (d, t), state in self._templates.items()
                for arm, s in state.arms.items()
            ]


@dataclass(frozen=True)
class TemplateReport:
    """What one template costs natively and on the arm the guard exploits now (geometric means)."""

    native_s: float | None
    chosen: str
    chosen_s: float | None
    runs: int
    banned: int


def template_report(rows: Iterable[ArmRow], config: GuardConfig | None = None) -> dict[str, TemplateReport]:
    """Per template: native's latency and the arm a guard holding these statistics would exploit, measured alone.

    Without the model's predictions (they live with the plans, not in the store), an arm counts only through
    its own runs; the prior still keeps a single lucky run from counting as a win.
    """
    guard = Guard(config)
    guard.load(rows)
    return guard.report()
