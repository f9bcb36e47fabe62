"""SWIRL (thesis §3.2): a sequence of quadratic rewards, one per segment, and Q-learning to follow them.

The demonstrations are cut at their segment boundaries (from TSC or given). Segment k's target is the
region where the demonstrations ended it: the mean and (regularised) covariance of their states there,
so the reward -(s - mu_k)^T Sigma_k^-1 (s - mu_k) is short-horizon: it points at the next sub-goal only.
The learner's state is the observation lifted by k, the number of targets reached, because the same
observation can call for different actions before and after a sub-goal; a target is reached when the
Mahalanobis distance falls within `reach`, which pays `bonus` and moves on to the next reward. Exploration
draws from the segment's behavioural-cloning policy, so the first rollouts already follow the demonstrations.

With one segment and the environment's own reward, the same learner is the sparse-reward Q-learning
baseline; only the reward model differs, so the two are compared on equal terms.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class Region:
    center: np.ndarray
    precision: np.ndarray  # inverse of the regularised covariance of the demonstrations' states there
    scale: float  # the mean squared distance of the segment's demonstrated states, so rewards are O(1)

    def distance2(self, state: np.ndarray) -> float:
        d = np.asarray(state, dtype=float) - self.center
        return float(d @ self.precision @ d)


@dataclass(frozen=True)
class SequentialReward:
    """Regions to reach in order; `step(k, s')` is the learner's reward and its next segment index."""

    regions: list[Region]
    reach: float = 4.0  # a target is reached within two standard deviations
    bonus: float = 10.0

    @property
    def n_segments(self) -> int:
        return len(self.regions)

    def step(self, k: int, next_state: np.ndarray) -> tuple[float, int]:
        d2 = self.regions[k].distance2(next_state)
        if d2 <= self.reach:
            return self.bonus, k + 1
        return -d2 / self.regions[k].scale, k


def learn_rewards(
    demos: Sequence[np.ndarray], boundaries: Sequence[Sequence[int]], regularization: float = 0.05
) -> SequentialReward:
    """One region per segment: the demonstrations' states at its end, i.e. at the next boundary, or the
    final state for the last segment (a demonstration's states include the one after its last action)."""
    n_segments = 1 + len(boundaries[0])
    if any(len(b) + 1 != n_segments for b in boundaries):
        raise ValueError("every demonstration must have the same number of segment boundaries")
    spread = np.concatenate(demos).std(axis=0) + 1e-9
    regions = []
    for k in range(n_segments):
        spans = [_span(b, k, len(d) - 1) for d, b in zip(demos, boundaries, strict=True)]
        ends = np.array([d[hi] for d, (_, hi) in zip(demos, spans, strict=True)])
        cov = np.atleast_2d(np.cov(ends.T)) if len(ends) > 1 else np.zeros((ends.shape[1],) * 2)
        precision = np.linalg.inv(cov + np.diag((regularization * spread) ** 2))
        center = ends.mean(axis=0)
        d2 = [float((s - center) @ precision @ (s - center)) for d, (lo, hi) in zip(demos, spans, strict=True)
              for s in d[lo:hi]]  # fmt: skip
        regions.append(Region(center, precision, max(float(np.mean(d2)), 1.0)))
    return SequentialReward(regions)


def _span(boundaries: Sequence[int], k: int, last: int) -> tuple[int, int]:
    """Segment k's steps [lo, hi): from its boundary to the next one (or the demonstration's last state)."""
    cuts = [0, *boundaries, last]
    return cuts[k], cuts[k + 1]


