"""Acrobot (thesis §3.3) on Gymnasium's `Acrobot-v1`, with torque noise and a 1000-step budget.

Gymnasium's acrobot has 3 actions, torques of -1, 0 and +1 on the second joint; the thesis' version has 4
actions, so the action sets differ and so do the numbers. The observation here is the physical state
(theta1, theta2, dtheta1, dtheta2) rather than Gymnasium's cosines and sines: it is what a tabular
grid and TSC's kinematic features read. The sparse global reward is 1 when the tip swings above the bar.
``second_link`` lengthens the second link for the transfer test of Fig. 3.31 (its centre of mass and
moment of inertia scale with it; Gymnasium's dynamics read those, not the drawn length).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from rlqopt.sim.swirl.demonstrations import Demonstration, record

TORQUE_NOISE = 0.2


class AcrobotEnv(gym.Env[np.ndarray, np.int64]):
    def __init__(self, horizon: int = 1000, torque_noise: float = TORQUE_NOISE, second_link: float = 1.0) -> None:
        self.inner = gym.make("Acrobot-v1", max_episode_steps=horizon)
        physics = self.inner.unwrapped
        physics.torque_noise_max = torque_noise  # type: ignore[attr-defined]
        physics.LINK_LENGTH_2 = second_link  # type: ignore[attr-defined]
        physics.LINK_COM_POS_2 = 0.5 * second_link  # type: ignore[attr-defined]
        physics.LINK_MOI = second_link**2  # type: ignore[attr-defined]
        high = np.array([np.pi, np.pi, 4 * np.pi, 9 * np.pi], dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high)
        self.action_space = gym.spaces.Discrete(3)

    def _state(self) -> np.ndarray:
        physics: Any = self.inner.unwrapped
        return np.array(physics.state, dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.inner.reset(seed=seed)
        return self._state(), {}

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, float, bool, bool, dict]:
        _, _, terminated, truncated, _ = self.inner.step(int(action))
        return self._state(), float(terminated), bool(terminated), bool(truncated), {}


def expert_action(state: np.ndarray) -> int:
    """Energy pumping: torque with the second joint's velocity. It swings up in about 100 steps."""
    return 2 if state[3] > 0 else 0


def demonstrate(n: int, seed: int = 0, second_link: float = 1.0) -> list[Demonstration]:
    """`n` demonstrations; the phase is 0 until the tip first rises above the first joint, then 1."""

    def act(state: np.ndarray, phase: int) -> tuple[int, int]:
        return expert_action(state), phase

    def reached(state: np.ndarray, phase: int) -> int:
        return max(phase, int(-np.cos(state[0]) - np.cos(state[0] + state[1]) > 0.0))

    return record(AcrobotEnv(second_link=second_link), n, seed, act, reached)
