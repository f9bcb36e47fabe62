"""The serving guard: per query template, run the native plan or a variant (a learned join order, a hint set,
or both), chosen by *measured* latency, so that no template stays slower than the engine's own plan.

Per template the guard keeps each arm's log-latency statistics. Native is the default, and the first run of
every template is native, so every comparison has a measured baseline. Then:

* **serve** a variant only on measured evidence that it is faster: the posterior of its log-latency ratio to
  native (the difference of the two measured means, with the template's pooled noise, under a prior centred on
  no difference) must lie below 0 with ``confidence`` standard deviations to spare. A model's prediction never
  counts here: the held-out worst cases are arms a model predicted faster. A variant measured slower, or one
  whose further runs pull its mean up, falls back to native on its own.
* **re-measure native**: while a variant is served, one execution in 1 / ``recheck_share`` runs natively, so the
  comparison is against native as it is now (drift), not one old run.
* **forget**: an arm's statistics are halved once they hold ``memory`` runs, and before a run that is a surprise
  (``surprise`` noise deviations from the arm's mean): old measurements fade, and a change (new data under a
  plan) moves the mean within a few runs, so a served variant that turns slower falls back quickly.
* **explore** only within the budget: at most ``explore_share`` of all executions run an arm not proven faster,
  and only where a failed try can be retried natively (see `Choice.timeout_s`). Thompson sampling picks the arm
  (a prior at the model's prediction, then its measured runs), and the budget goes where the time is: a template
  explores with probability its native latency over the typical execution's, so a 5 ms query does not spend the
  budget a 5 s query could save from.
* **per text**: a template's texts differ in their literals, and an arm faster on one may be slower on another
  (JOB's 6a and 6c are one template). The template's evidence for an arm is its *paired* runs where it has
  some (each run over the native latency of its own text, so the texts' own speeds cancel), else the raw means
  as above; serving needs it to show the arm faster with confidence. On a text with runs of its own, native's
  and the arm's, that evidence (widened by ``text_sd``, how far texts may differ) is the prior the text's runs
  update, and the arm is not served there if the result puts it slower, nor explored as often: one paired
  run moves a text's verdict only as far as its noise allows, and a text where the arm measures slower stops
  getting it. A text seen again with no native run yet runs native until it has one, to pair; its timeouts are
  against its own native where known. The per-text record is bounded (``max_texts`` per template, the least
  recently executed forgotten) and kept in memory only: after a restart the template's raw statistics carry
  on, and texts pair again as they recur. A prepared statement is one text whatever its parameters.
* **timeouts**: a variant runs under a timeout of ``timeout_factor`` x native's latency; one that times out
  is banned for good, and the caller re-runs the statement natively. Where the caller cannot re-run a
  statement (a prepared statement, a transaction block), no limit is set, so only a variant already proven
  faster is chosen there.

The guard itself is pure bookkeeping (no I/O); `server.proxy.guard.recorder` persists its statistics, so its
choices survive restarts.
"""

from __future__ import annotations

import hashlib
import math
import random
import threading
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field

from rlqopt.server.workloads.store import ArmRow

NATIVE = "native"


