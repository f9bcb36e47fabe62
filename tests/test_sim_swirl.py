"""SWIRL's augmented-state Q-learning on a task whose observation hides which sub-task is under way."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from rlqopt.sim.swirl.swirl import Classifier, Grid, QLearner, QLearningConfig, clone_segments, learn_rewards, rollout

LENGTH = 10


class Corridor(gym.Env[np.ndarray, np.int64]):
    """Start in the middle of a corridor; touch the left end, then the right end, for reward 1.
    The observation is the position only, so no Markov policy on it alone can do both."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(0, LENGTH, shape=(1,))
        self.action_space = gym.spaces.Discrete(2)
        self.x, self.touched = LENGTH // 2, False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.x, self.touched = LENGTH // 2, False
        return np.array([float(self.x)]), {}

    def step(self, action: np.int64) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.x = int(np.clip(self.x + (1 if action else -1), 0, LENGTH))
        self.touched |= self.x == 0
        done = self.touched and self.x == LENGTH
        return np.array([float(self.x)]), float(done), done, False, {}


def demonstration() -> tuple[np.ndarray, np.ndarray, list[int]]:
    left = [np.array([float(x)]) for x in range(LENGTH // 2, 0, -1)]
    right = [np.array([float(x)]) for x in range(0, LENGTH + 1)]  # ending in the final state
    actions = np.array([0] * len(left) + [1] * (len(right) - 1))
    return np.array(left + right), actions, [len(left)]


def _never() -> Classifier:
    raise AssertionError("each segment of the corridor demonstration has a single action: no classifier is fitted")


def test_swirl_solves_a_two_segment_task() -> None:
    states, actions, boundary = demonstration()
    reward = learn_rewards([states], [boundary])
    assert reward.n_segments == 2
    env = Corridor()
    grid = Grid(np.array([0.0]), np.array([float(LENGTH + 1)]), (LENGTH + 1,))
    learner = QLearner(grid, reward.n_segments, 2, QLearningConfig(max_steps=60))
    cloned = clone_segments([states], [actions], [boundary], make_classifier=_never)  # one action per segment
    rng = np.random.default_rng(0)
    for episode in range(100):
        rollout(env, learner, reward, rng, seed=episode, cloned=cloned)
    greedy = rollout(env, learner, reward, rng, seed=0, learn=False)
    assert greedy.env_return == 1.0
    assert greedy.segments_reached == 2
    assert greedy.steps == LENGTH // 2 + LENGTH


def test_sparse_q_learning_on_the_observation_alone_cannot() -> None:
    """The contrast that makes the test above mean something: the same learner, one segment, env reward."""
    env = Corridor()
    grid = Grid(np.array([0.0]), np.array([float(LENGTH + 1)]), (LENGTH + 1,))
    learner = QLearner(grid, 1, 2, QLearningConfig(max_steps=60))
    rng = np.random.default_rng(0)
    for episode in range(100):
        rollout(env, learner, None, rng, seed=episode)
    assert rollout(env, learner, None, rng, seed=0, learn=False).env_return == 0.0
