"""The policy: an online Q-network, its target copy, and how actions are chosen from them.

``sense`` says whether Q is a return to maximise (rewards, the simulators) or a
cost-to-go to minimise (join ordering), so neither user has to negate its numbers.
"""

from __future__ import annotations

import copy
from typing import Literal

import numpy as np
import torch

from rlqopt.rl.network import QNetwork, QNetworkSpec, pair_features

Sense = Literal["max", "min"]


class QPolicy:
    def __init__(self, spec: QNetworkSpec, sense: Sense = "max", seed: int = 0) -> None:
        if sense not in ("max", "min"):
            raise ValueError(f"QPolicy.sense must be 'max' or 'min', got {sense!r}")
        self.spec = spec
        self.sense: Sense = sense
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            self.q_net = QNetwork(spec)
        self.q_net_target = copy.deepcopy(self.q_net)
        self.q_net_target.requires_grad_(False)

    def best_index(self, values: torch.Tensor) -> int:
        """Index of the best value under this policy's sense; ties go to the lowest index."""
        return int(torch.argmax(values) if self.sense == "max" else torch.argmin(values))

    @torch.no_grad()
    def q_values(self, state: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """Q for all K candidates of one state in one forward pass: [S], [K, A] -> [K]."""
        return self.q_net(pair_features(state, candidates))

    def greedy(self, state: torch.Tensor, candidates: torch.Tensor) -> int:
        return self.best_index(self.q_values(state, candidates))

    def act(self, state: torch.Tensor, candidates: torch.Tensor, epsilon: float, rng: np.random.Generator) -> int:
        """Epsilon-greedy: a uniformly random candidate with probability epsilon, else the greedy one."""
        if candidates.shape[0] == 0:
            raise ValueError("cannot act: the state has no candidate actions")
        if rng.random() < epsilon:
            return int(rng.integers(candidates.shape[0]))
        return self.greedy(state, candidates)

    @torch.no_grad()
    def sync_target(self, tau: float = 1.0) -> None:
        """Polyak update target <- tau * online + (1 - tau) * target; tau=1 is a hard copy."""
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must lie in (0, 1], got {tau}")
        for target, online in zip(self.q_net_target.parameters(), self.q_net.parameters(), strict=True):
            target.mul_(1.0 - tau).add_(online, alpha=tau)