class Classifier(Protocol):
    def fit(self, x: np.ndarray, y: np.ndarray) -> Any: ...
    def predict(self, x: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class _Constant:
    action: int

    def __call__(self, state: np.ndarray) -> int:
        return self.action


@dataclass(frozen=True)
class _Fitted:
    model: Classifier

    def __call__(self, state: np.ndarray) -> int:
        return int(self.model.predict(np.asarray(state, dtype=float)[None])[0])


@dataclass
class ClonedPolicy:
    """Behavioural cloning per segment: one classifier from state to demonstrated action for each."""

    per_segment: list[Callable[[np.ndarray], int]]

    def act(self, k: int, state: np.ndarray) -> int:
        return self.per_segment[min(k, len(self.per_segment) - 1)](state)


def clone_segments(
    demos: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    boundaries: Sequence[Sequence[int]],
    make_classifier: Callable[[], Classifier],
) -> ClonedPolicy:
    n_segments = 1 + len(boundaries[0])
    policies: list[Callable[[np.ndarray], int]] = []
    for k in range(n_segments):
        spans = [_span(b, k, len(a)) for a, b in zip(actions, boundaries, strict=True)]
        x = np.concatenate([d[lo:hi] for d, (lo, hi) in zip(demos, spans, strict=True)])
        y = np.concatenate([a[lo:hi] for a, (lo, hi) in zip(actions, spans, strict=True)])
        if len(np.unique(y)) == 1:  # a classifier needs two classes; one demonstrated action is the policy
            policies.append(_Constant(int(y[0])))
        else:
            model = make_classifier()
            model.fit(x, y)
            policies.append(_Fitted(model))
    return ClonedPolicy(policies)


@dataclass(frozen=True)
class Grid:
    """Uniform bins over a box of observations, for tabular Q-learning on continuous states."""

    low: np.ndarray
    high: np.ndarray
    bins: tuple[int, ...]

    @property
    def size(self) -> int:
        return int(np.prod(self.bins))

    @cached_property
    def _axes(self) -> list[tuple[float, float, int]]:
        return [
            (float(lo), float(n) / float(hi - lo), n) for lo, hi, n in zip(self.low, self.high, self.bins, strict=True)
        ]

    def index(self, state: np.ndarray) -> int:
        """The row-major cell index (as np.ravel_multi_index), in plain Python: it runs twice per step."""
        flat = 0
        for value, (lo, per_unit, n) in zip(state.tolist(), self._axes, strict=True):
            cell = int((value - lo) * per_unit)
            flat = flat * n + (0 if cell < 0 else n - 1 if cell >= n else cell)
        return flat


@dataclass(frozen=True)
class QLearningConfig:
    alpha: float = 0.2
    gamma: float = 0.99
    epsilon: float = 0.2
    clone_share: float = 0.5  # of exploratory actions, the share drawn from behavioural cloning
    max_steps: int = 200


@dataclass
class QLearner:
    """Tabular Q over (grid cell, segments reached, action)."""

    grid: Grid
    n_segments: int
    n_actions: int
    config: QLearningConfig = field(default_factory=QLearningConfig)
    table: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.table = np.zeros((self.grid.size, self.n_segments + 1, self.n_actions))

    def greedy(self, state: np.ndarray, k: int) -> int:
        return self.greedy_in(self.grid.index(state), k)

    def greedy_in(self, cell: int, k: int) -> int:
        return int(np.argmax(self.table[cell, k]))


@dataclass(frozen=True)
class Rollout:
    env_return: float  # the environment's own (sparse, global) reward
    segments_reached: int
    steps: int


def rollout(
    env: gym.Env,
    learner: QLearner,
    reward: SequentialReward | None,
    rng: np.random.Generator,
    seed: int,
    learn: bool = True,
    cloned: ClonedPolicy | None = None,
) -> Rollout:
    """One episode; with `learn`, epsilon-greedy with Q-updates, else greedy. `reward=None` learns from the
    environment's reward with a single segment (the sparse baseline)."""
    cfg = learner.config
    state, _ = env.reset(seed=seed)
    cell = learner.grid.index(state)
    k, env_return, steps = 0, 0.0, 0
    for steps in range(1, cfg.max_steps + 1):  # noqa: B007 (steps is reported)
        if learn and rng.random() < cfg.epsilon:
            explore_cloned = cloned is not None and rng.random() < cfg.clone_share
            action = cloned.act(k, state) if explore_cloned and cloned else int(rng.integers(learner.n_actions))
        else:
            action = learner.greedy_in(cell, k)
        next_state, env_reward, terminated, truncated, _ = env.step(action)
        env_return += float(env_reward)
        if reward is None:
            r, k_next = float(env_reward), 0
            finished = terminated
        else:
            r, k_next = reward.step(k, next_state)
            finished = terminated or k_next == reward.n_segments
        next_cell = learner.grid.index(next_state)
        if learn:
            target = r if finished else r + cfg.gamma * learner.table[next_cell, k_next].max()
            learner.table[cell, k, action] += cfg.alpha * (target - learner.table[cell, k, action])
        state, cell, k = next_state, next_cell, k_next
        if finished or truncated:
            break
    return Rollout(env_return, k, steps)
