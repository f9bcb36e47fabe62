"""Parallel parking (thesis §3.3): a kinematic bicycle reversing into a slot between two parked cars.

The state is the rear axle's (x, y) and the heading; the six actions are forward or reverse at a fixed
speed, each with the wheel turned left, straight or right. The slot is centred at the origin between
obstacles at x < -4.5 and x > 4.5 (|y| < 1); the car starts in the lane at y = 2.5 beside the slot.
Touching an obstacle (the car's centre inside one grown by the car's half-width) ends the episode;
reaching the slot straight (|x| < 1, |y| < 0.4, |heading| < 0.2) pays 1 and ends it; 200 steps at most.
``coupling`` adds the transfer perturbation of Fig. 3.28: speed leaks into the steering angle.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from rlqopt.sim.swirl.demonstrations import Demonstration, record

WHEELBASE, SPEED, STEER, DT = 2.5, 1.0, 0.5, 0.5
OBSTACLES = ((-10.0, -4.5), (4.5, 10.0))  # x ranges, both with |y| < 1
HALF_WIDTH = 0.8
LANE_Y = 2.5
TURN = 0.7
ACTIONS = [(v, s) for v in (SPEED, -SPEED) for s in (STEER, 0.0, -STEER)]  # (speed, steering angle)


def parked(state: np.ndarray) -> bool:
    x, y, heading = state
    return abs(x) < 1.0 and abs(y) < 0.4 and abs(heading) < 0.2


def collided(state: np.ndarray) -> bool:
    x, y, _ = state
    return any(lo - HALF_WIDTH < x < hi + HALF_WIDTH for lo, hi in OBSTACLES) and abs(y) < 1.0 + HALF_WIDTH


def drive(state: np.ndarray, action: int, coupling: float = 0.0) -> np.ndarray:
    speed, steer = ACTIONS[action]
    steer = float(np.clip(steer + coupling * speed, -0.6, 0.6))
    x, y, heading = state
    x += speed * np.cos(heading) * DT
    y += speed * np.sin(heading) * DT
    heading += speed / WHEELBASE * np.tan(steer) * DT
    return np.array([x, y, heading])


class ParkingEnv(gym.Env[np.ndarray, np.int64]):
    def __init__(self, horizon: int = 200, coupling: float = 0.0, start_noise: float = 0.3) -> None:
        self.horizon, self.coupling, self.start_noise = horizon, coupling, start_noise
        self.observation_space = gym.spaces.Box(
            np.array([-12.0, -3.0, -np.pi], np.float32), np.array([12.0, 5.0, np.pi], np.float32)
        )
        self.action_space = gym.spaces.Discrete(len(ACTIONS))
        self.state = np.zeros(3)
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        x0 = -2.0 + self.np_random.uniform(-self.start_noise, self.start_noise) * 3
        y0 = LANE_Y + self.np_random.uniform(-self.start_noise, self.start_noise)
        self.state = np.array([x0, y0, 0.0])
        self.steps = 0
        return self.state.copy(), {}

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.state = drive(self.state, int(action), self.coupling)
        self.steps += 1
        success = parked(self.state)
        terminated = success or collided(self.state)
        return self.state.copy(), float(success), terminated, self.steps >= self.horizon, {"parked": success}


def expert_action(state: np.ndarray, phase: int) -> tuple[int, int]:
    """A scripted demonstrator in three phases: pull forward past the slot, reverse turning into it,
    reverse counter-turning to straighten. Returns (action, phase after it)."""
    x, _, heading = state
    if phase == 0:
        return (1, 0) if x < 5.0 else expert_action(state, 1)
    if phase == 1:
        return (5, 1) if heading < TURN else expert_action(state, 2)
    return (3, 2) if heading > 0.0 else (1, 2)


def demonstrate(n: int, seed: int = 0, coupling: float = 0.0) -> list[Demonstration]:
    """`n` expert demonstrations; their phases are the known sub-task boundaries TSC is scored against."""
    return record(ParkingEnv(coupling=coupling), n, seed, expert_action)