@dataclass(frozen=True)
class GuardConfig:
    explore_share: float = 0.05  # at most this share of all executions explore
    timeout_factor: float = 2.0  # a variant is cancelled after this many times native's latency...
    min_timeout_s: float = 0.05  # ...but never sooner than this
    prior_sd: float = 0.7  # exploration: how far a prediction may be off, in log-latency, when the model does not say
    min_prior_sd: float = 0.3  # exploration: the narrowest prior a model's own uncertainty may give
    skeptic_sd: float = 0.5  # serving: the prior on log(variant / native), centred on no difference
    noise_sd: float = 0.25  # one execution's log-latency noise before a template's own runs say otherwise...
    noise_dof: float = 4.0  # ...worth this many degrees of freedom against the template's measured spread
    confidence: float = 1.645  # serving: standard deviations of evidence (one-sided 95%)
    recheck_share: float = 0.1  # while a variant is served, native keeps at least this share of the runs
    memory: int = 200  # an arm's statistics are halved once they hold this many runs...
    surprise: float = 3.0  # ...and before a run this many noise standard deviations from the arm's mean
    max_templates: int = 10_000  # templates beyond this run natively, unmeasured
    plan_wait_share: float = 0.1  # an execution waits for its plan at most this share of native's latency
    max_texts: int = 32  # per template, the texts whose own native and variant runs are remembered...
    text_sd: float = 0.3  # ...and how far an arm's log-ratio to native may differ between a template's texts
    seed: int = 0

    def __post_init__(self) -> None:
        if self.plan_wait_share < 0:
            raise ValueError(f"plan_wait_share must be >= 0, got {self.plan_wait_share}")
        if not 0.0 <= self.explore_share <= 1.0 or not 0.0 <= self.recheck_share < 1.0:
            raise ValueError(f"explore_share must lie in [0, 1] and recheck_share in [0, 1), got "
                             f"{self.explore_share}, {self.recheck_share}")  # fmt: skip
        if self.timeout_factor <= 1.0:
            raise ValueError(f"timeout_factor must be > 1 (a variant must get at least native's time), got "
                             f"{self.timeout_factor}")  # fmt: skip
        if min(self.min_timeout_s, self.prior_sd, self.skeptic_sd, self.noise_sd, self.noise_dof) <= 0:
            raise ValueError("min_timeout_s, prior_sd, skeptic_sd, noise_sd and noise_dof must be > 0")
        if self.confidence < 0 or self.memory < 4 or self.surprise <= 0:
            raise ValueError("confidence must be >= 0, memory >= 4 and surprise > 0")
        if self.max_texts < 0 or self.text_sd <= 0:
            raise ValueError(f"max_texts must be >= 0 and text_sd > 0, got {self.max_texts}, {self.text_sd}")


@dataclass(slots=True)
class ArmStats:
    runs: int = 0
    log_sum: float = 0.0
    log_sq_sum: float = 0.0
    timeouts: int = 0
    banned: bool = False

    def add(self, seconds: float, memory: int, surprise_var: float) -> None:
        """One measured run. The sums are halved first (mean and spread kept, weight halved) at `memory` runs, and
        when the run is a surprise: further from the mean than `surprise_var` (a squared distance) allows, as when
        the data changed under a plan, so the arm's mean follows it within a few runs instead of its whole past."""
        x = math.log(max(seconds, 1e-6))
        surprised = self.runs >= 2 and (x - self.mean) ** 2 > surprise_var * (1.0 + 1.0 / self.runs)
        if self.runs >= memory or surprised:
            keep = self.runs // 2
            self.log_sum *= keep / self.runs
            self.log_sq_sum *= keep / self.runs
            self.runs = keep
        self.runs += 1
        self.log_sum += x
        self.log_sq_sum += x * x

    @property
    def mean(self) -> float:
        return self.log_sum / self.runs

    def squared_deviations(self) -> float:
        """Sum of squared deviations of the log-latencies from their mean (0 below two runs)."""
        if self.runs < 2:
            return 0.0
        return max(self.log_sq_sum - self.log_sum**2 / self.runs, 0.0)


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


@dataclass(slots=True)
class _Text:
    """One text of a template: each arm's runs on it, unadjusted (native's give the text its own baseline)."""

    arms: dict[str, ArmStats] = field(default_factory=dict)
    executions: int = 0

    def stats(self, arm: str) -> ArmStats:
        return self.arms.setdefault(arm, ArmStats())

    def native_mean(self) -> float | None:
        native = self.arms.get(NATIVE)
        return native.mean if native is not None and native.runs else None


