"""Replay buffer for Q-learning over variable candidate sets.

Kept apart from the algorithm and the policy (as Stable-Baselines3 does) so the
optimizer can fill it with DP-labelled tuples and the simulators with online
transitions, and both train through the same update.

A transition stores the concatenated (state, taken action) vector, the reward,
whether the episode *terminated* (a terminal state, worth 0), and the full
candidate matrix of the next state, which may have a different number of rows
for every transition. A truncated episode's last transition is not terminated:
it keeps its next candidates, and the TD target bootstraps from them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class ReplayBatch(NamedTuple):
    """A sampled minibatch; next-state candidates of all rows are flattened together.

    ``next_owner[j]`` is the batch row that next candidate ``j`` belongs to, so a
    per-row max/min over a ragged candidate set is one scatter-reduce.
    """

    state_actions: torch.Tensor  # [B, D] float32
    rewards: torch.Tensor  # [B] float32
    terminated: torch.Tensor  # [B] float32, 1.0 where the next state is terminal (the target is the reward alone)
    next_state_actions: torch.Tensor  # [M, D] float32
    next_owner: torch.Tensor  # [M] int64, values in [0, B)


class ReplayBuffer:
    """A fixed-capacity ring buffer; once full, the oldest transition is overwritten."""

    def __init__(self, capacity: int, feature_dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        if feature_dim < 1:
            raise ValueError(f"replay feature_dim must be >= 1, got {feature_dim}")
        self.capacity = capacity
        self.feature_dim = feature_dim
        self._state_actions = np.zeros((capacity, feature_dim), dtype=np.float32)
        self._rewards = np.zeros(capacity, dtype=np.float32)
        self._terminated = np.zeros(capacity, dtype=np.float32)
        self._next: list[np.ndarray] = [np.zeros((0, feature_dim), dtype=np.float32)] * capacity
        self._cursor = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(
        self,
        state_action: np.ndarray,
        reward: float,
        terminated: bool,
        next_state_actions: np.ndarray | None = None,
    ) -> None:
        """Store one transition. A non-terminal one (truncated ones included) must list its next state's candidates."""
        state_action = np.asarray(state_action, dtype=np.float32)
        if state_action.shape != (self.feature_dim,):
            raise ValueError(f"state_action must have shape ({self.feature_dim},), got {state_action.shape}")
        nxt = (
            np.zeros((0, self.feature_dim), dtype=np.float32)
            if next_state_actions is None
            else np.asarray(next_state_actions, dtype=np.float32)
        )
        if nxt.ndim != 2 or nxt.shape[1] != self.feature_dim:
            raise ValueError(f"next_state_actions must have shape (K, {self.feature_dim}), got {nxt.shape}")
        if not terminated and nxt.shape[0] == 0:
            raise ValueError("a non-terminal transition needs at least one next candidate")
        if not np.isfinite(reward):
            raise ValueError(f"reward must be finite, got {reward}")
        i = self._cursor
        self._state_actions[i] = state_action
        self._rewards[i] = reward
        self._terminated[i] = 1.0 if terminated else 0.0
        self._next[i] = nxt if not terminated else np.zeros((0, self.feature_dim), dtype=np.float32)
        self._cursor = (i + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplayBatch:
        """Uniform sample with replacement, drawn from the caller's seeded generator."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return self.gather(rng.integers(0, self._size, size=batch_size))

    def gather(self, indices: np.ndarray) -> ReplayBatch:
        """The batch for explicit indices (used for full passes over a fixed data set)."""
        nexts = [self._next[int(i)] for i in indices]
        counts = np.fromiter((n.shape[0] for n in nexts), dtype=np.int64, count=len(nexts))
        flat = np.concatenate(nexts, axis=0) if counts.sum() else np.zeros((0, self.feature_dim), np.float32)
        return ReplayBatch(
            state_actions=torch.from_numpy(self._state_actions[indices]),
            rewards=torch.from_numpy(self._rewards[indices]),
            terminated=torch.from_numpy(self._terminated[indices]),
            next_state_actions=torch.from_numpy(flat),
            next_owner=torch.from_numpy(np.repeat(np.arange(len(indices), dtype=np.int64), counts)),
        )
