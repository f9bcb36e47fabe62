"""The Q(s, a) network: one MLP over the concatenation of a state's and a candidate's features.

Scoring concatenated (state, candidate) pairs instead of emitting one output per
action is what lets the same network serve join ordering, where every state has
a different number of legal contractions, and fixed action sets, where the
candidate is simply a one-hot action.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import torch
from torch import nn

Activation = Literal["relu", "tanh", "elu"]
_ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


@dataclass(frozen=True)
class MLPConfig:
    """Shape of the Q-network's trunk; recorded in every saved manifest."""

    hidden: tuple[int, ...] = (128, 128)
    activation: Activation = "relu"

    def __post_init__(self) -> None:
        if any(width < 1 for width in self.hidden):
            raise ValueError(f"MLPConfig.hidden widths must be >= 1, got {self.hidden}")
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"MLPConfig.activation must be one of {sorted(_ACTIVATIONS)}, got {self.activation!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"hidden": list(self.hidden), "activation": self.activation}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MLPConfig:
        return cls(hidden=tuple(int(w) for w in data["hidden"]), activation=data["activation"])


@dataclass(frozen=True)
class QNetworkSpec:
    """Everything needed to rebuild a QNetwork with the same parameter shapes."""

    state_dim: int
    action_dim: int
    mlp: MLPConfig = field(default_factory=MLPConfig)

    def __post_init__(self) -> None:
        if self.state_dim < 0 or self.action_dim < 0 or self.state_dim + self.action_dim == 0:
            raise ValueError(f"QNetworkSpec needs non-negative dims with a positive sum, got {asdict(self)}")

    @property
    def input_dim(self) -> int:
        return self.state_dim + self.action_dim

    def to_dict(self) -> dict[str, Any]:
        return {"state_dim": self.state_dim, "action_dim": self.action_dim, "mlp": self.mlp.to_dict()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> QNetworkSpec:
        return cls(int(data["state_dim"]), int(data["action_dim"]), MLPConfig.from_dict(data["mlp"]))


class QNetwork(nn.Module):
    """Maps a batch of concatenated (state, candidate) vectors to one scalar Q each."""

    def __init__(self, spec: QNetworkSpec) -> None:
        super().__init__()
        self.spec = spec
        layers: list[nn.Module] = []
        width = spec.input_dim
        for hidden in spec.mlp.hidden:
            layers += [nn.Linear(width, hidden), _ACTIVATIONS[spec.mlp.activation]()]
            width = hidden
        layers.append(nn.Linear(width, 1))
        self.body = nn.Sequential(*layers)

    def forward(self, state_actions: torch.Tensor) -> torch.Tensor:
        """[..., state_dim + action_dim] -> [...]."""
        if state_actions.shape[-1] != self.spec.input_dim:
            raise ValueError(f"QNetwork expects {self.spec.input_dim} input features, got {state_actions.shape[-1]}")
        out: torch.Tensor = self.body(state_actions).squeeze(-1)
        return out

    def score_candidates(self, state: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """Q for every candidate of one state in a single batched pass: [S], [K, A] -> [K]."""
        return self(pair_features(state, candidates))


def pair_features(state: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """Concatenate one state vector [S] onto each of K candidate vectors [K, A] -> [K, S + A]."""
    if state.dim() != 1 or candidates.dim() != 2:
        raise ValueError(
            f"pair_features wants state [S] and candidates [K, A], got {tuple(state.shape)}, {tuple(candidates.shape)}"
        )
    return torch.cat([state.unsqueeze(0).expand(candidates.shape[0], -1), candidates], dim=1)


def one_hot_actions(n_actions: int) -> torch.Tensor:
    """Candidate matrix for a fixed action set: row i is action i as a one-hot vector."""
    if n_actions < 1:
        raise ValueError(f"a fixed action set needs at least one action, got {n_actions}")
    return torch.eye(n_actions)
