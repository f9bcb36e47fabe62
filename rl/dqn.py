"""Deep Q-learning over variable candidate sets: TD targets, the update step, the training loop.

Algorithm (Mnih et al. 2015, with van Hasselt et al.'s double-DQN target):
    y = r                                   if the transition ended the episode
    y = r + gamma * Q_target(s', a*)        otherwise, with
    a* = best_a' Q_online(s', a')  (double)  or  best_a' Q_target(s', a')  (plain)
    loss = Huber(Q_online(s, a), y);  clip the gradient norm;  step Adam;
    every ``target_update_interval`` updates, Polyak-average the target toward the online net.
"best" is argmax for a return and argmin for a cost, per the policy's sense.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from rl.policy import QPolicy
from rl.replay import ReplayBatch, ReplayBuffer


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

    def __post_init__(self) -> None:
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"DQNConfig.gamma must lie in [0, 1], got {self.gamma}")
        if self.learning_rate <= 0 or self.batch_size < 1 or self.target_update_interval < 1:
            raise ValueError(f"DQNConfig needs learning_rate > 0, batch_size >= 1, interval >= 1: {asdict(self)}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"DQNConfig.tau must lie in (0, 1], got {self.tau}")
        if self.huber_delta <= 0 or self.max_grad_norm <= 0:
            raise ValueError(f"DQNConfig.huber_delta and max_grad_norm must be > 0: {asdict(self)}")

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
        self.updates = 0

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
        return batch.rewards + cfg.gamma * (1.0 - batch.dones) * next_value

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
