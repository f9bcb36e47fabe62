"""The §3.3 experiments as pure functions: SWIRL, sparse Q-learning and behavioural cloning on one task.

SWIRL's pipeline per trial: TSC segments the demonstrations; demonstrations that lack one of the kept
transitions are left out of the reward (a sequence of rewards needs the same segments in each); one
quadratic reward and one cloned policy per segment; Q-learning over the lifted state. Every
`eval_every` rollouts the greedy policy is scored on `eval_episodes` fresh starts by the environment's
own sparse reward (the success rate), which is what every method is compared on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from sklearn.svm import SVC, LinearSVC

from rlqopt.sim.swirl.acrobot import AcrobotEnv
from rlqopt.sim.swirl.acrobot import demonstrate as acrobot_demos
from rlqopt.sim.swirl.demonstrations import Demonstration
from rlqopt.sim.swirl.parking import ParkingEnv
from rlqopt.sim.swirl.parking import demonstrate as parking_demos
from rlqopt.sim.swirl.swirl import (
    Classifier,
    ClonedPolicy,
    Grid,
    QLearner,
    QLearningConfig,
    SequentialReward,
    clone_segments,
    learn_rewards,
    rollout,
)
from rlqopt.sim.swirl.tsc import TSCConfig, transition_state_clustering


@dataclass(frozen=True)
class Task:
    name: str
    make_env: Callable[[], gym.Env[np.ndarray, np.int64]]
    demonstrate: Callable[[int, int], list[Demonstration]]  # (n, seed)
    grid: Grid
    n_actions: int
    classifier: Callable[[], Classifier]  # behavioural cloning's model
    max_steps: int


PARKING = Task(
    "parking", ParkingEnv, lambda n, seed: parking_demos(n, seed),
    Grid(np.array([-8.0, -2.0, -1.0]), np.array([8.0, 4.0, 1.5]), (32, 24, 10)), 6,
    lambda: LinearSVC(C=10.0, max_iter=20_000), 200,
)  # fmt: skip
ACROBOT = Task(
    "acrobot", AcrobotEnv, lambda n, seed: acrobot_demos(n, seed),
    Grid(np.array([-np.pi, -np.pi, -4 * np.pi, -9 * np.pi]), np.array([np.pi, np.pi, 4 * np.pi, 9 * np.pi]),
         (10, 10, 8, 8)), 3,
    lambda: SVC(kernel="rbf", C=10.0, gamma="scale"), 1000,
)  # fmt: skip
TASKS = {task.name: task for task in (PARKING, ACROBOT)}


@dataclass(frozen=True)
class Score:
    success: float  # the share of starts that reached the goal
    steps: float  # mean episode length, max_steps for a failure: acrobot's Gymnasium return is minus this


@dataclass(frozen=True)
class Curve:
    rollouts: list[int]
    success: list[float]
    steps: list[float]


def evaluate(task: Task, act: Callable[[np.ndarray, int], int], episodes: int, seed: int,
             reward: SequentialReward | None = None) -> Score:  # fmt: skip
    """A policy act(state, segment) from `episodes` fresh starts."""
    env = task.make_env()
    wins, lengths = 0.0, []
    for i in range(episodes):
        state, _ = env.reset(seed=seed + i)
        k, won, steps = 0, False, task.max_steps
        for step in range(1, task.max_steps + 1):
            state, r, terminated, truncated, _ = env.step(np.int64(act(state, k)))
            if reward is not None and k < reward.n_segments:
                k = reward.step(k, state)[1]
            if terminated or truncated:
                won = float(r) > 0
                steps = step if won else task.max_steps
                break
        wins += float(won)
        lengths.append(steps)
    return Score(wins / episodes, float(np.mean(lengths)))


def swirl_model(task: Task, demos: list[Demonstration], tsc: TSCConfig) -> tuple[SequentialReward, ClonedPolicy]:
    found = transition_state_clustering([d.states for d in demos], tsc)
    n_cuts = len(found.clusters)
    full = [(d, b) for d, b in zip(demos, found.boundaries, strict=True) if len(b) == n_cuts]
    kept = [d for d, _ in full] or demos
    cuts = [b for _, b in full] or [[] for _ in demos]
    reward = learn_rewards([d.states for d in kept], cuts)
    cloned = clone_segments([d.states for d in kept], [d.actions for d in kept], cuts, task.classifier)
    return reward, cloned


def q_curve(task: Task, reward: SequentialReward | None, cloned: ClonedPolicy | None, rollouts: int,
            eval_every: int, eval_episodes: int, seed: int) -> Curve:  # fmt: skip
    """Q-learning for `rollouts` episodes, scored greedily every `eval_every`."""
    env = task.make_env()
    segments = 1 if reward is None else reward.n_segments
    learner = QLearner(task.grid, segments, task.n_actions, QLearningConfig(max_steps=task.max_steps))
    rng = np.random.default_rng(seed)
    xs, scores = [], []
    for episode in range(1, rollouts + 1):
        rollout(env, learner, reward, rng, seed=seed * 1_000_003 + episode, cloned=cloned)
        if episode % eval_every == 0:
            xs.append(episode)
            scores.append(evaluate(task, learner.greedy, eval_episodes, 10_000 + seed * 997, reward))
    return Curve(xs, [s.success for s in scores], [s.steps for s in scores])


def bc_score(task: Task, demos: list[Demonstration], eval_episodes: int, seed: int) -> Score:
    """Behavioural cloning of all the demonstrations with the task's SVM, one policy for the whole task."""
    policy = clone_segments([d.states for d in demos], [d.actions for d in demos], [[] for _ in demos], task.classifier)
    return evaluate(task, lambda s, _k: policy.act(0, s), eval_episodes, 10_000 + seed * 997)