@dataclass
class _Template:
    arms: dict[str, ArmStats] = field(default_factory=dict)
    served_since_native: int = 0  # executions served by a variant since native last ran (in memory only)
    texts: OrderedDict[bytes, _Text] = field(default_factory=OrderedDict)  # least recently executed first
    paired: dict[str, ArmStats] = field(default_factory=dict)  # per variant: each run / its text's native (memory)

    def stats(self, arm: str) -> ArmStats:
        found = self.arms.get(arm)
        if found is None:
            found = self.arms[arm] = ArmStats()
        return found

    def text(self, text: str | None, limit: int, *, execute: bool) -> _Text | None:
        """The record of `text` (its digest is the key); None when `text` is None or `limit` is 0, or when there
        is none and this is no execution (`execute` false: a preview neither adds a text nor reorders them)."""
        if text is None or limit == 0:
            return None
        key = hashlib.blake2b(text.encode(), digest_size=12).digest()
        found = self.texts.get(key)
        if not execute:
            return found
        if found is None:
            found = self.texts[key] = _Text()
            while len(self.texts) > limit:
                self.texts.popitem(last=False)
        self.texts.move_to_end(key)
        return found

    def text_arms(self) -> Iterator[ArmStats]:
        return (a for t in self.texts.values() for a in t.arms.values())


@dataclass(frozen=True)
class _Posterior:
    """Of log(variant latency / native latency)."""

    mean: float
    var: float

    def upper(self, z: float) -> float:
        return self.mean + z * math.sqrt(self.var)

    def update(self, observed: float, var: float) -> _Posterior:
        """With one normal observation of the log-ratio, `observed` with variance `var`."""
        precision = 1.0 / self.var + 1.0 / var
        return _Posterior((self.mean / self.var + observed / var) / precision, 1.0 / precision)


