"""DQN over atomic actions augmented by options, with SMDP targets (thesis §2.6).

An option that ran for tau steps and collected the discounted reward R has the target
    y = R + gamma^tau * max_a' Q_target(s', a')
so the core's one-step target (r + gamma * ...) is reused with r = 0 and scaled by gamma^(tau - 1).
The rl/ core stores no per-transition discount, so the durations are kept here beside its replay buffer,
in the same ring positions. Atomic actions are the tau = 1 case, so "A" (atomic only) is this same
loop on the unwrapped env. Four Rooms episodes only end by truncation, so every target bootstraps.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rlqopt.rl import (
    DQN,
    DQNConfig,
    LinearSchedule,
    MLPConfig,
    QNetworkSpec,
    QPolicy,
    ReplayBatch,
    ReplayBuffer,
    one_hot_actions,
)


class SMDPDQN(DQN):
    """DQN whose next-state value is discounted by gamma^tau, tau given per sampled transition."""

    _extra_discount: torch.Tensor | None = None

    def update_smdp(self, batch: ReplayBatch, durations: np.ndarray) -> float:
        self._extra_discount = torch.as_tensor(self.config.gamma ** (durations - 1.0), dtype=torch.float32)
        try:
            return self.update(batch)
        finally:
            self._extra_discount = None

    @torch.no_grad()
    def td_targets(self, batch: ReplayBatch) -> torch.Tensor:
        if self._extra_discount is None:
            return super().td_targets(batch)
        bootstrap = super().td_targets(batch._replace(rewards=torch.zeros_like(batch.rewards)))
        return batch.rewards + self._extra_discount * bootstrap


@dataclass(frozen=True)
class Trained:
    returns: list[float]  # each episode's undiscounted reward
    policy: QPolicy
    snapshot: QPolicy | None = None  # a copy of the policy after `snapshot_at` episodes, when asked for


@dataclass(frozen=True)
class OptionsDQNConfig:
    episodes: int = 1000
    epsilon: float = 0.2  # after the first `explore_episodes`, over which it falls linearly from 1
    explore_episodes: int = 0
    gamma: float = 0.9
    hidden: tuple[int, ...] = (64,)
    learning_rate: float = 1e-3
    batch_size: int = 128
    buffer_size: int = 50_000
    learning_starts: int = 500  # decisions before the first update
    train_freq: int = 8  # decisions between updates
    # updates between target syncs: the reward travels about one step back per sync, and 250 (a sync per
    # 2000 decisions, 40 episodes of 50 steps) left the far cells of Four Rooms at zero for hundreds of episodes
    target_update_interval: int = 50


def learn(
    env: gym.Env[Any, Any],
    features: Callable[[Any], np.ndarray],
    config: OptionsDQNConfig,
    seed: int = 0,
    on_episode: Callable[[int, float], None] | None = None,
    snapshot_at: int | None = None,
) -> Trained:
    """Epsilon-greedy SMDP DQN for `config.episodes` episodes.

    `env` is the plain env (A) or an `OptionsWrapper` around it; its info["duration"], when given, is tau.
    """
    if not isinstance(env.action_space, gym.spaces.Discrete):
        raise TypeError(f"DQN with options needs a discrete action set, got {env.action_space}")
    n_actions = int(env.action_space.n)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    state_dim = len(features(obs))
    policy = QPolicy(QNetworkSpec(state_dim, n_actions, MLPConfig(config.hidden)), "max", seed=seed)
    dqn = SMDPDQN(
        policy,
        DQNConfig(
            gamma=config.gamma,
            learning_rate=config.learning_rate,
            batch_size=config.batch_size,
            target_update_interval=config.target_update_interval,
        ),
    )
    buffer = ReplayBuffer(config.buffer_size, state_dim + n_actions)
    durations = np.ones(config.buffer_size)
    candidates = one_hot_actions(n_actions)
    decisions, returns, snapshot = 0, [], None
    exploration = LinearSchedule(1.0, config.epsilon, max(config.explore_episodes, 1))
    for episode in range(config.episodes):
        epsilon = exploration(episode) if config.explore_episodes else config.epsilon
        if episode == snapshot_at:
            snapshot = copy.deepcopy(policy)
        if episode:
            obs, _ = env.reset(seed=seed * 100_003 + episode)
        state = torch.from_numpy(features(obs))
        total, done = 0.0, False
        while not done:
            action = policy.act(state, candidates, epsilon, rng)
            obs, reward, terminated, truncated, info = env.step(action)
            tau = int(info.get("duration", 1))
            total += float(info.get("undiscounted", reward))
            next_state = torch.from_numpy(features(obs))
            next_pairs = torch.cat([next_state.expand(n_actions, -1), candidates], 1).numpy()
            durations[decisions % config.buffer_size] = tau
            buffer.add(torch.cat([state, candidates[action]]).numpy(), float(reward), terminated, next_pairs)
            decisions += 1
            if decisions > config.learning_starts and decisions % config.train_freq == 0:
                idx = rng.integers(0, len(buffer), size=config.batch_size)
                dqn.update_smdp(buffer.gather(idx), durations[idx])
            state, done = next_state, terminated or truncated
        returns.append(total)
        if on_episode is not None:
            on_episode(episode, total)
    return Trained(returns, policy, snapshot)


def greedy_demonstrations(
    env: gym.Env[Any, Any], policy: QPolicy, features: Callable[[Any], np.ndarray], n: int, length: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The exploration setting's data: `n` greedy trajectories of `length` steps of a trained atomic agent,
    as observations [n, length, ...] and actions [n, length]."""
    if not isinstance(env.action_space, gym.spaces.Discrete):
        raise TypeError(f"greedy trajectories need a discrete action set, got {env.action_space}")
    candidates = one_hot_actions(int(env.action_space.n))
    observations, actions = [], []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        traj_obs, traj_act = [], []
        for _ in range(length):
            action = policy.greedy(torch.from_numpy(features(obs)), candidates)
            traj_obs.append(obs)
            traj_act.append(action)
            obs, *_ = env.step(action)
        observations.append(traj_obs)
        actions.append(traj_act)
    return np.array(observations), np.array(actions)
