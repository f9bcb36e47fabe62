"""Expert demonstrations with the expert's own phase per step: what TSC is scored against and SWIRL learns from.

One recorder for every task, so the tasks differ only in their expert: how it acts (and may move to its
next phase) from the state it sees, and how the state it reaches may move it on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class Demonstration:
    """States [T + 1, D] (the last one after the last action), actions [T], the demonstrator's phase [T]."""

    states: np.ndarray
    actions: np.ndarray
    phases: np.ndarray


def _same_phase(state: np.ndarray, phase: int) -> int:
    return phase


def record(
    env: gym.Env,
    n: int,
    seed: int,
    act: Callable[[np.ndarray, int], tuple[int, int]],
    reached: Callable[[np.ndarray, int], int] = _same_phase,
) -> list[Demonstration]:
    """`n` episodes from seeds seed, seed + 1, ...: `act(state, phase) -> (action, phase)` before each step,
    `reached(next_state, phase) -> phase` after it; each step is recorded with the phase it ends in."""
    out = []
    for i in range(n):
        state, _ = env.reset(seed=seed + i)
        states, actions, phases, phase = [state], [], [], 0
        while True:
            action, phase = act(state, phase)
            state, _, terminated, truncated, _ = env.step(action)
            phase = reached(state, phase)
            states.append(state)
            actions.append(action)
            phases.append(phase)
            if terminated or truncated:
                break
        out.append(Demonstration(np.array(states), np.array(actions), np.array(phases)))
    return out