class Guard:
    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self._templates: dict[tuple[str, str], _Template] = {}
        self._lock = threading.Lock()  # choices come from the event loop, results from planning threads too
        self._rng = random.Random(self.config.seed)
        self._dirty: set[tuple[str, str, str]] = set()
        self._last: dict[tuple[str, str], Choice] = {}
        self._typical_log_s: float | None = None  # running mean log-latency of native executions (all templates)
        self._native_seen = 0
        self.executions = 0
        self.explorations = 0
        self.timeouts = 0

    # -- choosing -----------------------------------------------------------------

    def choose(
        self, database: str, template: str, variants: Sequence[Variant], *, can_retry: bool, preview: bool = False,
        text: str | None = None,
    ) -> Choice:  # fmt: skip
        """The arm to run for one execution of `template`; `can_retry`: a timed-out variant can be re-run natively.

        `preview`: the arm an execution would serve now, for an EXPLAIN, which is no execution: nothing is
        counted, nothing explored, no template added (the exploration budget is a share of real executions).
        `text`: the statement's own text (the literals that make it one of the template's texts), None if unknown.
        """
        with self._lock:
            choice = self._choose((database, template), variants, can_retry=can_retry, preview=preview, text=text)
            if not preview and (database, template) in self._templates:
                self._last[(database, template)] = choice
            return choice

    def unmeasured(self, database: str, template: str) -> bool:
        """Whether the next execution of `template` runs natively to measure it (so needs no arms to choose from)."""
        with self._lock:
            state = self._templates.get((database, template))
            if state is None:
                return len(self._templates) < self.config.max_templates
            native = state.arms.get(NATIVE)
            return native is None or native.runs == 0

    def native_seconds(self, database: str, template: str) -> float | None:
        """Native's typical latency for `template` (the geometric mean of its runs), None before it has one."""
        with self._lock:
            state = self._templates.get((database, template))
            native = state.arms.get(NATIVE) if state is not None else None
            return math.exp(native.mean) if native is not None and native.runs else None

    def last_choice(self, database: str, template: str) -> Choice | None:
        """What the latest execution of `template` ran, and why (a replay's record of arms and explorations)."""
        with self._lock:
            return self._last.get((database, template))

    def _choose(
        self, key: tuple[str, str], variants: Sequence[Variant], *, can_retry: bool, preview: bool, text: str | None
    ) -> Choice:
        cfg = self.config
        if not preview:
            self.executions += 1
        state = self._templates.get(key)
        if state is None:
            if preview:
                return Choice(NATIVE, None, False, "native is measured first")
            if len(self._templates) >= cfg.max_templates:
                return Choice(NATIVE, None, False, "too many templates tracked")
            state = self._templates[key] = _Template()
        native = state.stats(NATIVE)
        own = state.text(text, cfg.max_texts, execute=not preview)
        seen = 0
        if own is not None:
            seen, own.executions = own.executions, own.executions + (not preview)
        if native.runs == 0:
            return Choice(NATIVE, None, False, "native is measured first")
        if own is not None and seen and own.native_mean() is None:  # it recurs: measure it, to pair its variants
            if not preview:
                state.served_since_native = 0
            return Choice(NATIVE, None, False, "native measured on this text")
        live = [v for v in variants if not state.stats(v.arm).banned]
        if not live:
            return Choice(NATIVE, None, False, "no variant left")
        base = own.native_mean() if own is not None else None
        timeout = max(cfg.min_timeout_s, cfg.timeout_factor * math.exp(native.mean if base is None else base))
        served, served_mean = self._serve(state, [v.arm for v in live], own)
        if not preview and can_retry and self._may_explore(native):
            pick = self._thompson(state, live, own)
            if pick is not None and pick[0] != served and pick[1] < served_mean:
                self.explorations += 1
                return Choice(pick[0], timeout, True, "exploring")
        if served == NATIVE:
            return Choice(NATIVE, None, False, "no variant is measured faster with confidence")
        if preview:
            return Choice(served, None, False, "measured faster with confidence")
        if (state.served_since_native + 1) * cfg.recheck_share >= 1.0:
            state.served_since_native = 0
            return Choice(NATIVE, None, False, "native re-measured")
        state.served_since_native += 1
        return Choice(served, timeout if can_retry else None, False, "measured faster with confidence")

    def _noise_var(self, arms: Iterable[ArmStats]) -> float:
        """One execution's log-latency variance: the pooled spread of `arms` (one template's, or its texts'),
        shrunk to the prior."""
        cfg = self.config
        dof, squares = cfg.noise_dof, cfg.noise_dof * cfg.noise_sd**2
        for a in arms:
            dof += max(a.runs - 1, 0)
            squares += a.squared_deviations()
        return squares / dof

    def _measured(self, state: _Template, arm: str, prior_mean: float, prior_sd: float) -> _Posterior:
        """log(arm / native) over the template under a normal prior, updated by its paired runs where it has
        some, else by the difference of its raw means."""
        native, stats, paired = state.stats(NATIVE), state.stats(arm), state.paired.get(arm)
        post = _Posterior(prior_mean, prior_sd**2)
        if paired is not None and paired.runs:
            var = self._noise_var(state.text_arms()) * (1.0 / paired.runs + 1.0 / native.runs)
            return post.update(paired.mean, var)
        if stats.runs:
            var = self._noise_var(state.arms.values()) * (1.0 / stats.runs + 1.0 / native.runs)
            return post.update(stats.mean - native.mean, var)
        return post

    def _here(self, state: _Template, arm: str, template: _Posterior, own: _Text | None) -> _Posterior | None:
        """log(arm / native) on one text: the template's posterior, widened by ``text_sd``, updated by the
        text's own runs of both; None where it has none."""
        base, here = (own.native_mean(), own.arms.get(arm)) if own is not None else (None, None)
        if own is None or base is None or here is None or here.runs == 0:
            return None
        var = self._noise_var(state.text_arms()) * (1.0 / here.runs + 1.0 / own.arms[NATIVE].runs)
        return _Posterior(template.mean, template.var + self.config.text_sd**2).update(here.mean - base, var)

    def _serve(self, state: _Template, arms: Iterable[str], own: _Text | None = None) -> tuple[str, float]:
        """The measured arm with the lowest mean whose template evidence puts it below native with confidence
        and whose runs on this text (`own`), if any, do not put it above; else native. And its posterior mean
        log-ratio (on the text where it has runs; 0 for native)."""
        cfg = self.config
        chosen, best = NATIVE, 0.0
        for arm in arms:
            if state.stats(arm).runs == 0:
                continue
            post = self._measured(state, arm, 0.0, cfg.skeptic_sd)
            if post.upper(cfg.confidence) >= 0.0:
                continue
            here = self._here(state, arm, post, own)
            mean = post.mean if here is None else here.mean
            if mean < best:
                chosen, best = arm, mean
        return chosen, best

    def _may_explore(self, native: ArmStats) -> bool:
        """Within the budget, and (a coin weighted by native's latency over the typical execution's) worth it here."""
        if self.explorations + 1 > self.config.explore_share * self.executions:
            return False
        typical = self._typical_log_s if self._typical_log_s is not None else native.mean
        return self._rng.random() < min(1.0, math.exp(native.mean - typical))

    def _prior(self, v: Variant) -> tuple[float, float]:
        """The mean and width of a variant's prior: the model's prediction and uncertainty, the default width
        without one; with an infinite one (a model that cannot bound its guess), native's mean."""
        cfg = self.config
        if v.predicted is None or (v.uncertainty is not None and not math.isfinite(v.uncertainty)):
            return 0.0, cfg.prior_sd
        return v.predicted, cfg.prior_sd if v.uncertainty is None else max(cfg.min_prior_sd, v.uncertainty)

    def _thompson(self, state: _Template, live: Sequence[Variant], own: _Text | None) -> tuple[str, float] | None:
        """The arm with the lowest draw of its log-ratio to native (prior at the model's prediction; on this text
        where it has runs there), and the draw."""
        best: tuple[str, float] | None = None
        for v in live:
            post = self._measured(state, v.arm, *self._prior(v))
            post = self._here(state, v.arm, post, own) or post
            draw = self._rng.gauss(post.mean, math.sqrt(post.var))
            if best is None or draw < best[1]:
                best = (v.arm, draw)
        return best

    # -- learning -----------------------------------------------------------------

    def record(self, database: str, template: str, arm: str, seconds: float | None, *, text: str | None = None) -> None:
        """One finished execution of `arm` (`seconds` None: it timed out, and the arm is banned) on `text`; a
        variant's run on a text with a measured native is also one paired run (its ratio to that native)."""
        with self._lock:
            state = self._templates.get((database, template))
            if state is None:
                return
            cfg = self.config
            stats = state.stats(arm)
            if seconds is None:
                stats.timeouts += 1
                stats.banned = True
                self.timeouts += 1
            else:
                own = state.text(text, cfg.max_texts, execute=True)
                if own is not None:
                    text_var = cfg.surprise**2 * self._noise_var(state.text_arms())
                    base = own.native_mean()
                    if arm != NATIVE and base is not None:
                        paired = state.paired.setdefault(arm, ArmStats())
                        paired.add(seconds / math.exp(base), cfg.memory, text_var)
                    own.stats(arm).add(seconds, cfg.memory, text_var)
                stats.add(seconds, cfg.memory, cfg.surprise**2 * self._noise_var(state.arms.values()))
                if arm == NATIVE:  # the typical execution: a running mean over the latest thousand or so
                    x = math.log(max(seconds, 1e-6))
                    self._native_seen = min(self._native_seen + 1, 1000)
                    t = self._typical_log_s
                    self._typical_log_s = x if t is None else t + (x - t) / self._native_seen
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
                live = [arm for arm, a in state.arms.items() if arm != NATIVE and not a.banned]
                chosen, _ = self._serve(state, live)
                served = state.arms[chosen]
                out[template] = TemplateReport(math.exp(native.mean), chosen, math.exp(served.mean), runs, banned)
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

    The serving test needs no prediction (it weighs measurements only), so the store's statistics are enough; its
    sceptical prior keeps a single lucky run from counting as a win.
    """
    guard = Guard(config)
    guard.load(rows)
    return guard.report()
