"""TSC finds the corners of piecewise-linear demonstrations."""

from __future__ import annotations

import itertools

import numpy as np

from rlqopt.sim.swirl.tsc import TSCConfig, transition_state_clustering

CORNERS = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 5.0]])


def piecewise_linear(rng: np.random.Generator) -> tuple[np.ndarray, list[int]]:
    """Straight legs between the corners at a random speed per leg, with small position noise."""
    states: list[np.ndarray] = []
    starts: list[int] = []
    for a, b in itertools.pairwise(CORNERS):
        steps = int(rng.integers(35, 55))
        starts.append(sum(len(s) for s in states))
        states.append(a + np.linspace(0.0, 1.0, steps, endpoint=False)[:, None] * (b - a))
    trajectory = np.concatenate([*states, CORNERS[-1:]])
    return trajectory + rng.normal(0.0, 0.01, trajectory.shape), starts[1:]


def test_tsc_finds_the_planted_transition_states() -> None:
    rng = np.random.default_rng(0)
    demos, truth = zip(*(piecewise_linear(rng) for _ in range(6)), strict=True)
    found = transition_state_clustering(list(demos), TSCConfig(seed=0))
    centers = np.array([c.center for c in found.clusters])
    assert len(centers) == 2
    np.testing.assert_allclose(centers, CORNERS[1:3], atol=0.3)
    for bounds, planted in zip(found.boundaries, truth, strict=True):
        assert len(bounds) == 2
        assert np.all(np.abs(np.array(bounds) - np.array(planted)) <= 3)
    for cluster, step in zip(found.clusters, np.mean(truth, axis=0), strict=True):
        low, high = cluster.time_window
        assert low <= step <= high
