"""Deep Q-learning over variable candidate sets: TD targets, the update step, and the online loop `learn`.

Algorithm (Mnih et al. 2015, with van Hasselt et al.'s double-DQN target):
    y = r                                   if s' is terminal (the episode *terminated*)
    y = r + gamma * Q_target(s', a*)        otherwise, a truncated episode's last step included, with
    a* = best_a' Q_online(s', a')  (double)  or  best_a' Q_target(s', a')  (plain)
    loss = Huber(Q_online(s, a), y);  clip the gradient norm;  step Adam;
    every ``target_update_interval`` updates, Polyak-average the target toward the online net.
"best" is argmax for a return and argmin for a cost, per the policy's sense.

`DQN.learn(env, total_steps)` collects that data online from a Gymnasium env (epsilon-greedy, one
replay buffer, ``train_freq`` / ``gradient_steps`` / ``learning_starts`` as in Stable-Baselines3).
`DQN.train(buffer, steps)` is its update phase alone: the optimizer fills a buffer with DP-labelled
terminal transitions (gamma 0: y = r, a regression) and calls it directly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from itertools import islice
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from rlqopt.rl.callbacks import Callback, CallbackList
from rlqopt.rl.env import Choice, EpisodeStats, Transition, network_dims, transitions
from rlqopt.rl.policy import QPolicy
from rlqopt.rl.replay import ReplayBatch, ReplayBuffer
from rlqopt.rl.schedule import ExponentialSchedule, LinearSchedule


@dataclass(frozen=True)
class DQNConfig:
    gamma: float = 0.99
    learning_rate: float = 1e-3
    batch_size: int = 64
    double: bool = True
    tau: float = 1.0  # 1.0 = periodic hard sync; < 1 = Polyak averaging every interval
    target_update_interval: int = 100  # gradient steps between target updates
    huber_delta: float = 1.0
    max_grad_norm: float = 10.0
    weight_decay: float = 0.0
    # learn() only (the online loop); train() on a filled buffer ignores them:
    buffer_size: int = 50_000
    learning_starts: int = 1_000  # env steps before the first update
    train_freq: int = 4  # env steps between update phases
    gradient_steps: int = 1  # updates per phase
    exploration: LinearSchedule | ExponentialSchedule = field(default_factory=lambda: LinearSchedule(1.0, 0.05, 10_000))

    def __post_init__(self) -> None:
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"DQNConfig.gamma must lie in [0, 1], got {self.gamma}")
        if self.learning_rate <= 0 or self.batch_size < 1 or self.target_update_interval < 1:
            raise ValueError(f"DQNConfig needs learning_rate > 0, batch_size >= 1, interval >= 1: {asdict(self)}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"DQNConfig.tau must lie in (0, 1], got {self.tau}")
        if self.huber_delta <= 0 or self.max_grad_norm <= 0:
            raise ValueError(f"DQNConfig.huber_delta and max_grad_norm must be > 0: {asdict(self)}")
        if self.buffer_size < 1 or self.learning_starts < 0 or self.train_freq < 1 or self.gradient_steps < 0:
            raise ValueError(
                f"DQNConfig needs buffer_size, train_freq >= 1 and learning_starts, gradient_steps >= 0: {self}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def segment_best(values: torch.Tensor, owner: torch.Tensor, n_rows: int, sense: str) -> torch.Tensor:
    """For ragged candidate sets flattened into ``values``, the index of each row's best entry.

    Rows without candidates get index -1. Ties go to the lowest flat index.
    """
    reduce = "amax" if sense == "max" else "amin"
    fill = -torch.inf if sense == "max" else torch.inf
    best = torch.full((n_rows,), fill, dtype=values.dtype).scatter_reduce(0, owner, values, reduce)
    is_best = values == best[owner]
    positions = torch.arange(values.shape[0], dtype=torch.int64)
    chosen = torch.full((n_rows,), values.shape[0], dtype=torch.int64)
    chosen = chosen.scatter_reduce(0, owner[is_best], positions[is_best], "amin")
    return torch.where(chosen == values.shape[0], torch.tensor(-1), chosen)


class DQN:
    def __init__(self, policy: QPolicy, config: DQNConfig | None = None) -> None:
        self.policy = policy
        self.config = config or DQNConfig()
        self.optimizer = torch.optim.Adam(
            policy.q_net.parameters(), lr=self.config.learning_rate, weight_decay=self.config.weight_decay
        )
        self.loss_fn = nn.HuberLoss(delta=self.config.huber_delta)
        self.updates = 0  # gradient steps, all calls together
        self.num_steps = 0  # env steps taken by learn(), all calls together (epsilon continues from here)
        self.num_episodes = 0
        self.buffer: ReplayBuffer | None = None  # learn()'s, kept across calls

    @torch.no_grad()
    def td_targets(self, batch: ReplayBatch) -> torch.Tensor:
        cfg, policy = self.config, self.policy
        n_rows = batch.rewards.shape[0]
        next_value = torch.zeros(n_rows)
        if batch.next_state_actions.shape[0]:
            target_q = policy.q_net_target(batch.next_state_actions)
            selector = policy.q_net(batch.next_state_actions) if cfg.double else target_q
            chosen = segment_best(selector, batch.next_owner, n_rows, policy.sense)
            has_next = chosen >= 0
            next_value[has_next] = target_q[chosen[has_next]]
        return batch.rewards + cfg.gamma * (1.0 - batch.terminated) * next_value

    def update(self, batch: ReplayBatch) -> float:
        """One gradient step on a minibatch; returns the Huber loss before the step."""
        targets = self.td_targets(batch)
        predicted = self.policy.q_net(batch.state_actions)
        loss = self.loss_fn(predicted, targets)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.policy.q_net.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        if self.updates % self.config.target_update_interval == 0:
            self.policy.sync_target(self.config.tau)
        return float(loss.detach())

    def train(
        self,
        buffer: ReplayBuffer,
        steps: int,
        rng: np.random.Generator,
        on_step: Callable[[int, float], None] | None = None,
    ) -> list[float]:
        """``steps`` updates on uniform minibatches from ``buffer``; returns the per-step losses."""
        losses = []
        for step in range(steps):
            losses.append(self.update(buffer.sample(self.config.batch_size, rng)))
            if on_step is not None:
                on_step(step, losses[-1])
        return losses

    def remember(self, t: Transition) -> None:
        """Store one transition in `learn`'s replay buffer, as `learn` does; before `learn`, this pre-fills it
        (with demonstrations, say), and ``learning_starts`` still counts only `learn`'s own steps."""
        if self.buffer is None:
            self.buffer = ReplayBuffer(self.config.buffer_size, self.policy.spec.input_dim)
        nxt = None if t.terminated else t.after.state_actions()  # truncated: bootstrap from s'
        self.buffer.add(t.before.state_actions()[t.row], t.reward, t.terminated, nxt)

    def learn(
        self,
        env: gym.Env[Any, Any],
        total_steps: int,
        callback: Callback | Sequence[Callback] | None = None,
        seed: int | None = 0,
        demonstrations: ReplayBuffer | None = None,
    ) -> DQN:
        """Train online for ``total_steps`` env steps (Stable-Baselines3's ``learn``); returns ``self``.

        ``seed`` seeds the first reset, epsilon's draws and the replay sampling; the network's own
        initialisation was seeded when the policy was built. A callback's ``on_step`` returning False
        stops early. ``demonstrations`` (a buffer of fixed targets, e.g. `rl.margin_targets`) gets as
        many updates as the replay buffer in every update phase, so what they teach stays in the loss
        while the policy explores (DQfD's mixed loss, taken as alternating updates).
        """
        cfg, policy = self.config, self.policy
        if policy.sense != "max":
            raise ValueError("learn() maximises the env's return: build the policy with sense='max'")
        if network_dims(env) != (policy.spec.state_dim, policy.spec.action_dim):
            raise ValueError(f"the env's (state, action) dims {network_dims(env)} differ from the network's")
        if demonstrations is not None and demonstrations.feature_dim != policy.spec.input_dim:
            raise ValueError(f"demonstrations hold {demonstrations.feature_dim} features, the network reads "
                             f"{policy.spec.input_dim}")  # fmt: skip
        if self.buffer is None:
            self.buffer = ReplayBuffer(cfg.buffer_size, policy.spec.input_dim)
        buffer = self.buffer
        callbacks = CallbackList([] if callback is None else [callback] if isinstance(callback, Callback) else callback)
        rng = np.random.default_rng(seed)
        epsilon = cfg.exploration(self.num_steps)

        def choose(c: Choice) -> int:
            return policy.act(torch.from_numpy(c.state), torch.from_numpy(c.candidates), epsilon, rng)

        callbacks.on_start(self, total_steps)
        episode_return, length, losses = 0.0, 0, []
        for t in islice(transitions(env, choose, seed), total_steps):
            # -- the algorithm: store the transition; every train_freq steps past learning_starts, learn --
            self.remember(t)
            self.num_steps += 1
            if self.num_steps > cfg.learning_starts and self.num_steps % cfg.train_freq == 0:
                losses += self.train(buffer, cfg.gradient_steps, rng)
                if demonstrations is not None:
                    self.train(demonstrations, cfg.gradient_steps, rng)
            # -- the plumbing: callbacks (the step, then the episode it ended), the next epsilon --
            episode_return, length = episode_return + t.reward, length + 1
            keep_going = callbacks.on_step(self.num_steps, t, epsilon)
            if t.done:
                loss = float(np.mean(losses)) if losses else float("nan")
                stats = EpisodeStats(self.num_episodes, self.num_steps, episode_return, length, t.terminated,
                                     epsilon, loss)  # fmt: skip
                self.num_episodes += 1
                callbacks.on_episode(stats)
                episode_return, length, losses = 0.0, 0, []
            epsilon = cfg.exploration(self.num_steps)
            if not keep_going:
                break
        callbacks.on_end()
        return self
