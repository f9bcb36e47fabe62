"""The arm model: a Q-network (the shared rl core) regressing an arm's log latency relative to the native plan.

Each executed arm of a training query is one terminal tuple: its features (`features.arm_features`) and the
target log(latency / native latency), a timed-out run counting at its limit (a lower bound, which is all
that matters: such an arm is never chosen). Features are standardised with the training set's means and
spreads, stored in the manifest. `spread` is the root-mean-square error of the predictions on the training
tuples: the serving guard widens its prior around each prediction by it (never below its own floor).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from optimizer.arms.features import FEATURE_NAMES
from rl import (
    DQN,
    DQNConfig,
    MLPConfig,
    QNetworkSpec,
    QPolicy,
    ReplayBuffer,
    configure_torch_threads,
    load_policy,
    save_policy,
    seeded,
)

ARMS_DIR = "arms"  # the arm model's folder inside a DQ model's directory
_FEATURIZER = {"kind": "arm-features", "version": 1, "names": list(FEATURE_NAMES)}


@dataclass(frozen=True)
class ArmSample:
    features: np.ndarray
    target: float  # log(latency / native latency)


@dataclass
class ArmModel:
    policy: QPolicy
    mean: np.ndarray
    scale: np.ndarray
    spread: float
    samples: int

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Predicted log(latency / native latency) of each row of `features` ([K, F] -> [K])."""
        x = (np.atleast_2d(features) - self.mean) / self.scale
        with torch.no_grad():
            return self.policy.q_net(torch.from_numpy(x.astype(np.float32))).numpy().astype(np.float64)

    def save(self, directory: Path) -> Path:
        return save_policy(
            Path(directory) / ARMS_DIR, self.policy, _FEATURIZER,
            extra={"mean": self.mean.tolist(), "scale": self.scale.tolist(), "spread": self.spread,
                   "samples": self.samples},
        )  # fmt: skip

    @classmethod
    def load(cls, directory: Path) -> ArmModel | None:
        """The arm model saved beside a DQ model, or None when it has none (cost objective, DuckDB)."""
        folder = Path(directory) / ARMS_DIR
        if not folder.is_dir():
            return None
        loaded = load_policy(folder, _FEATURIZER)
        m = loaded.manifest
        return cls(loaded.policy, np.array(m["mean"]), np.array(m["scale"]), float(m["spread"]), int(m["samples"]))


def fit_arms(
    samples: Sequence[ArmSample], *, hidden: tuple[int, ...] = (64, 32), updates: int = 3000, seed: int = 0
) -> ArmModel:
    """Regress the targets on the standardised features (Huber loss, through the rl core's DQN with gamma 0)."""
    if not samples:
        raise ValueError("no arm samples: no training query was executed")
    configure_torch_threads()
    x = np.stack([s.features for s in samples])
    y = np.array([s.target for s in samples])
    mean, scale = x.mean(axis=0), x.std(axis=0)
    scale[scale < 1e-9] = 1.0
    z = (x - mean) / scale
    spec = QNetworkSpec(0, x.shape[1], MLPConfig(hidden=hidden))
    policy = QPolicy(spec, sense="min", seed=seed)
    buffer = ReplayBuffer(capacity=len(samples), feature_dim=spec.input_dim)
    for row, target in zip(z, y, strict=True):
        buffer.add(row.astype(np.float32), float(target), done=True)
    DQN(policy, DQNConfig(gamma=0.0, learning_rate=1e-3, batch_size=min(64, len(samples)))).train(
        buffer, updates, seeded(seed)
    )
    model = ArmModel(policy, mean, scale, 0.0, len(samples))
    model.spread = float(np.sqrt(np.mean((model.predict(x) - y) ** 2)))
    return model
