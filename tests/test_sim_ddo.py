"""DDO's inference and its recovery of planted options."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from rlqopt.sim.options.ddo import DDOConfig, OptionLevel, forward_backward, segmentation


def brute_force(pi: np.ndarray, psi: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """P(h_t), P(h_{t-1} = h ended at t) and the likelihood by summing over every option/termination path."""
    T, k = pi.shape
    option = np.zeros((T, k))
    ended = np.zeros((T, k))
    total = 0.0
    for hs in itertools.product(range(k), repeat=T):
        for bs in itertools.product((0, 1), repeat=T - 1):
            if any(b == 0 and hs[t + 1] != hs[t] for t, b in enumerate(bs)):
                continue
            p = eta[0, hs[0]] * pi[0, hs[0]]
            for t, b in enumerate(bs):
                h, h2 = hs[t], hs[t + 1]
                p *= (psi[t + 1, h] * eta[t + 1, h2] if b else 1.0 - psi[t + 1, h]) * pi[t + 1, h2]
            total += p
            for t in range(T):
                option[t, hs[t]] += p
            for t, b in enumerate(bs):
                if b:
                    ended[t + 1, hs[t]] += p
    return option / total, ended / total, float(np.log(total))


def test_forward_backward_matches_brute_force_marginals() -> None:
    rng = np.random.default_rng(3)
    T, k = 5, 3
    pi = rng.uniform(0.05, 1.0, (T, k))
    psi = rng.uniform(0.05, 0.95, (T, k))
    eta = rng.dirichlet(np.ones(k), T)
    post = forward_backward(pi[None], psi[None], eta[None])
    option, ended, log_lik = brute_force(pi, psi, eta)
    np.testing.assert_allclose(post.option[0], option, atol=1e-10)
    np.testing.assert_allclose(post.ended[0], ended, atol=1e-10)
    assert post.log_likelihood == pytest.approx(log_lik, abs=1e-10)
    # the meta-control's choices and the options that carried on account for every option at every step
    stayed = post.option[0, :-1] - post.ended[0, 1:]
    np.testing.assert_allclose(post.chosen[0, 1:] + stayed, post.option[0, 1:], atol=1e-10)


def planted(seed: int, n: int = 8, T: int = 200) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two sub-policies over 4 actions on a random 2-D state: option 0 picks 0 or 1 by the sign of x,
    option 1 picks 2 or 3 by the sign of y, each 90% of the time; an option ends with probability 0.05."""
    rng = np.random.default_rng(seed)
    states = rng.uniform(-1, 1, (n, T, 2))
    options = np.zeros((n, T), dtype=np.int64)
    actions = np.zeros((n, T), dtype=np.int64)
    for i in range(n):
        h = int(rng.integers(2))
        for t in range(T):
            if t and rng.random() < 0.05:
                h = int(rng.integers(2))
            x, y = states[i, t]
            intended = (0 if x > 0 else 1) if h == 0 else (2 if y > 0 else 3)
            actions[i, t] = intended if rng.random() < 0.9 else int(rng.integers(4))
            options[i, t] = h
    return states, actions, options


def test_ddo_recovers_two_planted_options() -> None:
    states, actions, truth = planted(seed=0)
    torch.manual_seed(0)
    level = OptionLevel(2, 4, DDOConfig(n_options=2, iterations=12, gradient_steps=30))
    history = level.fit(states, actions)
    assert history[-1] > history[0]
    found = segmentation(level, states, actions)
    agreement = max(np.mean(found == truth), np.mean(found == 1 - truth))  # options are found up to naming
    assert agreement >= 0.9
