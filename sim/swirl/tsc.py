"""Transition State Clustering (thesis §3.1): where demonstrations switch between locally linear regimes.

1. Each step's kinematic feature is the state with its (window-averaged) velocity: inside one locally
   linear motion regime those features lie near one elongated Gaussian, so a Dirichlet-process mixture
   over them assigns one component per regime, and a step whose component differs from the next one's is
   a transition. (scikit-learn's `BayesianGaussianMixture` with a Dirichlet-process prior stands in for
   the DP-GMM; components it leaves nearly empty are dropped.)
2. The transitions' states are clustered again with a DP-GMM, and each state cluster in time, so one
   region the demonstrations pass twice becomes two transitions.
3. A cluster is kept only if at least a fraction `min_support` of the demonstrations have a transition in
   it: a switch that few demonstrations make is noise, not a sub-task boundary.
Each kept cluster's transition times give its time window (mean +- 2 standard deviations), and a
demonstration's segment boundaries are its transitions in the kept clusters, in time order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.mixture import BayesianGaussianMixture


@dataclass(frozen=True)
class TSCConfig:
    max_regimes: int = 10  # the truncation of the Dirichlet process over regimes
    max_transition_clusters: int = 8
    velocity_window: int = 3  # steps averaged into each velocity
    velocity_weight: float = 1.0  # velocities are scaled to the positions' spread, then by this
    min_support: float = 0.8  # a cluster needs transitions from this fraction of demonstrations
    min_weight: float = 0.02  # mixture components lighter than this are dropped
    time_gap: float = 0.15  # a state cluster's transitions this far apart (fraction of length) are split
    state_resolution: float = 0.1  # prior std of a transition cluster, as a fraction of the states' spread
    seed: int = 0


@dataclass(frozen=True)
class TransitionCluster:
    center: np.ndarray  # mean state of its transitions
    time_window: tuple[float, float]  # mean +- 2 std of its transitions' step indices
    support: float  # the fraction of demonstrations with a transition in it


@dataclass(frozen=True)
class Segmentation:
    clusters: list[TransitionCluster]  # in time order
    boundaries: list[list[int]]  # per demonstration, the step where each next segment starts

    def labels(self, lengths: Sequence[int]) -> list[np.ndarray]:
        """Segment index of every step of every demonstration."""
        return [
            np.searchsorted(np.asarray(b), np.arange(n), side="right")
            for b, n in zip(self.boundaries, lengths, strict=True)
        ]


def kinematic_features(states: np.ndarray, window: int, velocity_weight: float) -> np.ndarray:
    """[T, D] states -> [T, 2D]: the state and its velocity averaged over the next `window` steps."""
    velocity = np.zeros_like(states)
    for t in range(len(states)):
        ahead = states[min(t + window, len(states) - 1)] - states[t]
        velocity[t] = ahead / max(min(window, len(states) - 1 - t), 1)
    velocity[-1] = velocity[-2] if len(states) > 1 else 0.0
    return np.hstack([states, velocity_weight * velocity])


def _dp_gmm(n_components: int, seed: int, prior_std: float | None = None, dim: int = 0) -> BayesianGaussianMixture:
    """The DP-GMM; `prior_std` sets the covariance prior, else scikit-learn takes the data's covariance."""
    return BayesianGaussianMixture(
        covariance_prior=None if prior_std is None else prior_std**2 * np.eye(dim),
        n_components=n_components,
        weight_concentration_prior_type="dirichlet_process",
        weight_concentration_prior=0.1,
        covariance_type="full",
        max_iter=300,
        random_state=seed,
    )


def _labels_without_light_components(model: BayesianGaussianMixture, x: np.ndarray, min_weight: float) -> np.ndarray:
    """Hard assignments, with components below `min_weight` masked so their points join the nearest kept one."""
    resp = model.predict_proba(x)
    resp[:, model.weights_ < min_weight] = 0.0
    return np.asarray(resp.argmax(axis=1))


def transition_state_clustering(demos: Sequence[np.ndarray], config: TSCConfig | None = None) -> Segmentation:
    cfg = config or TSCConfig()
    spread = np.concatenate(demos).std(axis=0).mean() + 1e-12
    raw = [kinematic_features(d, cfg.velocity_window, 1.0) for d in demos]
    velocity_spread = (
        np.concatenate([f[:, d.shape[1] :] for f, d in zip(raw, demos, strict=True)]).std(axis=0).mean() + 1e-12
    )
    scale = cfg.velocity_weight * spread / velocity_spread
    features = [kinematic_features(d, cfg.velocity_window, scale) for d in demos]
    regimes = _dp_gmm(cfg.max_regimes, cfg.seed).fit(np.concatenate(features))
    transitions = []  # (demo, step, state)
    for i, (demo, f) in enumerate(zip(demos, features, strict=True)):
        labels = _labels_without_light_components(regimes, f, cfg.min_weight)
        for t in np.flatnonzero(labels[1:] != labels[:-1]) + 1:
            transitions.append((i, int(t), demo[t]))
    if not transitions:
        return Segmentation([], [[] for _ in demos])
    points = np.array([s for _, _, s in transitions])
    times = np.array([t for _, t, _ in transitions], dtype=float)
    owners = np.array([i for i, _, _ in transitions])
    n_state = min(cfg.max_transition_clusters, len(points))
    # without a prior at the scale of the task, a DP-GMM splits one corner's tight transitions in two
    by_state = _dp_gmm(n_state, cfg.seed, cfg.state_resolution * spread, points.shape[1]).fit(points)
    in_state = _labels_without_light_components(by_state, points, cfg.min_weight)
    length = float(np.mean([len(d) for d in demos]))
    groups = []
    for c in np.unique(in_state):
        idx = np.flatnonzero(in_state == c)
        order = idx[np.argsort(times[idx])]
        gaps = np.flatnonzero(np.diff(times[order]) > cfg.time_gap * length) + 1
        groups += [g for g in np.split(order, gaps)]
    kept = []
    for g in groups:
        support = len(np.unique(owners[g])) / len(demos)
        if support >= cfg.min_support:
            mean, std = float(times[g].mean()), float(times[g].std())
            kept.append((mean, TransitionCluster(points[g].mean(axis=0), (mean - 2 * std, mean + 2 * std), support), g))
    kept.sort(key=lambda item: item[0])
    boundaries: list[list[int]] = [[] for _ in demos]
    for _, _, g in kept:
        for i in range(len(demos)):
            mine = g[owners[g] == i]
            if len(mine):  # a demonstration that switched several times in one cluster: its first switch
                boundaries[i].append(int(times[mine].min()))
    return Segmentation([c for _, c, _ in kept], [sorted(b) for b in boundaries])
