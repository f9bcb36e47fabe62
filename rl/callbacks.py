"""Hooks into `DQN.learn`: a progress bar, a CSV log of episodes, periodic greedy evaluation.

As Stable-Baselines3's callbacks, but typed: ``on_start`` gets the algorithm (its ``policy``
is what an evaluation runs), ``on_episode`` an `EpisodeStats` for every finished episode,
``on_step`` every transition; returning False from ``on_step`` stops training.
"""

from __future__ import annotations

import copy
import csv
import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import gymnasium as gym
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from rlqopt.rl.env import EpisodeStats, Transition, evaluate

if TYPE_CHECKING:
    from rlqopt.rl.dqn import DQN


class Callback:
    """Override what you need; every hook does nothing by default."""

    def on_start(self, algo: DQN, total_steps: int) -> None:
        """Before the first step of a `learn` call."""

    def on_step(self, step: int, transition: Transition, epsilon: float) -> bool:
        """After env step ``step`` (1-based, all `learn` calls together) was stored and trained on, before
        `on_episode` if it ended one; ``epsilon`` is the rate it was chosen with."""
        return True

    def on_episode(self, stats: EpisodeStats) -> None:
        """When an episode terminates or is truncated."""

    def on_end(self) -> None:
        """After the last step (or an early stop)."""


class CallbackList(Callback):
    def __init__(self, callbacks: Sequence[Callback]) -> None:
        self.callbacks = list(callbacks)

    def on_start(self, algo: DQN, total_steps: int) -> None:
        for c in self.callbacks:
            c.on_start(algo, total_steps)

    def on_step(self, step: int, transition: Transition, epsilon: float) -> bool:
        return all([c.on_step(step, transition, epsilon) for c in self.callbacks])  # every one runs

    def on_episode(self, stats: EpisodeStats) -> None:
        for c in self.callbacks:
            c.on_episode(stats)

    def on_end(self) -> None:
        for c in self.callbacks:
            c.on_end()


class ProgressBar(Callback):
    """A rich progress bar over the env steps, showing the mean return of the last ``window`` episodes."""

    def __init__(self, window: int = 20, console: Console | None = None) -> None:
        self.returns: deque[float] = deque(maxlen=window)
        self.console = console
        self._progress: Progress | None = None
        self._task = TaskID(0)

    def on_start(self, algo: DQN, total_steps: int) -> None:
        self._progress = Progress(
            TextColumn("[bold]dqn[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
            TextColumn("{task.fields[status]}"), console=self.console,
        )  # fmt: skip
        self._task = self._progress.add_task("learn", total=total_steps, status="")
        self._progress.start()

    def on_step(self, step: int, transition: Transition, epsilon: float) -> bool:
        if self._progress is not None:
            mean = sum(self.returns) / len(self.returns) if self.returns else math.nan
            self._progress.update(self._task, advance=1, status=f"return {mean:.3g}  eps {epsilon:.2f}")
        return True

    def on_episode(self, stats: EpisodeStats) -> None:
        self.returns.append(stats.episode_return)

    def on_end(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


class CSVLogger(Callback):
    """One row per finished episode (the fields of `EpisodeStats`) in ``path``, flushed as it goes."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[str] | None = None
        self._writer: csv.DictWriter[str] | None = None

    def on_start(self, algo: DQN, total_steps: int) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        self._file = self.path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, [f.name for f in fields(EpisodeStats)])
        if fresh:
            self._writer.writeheader()

    def on_episode(self, stats: EpisodeStats) -> None:
        if self._writer is not None and self._file is not None:
            self._writer.writerow(asdict(stats))
            self._file.flush()

    def on_end(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file, self._writer = None, None


@dataclass(frozen=True)
class Evaluation:
    step: int  # env steps of training when it ran
    mean_return: float
    returns: tuple[float, ...]
    lengths: tuple[int, ...]
    seconds: float  # wall time since this learn() call started, evaluations excluded


class EvalCallback(Callback):
    """Every ``every`` env steps, ``episodes`` greedy episodes on ``env`` (its own env: training's is mid-episode).

    Each evaluation reseeds ``env`` with ``seed``, so successive ones see the same episodes and
    differ only by the policy. With ``stop_at``, training stops once the mean return reaches it.
    With ``initial``, the policy is also evaluated before the first step (where a learning curve
    starts; for a pre-trained policy, what pre-training alone reached). ``seconds`` leaves the
    evaluations' own time out, so it is the training time a learning curve is plotted against.
    With ``keep_best``, the online network's weights at the best evaluation so far are kept in
    ``best_weights`` (Stable-Baselines3's best model): model selection on the evaluation env, which
    must then be held out from whatever the policy is finally measured on. With ``min_improvement``, a
    later evaluation replaces the best only if its mean return is higher by more than that fraction of the
    best's magnitude: a guard against keeping a policy that won the held-out episodes by their noise
    (with ``initial``, the starting policy, e.g. a pre-trained one, stays unless clearly beaten).
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        every: int,
        episodes: int = 5,
        seed: int = 0,
        stop_at: float | None = None,
        initial: bool = False,
        keep_best: bool = False,
        min_improvement: float = 0.0,
    ) -> None:
        if every < 1 or episodes < 1:
            raise ValueError(f"EvalCallback needs every >= 1 and episodes >= 1, got {every}, {episodes}")
        if min_improvement < 0:
            raise ValueError(f"EvalCallback.min_improvement must be >= 0, got {min_improvement}")
        self.min_improvement = min_improvement
        self.env, self.every, self.episodes, self.seed, self.stop_at = env, every, episodes, seed, stop_at
        self.initial, self.keep_best = initial, keep_best
        self.history: list[Evaluation] = []
        self.best: Evaluation | None = None
        self.best_weights: dict[str, Any] | None = None
        self._algo: DQN | None = None
        self._start, self._evaluating = 0.0, 0.0

    def on_start(self, algo: DQN, total_steps: int) -> None:
        self._algo = algo
        self._start, self._evaluating = time.perf_counter(), 0.0
        if self.initial:
            self._evaluate(algo.num_steps)

    def on_step(self, step: int, transition: Transition, epsilon: float) -> bool:
        if self._algo is None or step % self.every:
            return True
        self._evaluate(step)
        return self.stop_at is None or self.history[-1].mean_return < self.stop_at

    def _evaluate(self, step: int) -> None:
        assert self._algo is not None
        began = time.perf_counter()
        done = evaluate(self.env, self._algo.policy, self.episodes, self.seed)
        returns, lengths = tuple(s.episode_return for s in done), tuple(s.length for s in done)
        seconds = began - self._start - self._evaluating
        self.history.append(Evaluation(step, sum(returns) / len(returns), returns, lengths, seconds))
        best = self.best
        if best is None or self.history[-1].mean_return > best.mean_return + self.min_improvement * abs(
            best.mean_return
        ):
            self.best = self.history[-1]
            if self.keep_best:
                self.best_weights = copy.deepcopy(self._algo.policy.q_net.state_dict())
        self._evaluating += time.perf_counter() - began
