"""Deep Discovery of Options (thesis §2.2-2.3): Expectation-Gradient over an Abstract-HMM of options.

The generative model of one level: at t = 0 the meta-control eta(h | s_0) picks option h; option h emits
action a_t ~ pi_h(. | s_t); at each next state the active option ends with probability psi_h(s_{t+1}),
and if it ends the meta-control picks the next option (possibly the same one). Only states and actions are
seen, so the option and its termination are latent. The log-likelihood's gradient equals the gradient of
the expected complete-data log-likelihood under the posterior over (option, termination), so each
iteration runs forward-backward for those marginals (E) and then takes gradient steps on the weighted
log-likelihoods of the three policies (G). A second level is the same fit with the first level's most
likely option at each step as its "action".

Policies are MLPs with one tanh hidden layer of two units, as in the thesis: weak enough that one option
cannot imitate the whole supervisor, so the likelihood rewards splitting the behaviour into options.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import nn

MetaControl = Literal["uniform", "mlp"]


@dataclass(frozen=True)
class Posterior:
    """Marginals of the latent option process of N equal-length trajectories, all [N, T, K].

    ``option[n, t, h]`` = P(h_t = h); ``ended[n, t, h]`` = P(h_{t-1} = h and it ended at t) (zero at t = 0);
    ``chosen[n, t, h]`` = P(the meta-control chose h at t) (= ``option`` at t = 0).
    """

    option: np.ndarray
    ended: np.ndarray
    chosen: np.ndarray
    log_likelihood: float


def forward_backward(pi: np.ndarray, psi: np.ndarray, eta: np.ndarray) -> Posterior:
    """The scaled forward-backward pass of the option HMM.

    pi[n, t, h]: pi_h(a_t | s_t) of the observed action; psi[n, t, h]: psi_h(s_t) (its t = 0 slice is
    unused); eta[n, t, h]: eta(h | s_t). Scaling each forward message to sum 1 keeps 1000-step
    trajectories in floating point; the scales' logs sum to the log-likelihood.
    """
    pi, psi, eta = (np.asarray(x, dtype=np.float64) for x in (pi, psi, eta))
    n, T, k = pi.shape
    alpha = np.zeros((n, T, k))
    scale = np.zeros((n, T))
    switch = np.zeros((n, T))  # P(the option active at t-1 ended at t | a_0..a_{t-1}), scaled
    a0 = eta[:, 0] * pi[:, 0]
    scale[:, 0] = a0.sum(-1)
    alpha[:, 0] = a0 / scale[:, 0, None]
    for t in range(1, T):
        switch[:, t] = (alpha[:, t - 1] * psi[:, t]).sum(-1)
        a = (switch[:, t, None] * eta[:, t] + alpha[:, t - 1] * (1.0 - psi[:, t])) * pi[:, t]
        scale[:, t] = a.sum(-1)
        alpha[:, t] = a / scale[:, t, None]
    beta = np.ones((n, T, k))
    ended = np.zeros((n, T, k))
    chosen = np.zeros((n, T, k))
    for t in range(T - 2, -1, -1):
        nxt = pi[:, t + 1] * beta[:, t + 1]
        rechoose = (eta[:, t + 1] * nxt).sum(-1, keepdims=True)
        c = scale[:, t + 1, None]
        beta[:, t] = ((1.0 - psi[:, t + 1]) * nxt + psi[:, t + 1] * rechoose) / c
        ended[:, t + 1] = alpha[:, t] * psi[:, t + 1] * rechoose / c
        chosen[:, t + 1] = switch[:, t + 1, None] * eta[:, t + 1] * nxt / c
    option = alpha * beta
    chosen[:, 0] = option[:, 0]
    return Posterior(option, ended, chosen, float(np.log(scale).sum()))


class OptionMLPs(nn.Module):
    """K independent MLPs (in -> tanh hidden -> out) evaluated together: [M, in] -> [M, K, out]."""

    def __init__(self, k: int, n_in: int, n_out: int, hidden: int = 2) -> None:
        super().__init__()
        self.w1 = nn.Parameter(torch.randn(k, n_in, hidden) / np.sqrt(n_in))
        self.b1 = nn.Parameter(0.5 * torch.randn(k, hidden))
        self.w2 = nn.Parameter(torch.randn(k, hidden, n_out))
        self.b2 = nn.Parameter(0.5 * torch.randn(k, n_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.tanh(torch.einsum("mi,kih->mkh", x, self.w1) + self.b1)
        return torch.einsum("mkh,kho->mko", h, self.w2) + self.b2


@dataclass(frozen=True)
class DDOConfig:
    n_options: int = 4
    meta: MetaControl = "uniform"
    hidden: int = 2
    iterations: int = 30  # E-steps
    gradient_steps: int = 40  # Adam steps on the weighted log-likelihoods after each E-step
    learning_rate: float = 0.05
    initial_termination: float = 0.1


class OptionLevel(nn.Module):
    """One level of options over a discrete action set: control, termination and meta-control policies."""

    def __init__(self, n_in: int, n_actions: int, config: DDOConfig) -> None:
        super().__init__()
        k = config.n_options
        self.config = config
        self.n_actions = n_actions
        self.control = OptionMLPs(k, n_in, n_actions, config.hidden)
        self.termination = OptionMLPs(k, n_in, 1, config.hidden)
        with torch.no_grad():  # start with options that last about 1 / initial_termination steps
            p = config.initial_termination
            self.termination.b2.fill_(float(np.log(p / (1 - p))))
        self.meta = OptionMLPs(1, n_in, k, config.hidden) if config.meta == "mlp" else None

    @property
    def n_options(self) -> int:
        return self.config.n_options

    def log_control(self, x: torch.Tensor) -> torch.Tensor:
        """log pi_h(a | s): [M, K, A]."""
        return torch.log_softmax(self.control(x), dim=-1)

    def termination_logit(self, x: torch.Tensor) -> torch.Tensor:
        """logit psi_h(s): [M, K]."""
        return self.termination(x).squeeze(-1)

    def log_meta(self, x: torch.Tensor) -> torch.Tensor:
        """log eta(h | s): [M, K]."""
        if self.meta is None:
            return torch.full((x.shape[0], self.n_options), -float(np.log(self.n_options)))
        return torch.log_softmax(self.meta(x).squeeze(1), dim=-1)

    @torch.no_grad()
    def posterior(self, states: np.ndarray, actions: np.ndarray) -> Posterior:
        """States [N, T, D] (features) and actions [N, T] -> the latent options' marginals."""
        n, T, _ = states.shape
        x = torch.as_tensor(states.reshape(n * T, -1), dtype=torch.float32)
        a = torch.as_tensor(actions.reshape(-1), dtype=torch.int64)
        pi = self.log_control(x).gather(2, a[:, None, None].expand(-1, self.n_options, 1)).squeeze(-1).exp()
        psi = torch.sigmoid(self.termination_logit(x))
        eta = self.log_meta(x).exp()
        shape = (n, T, self.n_options)
        return forward_backward(pi.reshape(shape).numpy(), psi.reshape(shape).numpy(), eta.reshape(shape).numpy())

    def expected_log_likelihood(
        self, x: torch.Tensor, a: torch.Tensor, post: Posterior, n: int, T: int
    ) -> torch.Tensor:
        """The G-step objective: each policy's log-likelihood weighted by the posterior, per step."""
        k = self.n_options
        w_option = torch.as_tensor(post.option.reshape(n * T, k), dtype=torch.float32)
        ended = torch.as_tensor(post.ended, dtype=torch.float32)
        stayed = torch.as_tensor(post.option, dtype=torch.float32)[:, :-1] - ended[:, 1:]
        w_chosen = torch.as_tensor(post.chosen.reshape(n * T, k), dtype=torch.float32)
        log_pi = self.log_control(x).gather(2, a[:, None, None].expand(-1, k, 1)).squeeze(-1)
        logit = self.termination_logit(x).reshape(n, T, k)[:, 1:]
        log_end, log_stay = nn.functional.logsigmoid(logit), nn.functional.logsigmoid(-logit)
        total = (w_option * log_pi).sum() + (ended[:, 1:] * log_end + stayed * log_stay).sum()
        if self.meta is not None:
            total = total + (w_chosen * self.log_meta(x)).sum()
        return total / (n * T)

    def fit(self, states: np.ndarray, actions: np.ndarray) -> list[float]:
        """Expectation-Gradient; returns the log-likelihood per step after each E-step."""
        n, T, _ = states.shape
        x = torch.as_tensor(states.reshape(n * T, -1), dtype=torch.float32)
        a = torch.as_tensor(actions.reshape(-1), dtype=torch.int64)
        optimizer = torch.optim.Adam(self.parameters(), lr=self.config.learning_rate)
        history = []
        for _ in range(self.config.iterations):
            post = self.posterior(states, actions)
            history.append(post.log_likelihood / (n * T))
            for _ in range(self.config.gradient_steps):
                loss = -self.expected_log_likelihood(x, a, post, n, T)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
        history.append(self.posterior(states, actions).log_likelihood / (n * T))
        return history


def segmentation(level: OptionLevel, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The most likely option at each step: [N, T]."""
    return level.posterior(states, actions).option.argmax(-1)


@dataclass
class Hierarchy:
    """Levels of options, lowest first; level l > 0 acts by choosing a level l-1 option."""

    levels: list[OptionLevel]


def fit_hierarchy(
    states: np.ndarray, actions: np.ndarray, n_actions: int, depth: int, config: DDOConfig, seed: int = 0
) -> Hierarchy:
    """DDO level by level: each higher level is fitted to the level below's segmentation of the same data."""
    levels: list[OptionLevel] = []
    labels, n_labels = actions, n_actions
    for depth_index in range(depth):
        torch.manual_seed(seed + depth_index)
        level = OptionLevel(states.shape[-1], n_labels, config)
        level.fit(states, labels)
        levels.append(level)
        labels, n_labels = segmentation(level, states, labels), config.n_options
    return Hierarchy(levels)
