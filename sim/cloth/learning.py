"""DQN tensioning policies on the shared core (`rl/`), uninitialised or initialised from the analytic prior.

The thesis fine-tuned a TRPO policy; we use the project's one DQN core instead, so the optimizer and the
simulators share a learner. The loop below is deliberately thin (epsilon-greedy acting, a replay buffer,
one `DQN.update` every ``train_freq`` steps): when this was written the core had no online ``learn()``.

Actions: with several arms the environment's action is the product of per-arm moves (5^arms). The
Q-network scores only the 1 + 4 x arms actions in which at most one arm moves (hold, or one arm's +-x/+-y),
so four arms give 17 candidates, not 625; every step still moves whichever arm matters most.

Initialisation from the analytic policy (Q pre-training on its rollouts): the analytic plan is rolled out
with ``demo_epsilon`` random moves for coverage, those transitions fill the replay buffer, and the
network takes ``pretrain_steps`` TD updates on them before it acts; fine-tuning then starts from that
network and that buffer with a low epsilon, so it begins near the prior instead of a random walk.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from rl import DQN, DQNConfig, LinearSchedule, MLPConfig, QNetworkSpec, QPolicy, ReplayBuffer, configure_torch_threads
from rl.network import pair_features
from sim.cloth.env import ClothConfig, ClothEnv, encode_action
from sim.cloth.policies import Analytic, Policy, run_episode

REWARD_SCALE = 0.05  # errors are tens to hundreds of mm^2; the Huber loss and Adam prefer targets near 1


def candidate_actions(arms: int) -> list[int]:
    """The product actions with at most one arm moving: hold first, then arm by arm its four moves."""
    actions = [0]
    for arm in range(arms):
        for move in range(1, 5):
            moves = [0] * arms
            moves[arm] = move
            actions.append(encode_action(moves))
    return actions


@dataclass(frozen=True)
class LearnConfig:
    episodes: int = 30
    gamma: float = 0.95
    learning_rate: float = 1e-3
    batch_size: int = 64
    train_freq: int = 2
    learning_starts: int = 400
    target_update_interval: int = 200
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    explore_fraction: float = 0.5  # of all steps, over which epsilon falls
    hidden: tuple[int, ...] = (64, 64)
    eval_every: int = 5  # episodes between greedy evaluations (the learning curve)
    # analytic initialisation
    demo_episodes: int = 4
    demo_epsilon: float = 0.3
    margin: float = 0.05  # in scaled reward units: how much worse a non-demonstrated action is taken to be
    pretrain_steps: int = 1500
    finetune_epsilon: float = 0.1
    finetune_learning_rate: float = 1e-4
    buffer: int = 100_000


@dataclass
class CurvePoint:
    episode: int
    error: float
    seconds: float


@dataclass
class Learned:
    policy: QPolicy
    curve: list[CurvePoint] = field(default_factory=list)


class Greedy:
    """A trained Q-network acting greedily over the candidate actions, on the observation alone."""

    def __init__(self, policy: QPolicy, arms: int) -> None:
        self.policy = policy
        self.actions = candidate_actions(arms)
        self.onehots = torch.eye(len(self.actions))

    def reset(self, env: ClothEnv) -> None:
        pass

    def act(self, env: ClothEnv, observation: np.ndarray) -> int:
        index = self.policy.greedy(torch.as_tensor(observation, dtype=torch.float32), self.onehots)
        return self.actions[index]


def _rollout(
    env: ClothEnv,
    choose: Callable[[np.ndarray], int],
    buffer: ReplayBuffer,
    onehots: torch.Tensor,
    seed: int,
    prior: Policy | None = None,
) -> list[tuple[torch.Tensor, int, float]]:
    """One episode into ``buffer``; ``choose`` maps an observation to a candidate index. Returns the
    (state, candidate index, scaled reward) trace.

    ``prior``, if given, is reset on the fresh episode first (the analytic policy plans at reset).
    """
    observation, _ = env.reset(seed=seed)
    if prior is not None:
        prior.reset(env)
    done = False
    actions = candidate_actions(env.config.arms)
    trace: list[tuple[torch.Tensor, int, float]] = []
    while not done:
        index = choose(observation)
        state = torch.as_tensor(observation, dtype=torch.float32)
        observation, reward, terminated, truncated, _ = env.step(actions[index])
        reward *= REWARD_SCALE
        done = terminated or truncated
        pair = pair_features(state, onehots)[index].numpy()
        following = None if terminated else pair_features(torch.as_tensor(observation, dtype=torch.float32), onehots)
        buffer.add(pair, reward, terminated, None if following is None else following.numpy())
        trace.append((state, index, reward))
    return trace


def _margin_targets(
    trace: list[tuple[torch.Tensor, int, float]], onehots: torch.Tensor, gamma: float, margin: float, into: ReplayBuffer
) -> None:
    """Regression targets from one demonstration: the demonstrated action is worth its discounted return to go,
    every other action ``margin`` less (a large-margin pre-training, as in DQfD, written as terminal targets
    so it goes through the core's own update)."""
    to_go = 0.0
    for state, index, reward in reversed(trace):
        to_go = reward + gamma * to_go
        pairs = pair_features(state, onehots).numpy()
        for other in range(onehots.shape[0]):
            into.add(pairs[other], to_go - (0.0 if other == index else margin), True)


def train(
    config: ClothConfig,
    learn: LearnConfig,
    seed: int,
    init_from_analytic: bool = False,
    eval_seed: int = 10_000,
    on_point: Callable[[CurvePoint], None] | None = None,
) -> Learned:
    """Train a DQN tensioning policy for one contour; its curve is the greedy error every ``eval_every`` episodes."""
    configure_torch_threads(1)
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    env = ClothEnv(config)
    actions = candidate_actions(config.arms)
    onehots = torch.eye(len(actions))
    obs_dim = env.observation_space.shape[0]  # type: ignore[index]
    spec = QNetworkSpec(state_dim=obs_dim, action_dim=len(actions), mlp=MLPConfig(hidden=learn.hidden))
    policy = QPolicy(spec, sense="max", seed=seed)
    algo = DQN(policy, DQNConfig(gamma=learn.gamma, learning_rate=learn.learning_rate, batch_size=learn.batch_size,
                                 target_update_interval=learn.target_update_interval))  # fmt: skip
    buffer = ReplayBuffer(learn.buffer, obs_dim + len(actions))
    start = time.perf_counter()
    learned = Learned(policy)

    def evaluate(episode: int) -> None:
        point = CurvePoint(episode, run_episode(env, Greedy(policy, config.arms), eval_seed).error,
                           time.perf_counter() - start)  # fmt: skip
        learned.curve.append(point)
        if on_point is not None:
            on_point(point)

    eps_start = learn.epsilon_start
    demos: ReplayBuffer | None = None
    if init_from_analytic:
        prior = Analytic()
        demos = ReplayBuffer(learn.buffer, obs_dim + len(actions))
        for n in range(learn.demo_episodes):
            noise = 0.0 if n == 0 else learn.demo_epsilon

            def demo(observation: np.ndarray, prior: Policy = prior, noise: float = noise) -> int:
                if rng.random() < noise:
                    return int(rng.integers(len(actions)))
                action = prior.act(env, observation)
                return actions.index(action) if action in actions else 0

            trace = _rollout(env, demo, buffer, onehots, seed * 1000 + n, prior)
            _margin_targets(trace, onehots, learn.gamma, learn.margin, demos)
        algo.train(demos, learn.pretrain_steps, rng)
        policy.sync_target()
        eps_start = learn.finetune_epsilon
        for group in algo.optimizer.param_groups:
            group["lr"] = learn.finetune_learning_rate
    evaluate(0)
    total = learn.episodes * config.steps
    schedule = LinearSchedule(eps_start, min(learn.epsilon_end, eps_start), max(1, int(learn.explore_fraction * total)))
    step = 0
    for episode in range(1, learn.episodes + 1):

        def explore(observation: np.ndarray) -> int:
            nonlocal step
            step += 1
            index = policy.act(torch.as_tensor(observation, dtype=torch.float32), onehots, schedule(step), rng)
            if len(buffer) >= learn.learning_starts and step % learn.train_freq == 0:
                algo.update(buffer.sample(learn.batch_size, rng))
                if demos is not None:  # keep the prior's margins in the loss while fine-tuning (DQfD)
                    algo.update(demos.sample(learn.batch_size, rng))
            return index

        _rollout(env, explore, buffer, onehots, seed * 1000 + 100 + episode)
        if episode % learn.eval_every == 0 or episode == learn.episodes:
            evaluate(episode)
    return learned
