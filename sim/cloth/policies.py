"""The tensioning baselines, and one episode of any policy: no tension, fixed, centroid, analytic.

A policy sees the environment itself, not only the observation: the baselines are hand-written controllers
that read the tool's position and the pinch offsets, as the thesis' did. The learned ones (`learning.py`)
use the observation alone.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from rlqopt.sim.cloth.analytic import follow, plan
from rlqopt.sim.cloth.env import MOVES, ClothConfig, ClothEnv, encode_action
from rlqopt.sim.cloth.geometry import contains


class Policy(Protocol):
    def reset(self, env: ClothEnv) -> None: ...

    def act(self, env: ClothEnv, observation: np.ndarray) -> int: ...


def toward(targets: np.ndarray, offsets: np.ndarray) -> int:
    """The product action moving each pinch one step nearer its target offset (the larger gap first)."""
    moves = []
    for target, offset in zip(targets, offsets, strict=True):
        gap = target - offset
        moves.append(0 if np.max(np.abs(gap)) < 0.5 else int(np.argmin(np.linalg.norm(gap[None] - MOVES, axis=1))))
    return encode_action(moves)


class Hold:
    """Grasp and never move; with ``arms=0`` it is the no-tension baseline."""

    def reset(self, env: ClothEnv) -> None:
        pass

    def act(self, env: ClothEnv, observation: np.ndarray) -> int:
        return 0


@dataclass
class Fixed:
    """Pull each pinch to a fixed offset, then hold it there for the rest of the cut."""

    targets: np.ndarray  # [arms, 2] mm

    def reset(self, env: ClothEnv) -> None:
        pass

    def act(self, env: ClothEnv, observation: np.ndarray) -> int:
        return toward(self.targets, env.offsets)


@dataclass
class Centroid:
    """Pull the pinch away from the tool, toward the contour's centroid, with integral gain ``gain``.

    Our reading of the thesis' centroid-proportional rule, whose exact law it does not print: each step the
    target offset grows by gain x (centroid - tool) (mm), and the arm takes the move nearest its target.
    """

    gain: float = 0.01
    target: np.ndarray | None = None

    def reset(self, env: ClothEnv) -> None:
        self.target = np.zeros((env.config.arms, 2))

    def act(self, env: ClothEnv, observation: np.ndarray) -> int:
        assert self.target is not None
        centroid = env.desired.mean(axis=0) if env.shape.closed else env.rest[list(env.pinches)].mean(axis=0)
        self.target = np.clip(
            self.target + self.gain * (centroid - env.tool()), -env.config.pinch_limit, env.config.pinch_limit
        )
        return toward(self.target, env.offsets)


@dataclass
class Analytic:
    """Follow the convex program's plan, computed once per episode from the time-0 sheet (open loop)."""

    q: float = 1.0
    offsets: np.ndarray | None = None

    def reset(self, env: ClothEnv) -> None:
        self.offsets = plan(env, q=self.q).offsets

    def act(self, env: ClothEnv, observation: np.ndarray) -> int:
        assert self.offsets is not None
        return follow(self.offsets, env.offsets, env.t)


@dataclass(frozen=True)
class Episode:
    error: float
    episode_return: float
    seconds: float
    rest: np.ndarray  # the sheet at time 0
    final: np.ndarray  # the sheet at the end
    alive: np.ndarray  # springs left uncut
    achieved: np.ndarray  # the achieved cut's region, material frame
    offsets: np.ndarray  # [steps + 1, arms, 2] the pinch offsets taken


def run_episode(env: ClothEnv, policy: Policy, seed: int | None) -> Episode:
    start = time.perf_counter()
    observation, _ = env.reset(seed=seed)
    policy.reset(env)
    total, done, info = 0.0, False, dict[str, Any]()
    offsets = [env.offsets.copy()]
    while not done:
        observation, reward, terminated, truncated, info = env.step(policy.act(env, observation))
        total += reward
        offsets.append(env.offsets.copy())
        done = terminated or truncated
    return Episode(
        error=float(info["error"]), episode_return=total, seconds=time.perf_counter() - start,
        rest=env.rest.copy(), final=env.sheet.x.copy(), alive=env.sheet.alive.copy(), achieved=env.achieved(),
        offsets=np.array(offsets),
    )  # fmt: skip


@dataclass(frozen=True)
class FixedChoice:
    config: ClothConfig  # with the chosen pinches
    policy: Fixed
    tuning_error: float


def search_fixed(config: ClothConfig, candidates: int, seed: int, tuning_seed: int) -> FixedChoice:
    """Random search over pinch points (inside the piece) and fixed offsets, scored on one tuning sheet."""
    rng = np.random.default_rng(seed)
    probe = ClothEnv(config)
    inside = contains(probe.desired, probe.rest)
    if not probe.shape.closed and inside.mean() > 0.5:
        inside = ~inside
    inside[probe.sheet.corner_nodes()] = False
    pool = np.flatnonzero(inside)
    best: FixedChoice | None = None
    for n in range(candidates):
        # the first candidate is the default grasp held still; the rest pull up to a quarter of the limit
        pinches = probe.pinches if n == 0 else tuple(int(v) for v in rng.choice(pool, config.arms, replace=False))
        reach = 0.0 if n == 0 else config.pinch_limit / 4
        targets = np.round(rng.uniform(-reach, reach, (config.arms, 2)))
        trial = replace(config, pinches=tuple(pinches))
        policy = Fixed(targets)
        error = run_episode(ClothEnv(trial), policy, tuning_seed).error
        if best is None or error < best.tuning_error:
            best = FixedChoice(trial, policy, error)
    assert best is not None
    return best
