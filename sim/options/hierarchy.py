"""Running discovered options in an environment: an option is a temporally extended action.

`OptionsWrapper` turns a Gymnasium env with discrete actions into one whose actions are the atomic
actions followed by every option of every level. Stepping an option runs it until it terminates (or the
episode ends, or `max_duration` steps pass) and returns the discounted reward it collected, with its
duration in ``info["duration"]``, which an SMDP learner needs for the gamma^duration of its target (and
the plain sum in ``info["undiscounted"]``, which is what a learning curve reports).
A level-0 option samples atomic actions from its control policy; a level-l option samples level l-1
options, and its termination is checked each time the option below it ends (the call-and-return model).
The policies are evaluated in numpy: per step that is much cheaper than a torch forward pass.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from rlqopt.sim.options.ddo import Hierarchy, OptionLevel, OptionMLPs


@dataclass(frozen=True)
class _MLPs:
    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray

    @classmethod
    def of(cls, m: OptionMLPs) -> _MLPs:
        return cls(*(p.detach().numpy().astype(np.float64) for p in (m.w1, m.b1, m.w2, m.b2)))

    def __call__(self, x: np.ndarray, h: int) -> np.ndarray:
        return np.tanh(x @ self.w1[h] + self.b1[h]) @ self.w2[h] + self.b2[h]


@dataclass(frozen=True)
class _Level:
    control: _MLPs
    termination: _MLPs

    @classmethod
    def of(cls, level: OptionLevel) -> _Level:
        return cls(_MLPs.of(level.control), _MLPs.of(level.termination))


class OptionsWrapper(gym.Wrapper[Any, np.int64, Any, np.int64]):
    def __init__(
        self,
        env: gym.Env[Any, Any],
        hierarchy: Hierarchy,
        features: Callable[[Any], np.ndarray],
        gamma: float,
        max_duration: int = 100,
        seed: int = 0,
    ) -> None:
        super().__init__(env)
        base = env.action_space
        if not isinstance(base, gym.spaces.Discrete):
            raise TypeError(f"options need a discrete action set, got {base}")
        self.n_atomic = int(base.n)
        self.levels = [_Level.of(level) for level in hierarchy.levels]
        self.k = [level.n_options for level in hierarchy.levels]
        self.action_space = gym.spaces.Discrete(self.n_atomic + sum(self.k))
        self.features, self.gamma, self.max_duration = features, gamma, max_duration
        self.rng = np.random.default_rng(seed)

    def _locate(self, action: int) -> tuple[int, int]:
        """(level, option) of an option action; level -1 for an atomic one."""
        index = action - self.n_atomic
        if index < 0:
            return -1, action
        for level, k in enumerate(self.k):
            if index < k:
                return level, index
            index -= k
        raise ValueError(f"action {action} is outside {self.action_space}")

    def _sample(self, logits: np.ndarray) -> int:
        p = np.exp(logits - logits.max())
        return int(self.rng.choice(len(p), p=p / p.sum()))

    def step(self, action: np.int64 | int) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        self._ret, self._undiscounted, self._steps, self._end = 0.0, 0.0, 0, (False, False)
        level, index = self._locate(int(action))
        self._run(level, index)
        terminated, truncated = self._end
        info = {"duration": self._steps, "undiscounted": self._undiscounted}
        return self._obs, self._ret, terminated, truncated, info

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._obs, info = self.env.reset(**kwargs)
        return self._obs, info

    def _over(self) -> bool:
        return any(self._end) or self._steps >= self.max_duration

    def _run(self, level: int, index: int) -> None:
        if level < 0:
            self._obs, r, terminated, truncated, _ = self.env.step(np.int64(index))
            self._ret += self.gamma**self._steps * float(r)
            self._undiscounted += float(r)
            self._steps += 1
            self._end = (terminated, truncated)
            return
        spec = self.levels[level]
        while not self._over():
            x = self.features(self._obs).astype(np.float64)
            self._run(level - 1, self._sample(spec.control(x, index)))
            if self._over():
                return
            end_logit = float(spec.termination(self.features(self._obs).astype(np.float64), index)[0])
            if self.rng.random() < 1.0 / (1.0 + np.exp(-end_logit)):
                return
