"""The arm model: Q-networks (the shared rl core) regressing an arm's log latency relative to the native plan.

Each executed arm of a training query is one terminal tuple: its features (`features.arm_features`) and the
target log(latency / native latency), a timed-out run counting at its limit (a lower bound, which is all
that matters: such an arm is never chosen). Features are standardised with the training set's means and
spreads, stored in the manifest.

A handful of networks, each fitted on a bootstrap resample of the training *queries* (all of a query's
arms in or out together) from its own seed, make an ensemble: their mean is the prediction and their
disagreement (`spread`) says how far a query unlike the training ones is from anything they saw.

Out-of-bag predictions, each tuple's from the members that never saw its query, say how far to trust the
model on an unseen query (`calibration`): `bound`, how much slower than predicted an arm may run, is added
to a prediction before `choose` compares it with native, and widens the serving guard's prior.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from rlqopt.optimizer.arms.calibration import out_of_bag, residual_bound
from rlqopt.optimizer.arms.features import FEATURE_NAMES
from rlqopt.optimizer.threads import configure_threads
from rlqopt.rl import (
    DQN,
    DQNConfig,
    MLPConfig,
    QNetworkSpec,
    QPolicy,
    ReplayBuffer,
    load_policy,
    save_policy,
    seeded,
)

log = logging.getLogger(__name__)

ARMS_DIR = "arms"  # the arm model's folder inside a DQ model's directory, one sub-folder per member
_FEATURIZER = {"kind": "arm-features", "version": 1, "names": list(FEATURE_NAMES)}


@dataclass(frozen=True)
class ArmSample:
    features: np.ndarray
    target: float  # log(latency / native latency)
    query: str  # the statement it is an arm of: resampled, and left out, together with its other arms


@dataclass
class ArmModel:
    members: list[QPolicy]
    mean: np.ndarray
    scale: np.ndarray
    rmse: float  # of the ensemble's mean on its own training tuples
    samples: int
    bound: float = math.inf  # the out-of-bag 1 - risk quantile of (target - prediction): `calibration`
    risk: float = 0.1  # the share `bound` was computed for: kept with the model as a record of its calibration

    def _each(self, features: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(((np.atleast_2d(features) - self.mean) / self.scale).astype(np.float32))
        with torch.no_grad():
            return np.stack([m.q_net(x).numpy().astype(np.float64) for m in self.members])

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Predicted log(latency / native latency) of each row of `features` ([K, F] -> [K]): the members' mean."""
        return self._each(features).mean(axis=0)

    def spread(self, features: np.ndarray) -> np.ndarray:
        """How much the members disagree on each row: their standard deviation, in log-latency."""
        return self._each(features).std(axis=0)

    def estimate(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`predict` and how much slower than that each row's arm may run (log-latency), from one pass of the
        members: their spread and the out-of-bag bound together (a bound below zero, a model that
        overestimates, counts as zero)."""
        each = self._each(features)
        return each.mean(axis=0), np.hypot(each.std(axis=0), max(self.bound, 0.0))

    @property
    def finite_bound(self) -> float | None:
        """`bound` as the manifest and the metrics keep it: None where it is infinite."""
        return None if math.isinf(self.bound) else self.bound

    def save(self, directory: Path) -> Path:
        folder = Path(directory) / ARMS_DIR
        extra = {"mean": self.mean.tolist(), "scale": self.scale.tolist(), "rmse": self.rmse, "samples": self.samples,
                 "bound": self.finite_bound, "risk": self.risk}  # fmt: skip
        for k, member in enumerate(self.members):
            save_policy(folder / str(k), member, _FEATURIZER, extra={**extra, "members": len(self.members)})
        return folder

    @classmethod
    def load(cls, directory: Path) -> ArmModel | None:
        """The arm model saved beside a DQ model, or None when it has none (cost objective, DuckDB)."""
        folder = Path(directory) / ARMS_DIR
        if not (folder / "0").is_dir():
            return None
        first = load_policy(folder / "0", _FEATURIZER)
        m = first.manifest
        members = [first.policy] + [load_policy(folder / str(k), _FEATURIZER).policy for k in range(1, m["members"])]
        if "bound" not in m:
            log.warning("the arm model in %s predates its out-of-bag bound: it serves no variant until retrained",
                        folder)  # fmt: skip
        bound = math.inf if m.get("bound") is None else float(m["bound"])
        return cls(members, np.array(m["mean"]), np.array(m["scale"]), float(m["rmse"]), int(m["samples"]), bound,
                   float(m.get("risk", 0.1)))  # fmt: skip


def fit_arms(
    samples: Sequence[ArmSample],
    *,
    members: int = 8,
    hidden: tuple[int, ...] = (64, 32),
    updates: int = 3000,
    risk: float = 0.1,
    seed: int = 0,
) -> ArmModel:
    """Fit `members` networks, each on a bootstrap resample of the queries (Huber loss, the rl core's DQN with
    gamma 0), and calibrate `bound` on the out-of-bag predictions (`calibration`)."""
    if not samples:
        raise ValueError("no arm samples: no training query was executed")
    if members < 2:
        raise ValueError(f"members must be >= 2 (the bound needs members that left a query out), got {members}")
    if not 0.0 < risk < 1.0:
        raise ValueError(f"risk must be in (0, 1), got {risk}")
    configure_threads()
    x = np.stack([s.features for s in samples])
    y = np.array([s.target for s in samples])
    names = {name: k for k, name in enumerate(sorted({s.query for s in samples}))}
    group = np.array([names[s.query] for s in samples])
    mean, scale = x.mean(axis=0), x.std(axis=0)
    scale[scale < 1e-9] = 1.0
    z = ((x - mean) / scale).astype(np.float32)
    spec = QNetworkSpec(0, x.shape[1], MLPConfig(hidden=hidden))
    fitted, in_bag = [], []
    for k in range(members):
        rng = seeded(seed * 1000 + k)
        drawn = rng.integers(len(names), size=len(names))
        per_group = np.bincount(drawn, minlength=len(names))
        rows = np.repeat(np.arange(len(samples)), per_group[group])
        policy = QPolicy(spec, sense="min", seed=seed * 1000 + k)
        buffer = ReplayBuffer(capacity=len(rows), feature_dim=spec.input_dim)
        for i in rows:
            buffer.add(z[i], float(y[i]), terminated=True)
        config = DQNConfig(gamma=0.0, learning_rate=1e-3, batch_size=min(64, len(rows)), weight_decay=1e-4)
        DQN(policy, config).train(buffer, updates, rng)
        fitted.append(policy)
        in_bag.append(per_group[group] > 0)
    model = ArmModel(fitted, mean, scale, 0.0, len(samples), risk=risk)
    each = model._each(x)
    model.rmse = float(np.sqrt(np.mean((each.mean(axis=0) - y) ** 2)))
    seen, oob = out_of_bag(each, np.stack(in_bag))
    model.bound = residual_bound(oob, y[seen], group[seen], risk)
    return model
