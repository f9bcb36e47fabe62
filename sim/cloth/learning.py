"""DQN tensioning policies: the shared core's online `learn()` on the cloth env, uninitialised or from the prior.

The thesis fine-tuned a TRPO policy; we train the project's one DQN (`rl.DQN.learn`, the loop the join
optimizer's env runs too), so this module only says what the cloth learner sees and how it starts:

* the env is `ClothEnv` with its rewards scaled by ``REWARD_SCALE`` and, through `rl.ActionSubset`, only
  the 1 + 4 x arms actions in which at most one arm moves (hold, or one arm's +-x/+-y): four arms give 17
  candidates, not 625, and every step still moves whichever arm matters most;
* the learning curve is an `rl.EvalCallback` on ``eval_episodes`` held-out sheets (greedy; its return is
  minus the mean error), which also keeps the weights of its best point: the policy returned is the one that
  cut the held-out sheets best (model selection on sheets no evaluation uses). A later point replaces the
  kept one only if its error is ``min_improvement`` (2%) lower: on one sheet, a fine-tuned policy that won
  by the sheet's noise was kept and then lost to its own starting point on the evaluation sheets (deep
  star, in a trial with extra observation features since dropped: 235.7 against 257.6 mm^2 on the curve
  sheet, 25.3% against 31.3% over no tension on 3 others);
* initialisation from the analytic policy (Q pre-training on its rollouts): the analytic plan is rolled out
  (once exactly, then with ``demo_epsilon`` random moves for coverage) through `rl.episode`; those episodes
  become `rl.margin_targets` (DQfD's large margin) for ``pretrain_steps`` updates before the network acts,
  and pre-fill the fine-tuning learner's replay buffer (`DQN.remember`); fine-tuning starts at a low
  epsilon and a lower learning rate and keeps the margin targets in every update phase.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TransformReward

from rlqopt.rl import (
    DQN,
    ActionSubset,
    Choice,
    Chooser,
    DQNConfig,
    EvalCallback,
    LinearSchedule,
    MLPConfig,
    QPolicy,
    choice,
    configure_torch_threads,
    episode,
    greedy_chooser,
    margin_targets,
    policy_for,
)
from rlqopt.rl.env import ACTION_MASK
from rlqopt.sim.cloth.env import ClothConfig, ClothEnv, encode_action
from rlqopt.sim.cloth.policies import Analytic, Policy

REWARD_SCALE = 0.05  # errors are tens to hundreds of mm^2; the Huber loss and Adam prefer targets near 1
EVAL_SEED = 10_000  # the learning curve's held-out sheet, apart from every training and evaluation seed


def candidate_actions(arms: int) -> list[int]:
    """The product actions with at most one arm moving: hold first, then arm by arm its four moves."""
    actions = [0]
    for arm in range(arms):
        for move in range(1, 5):
            moves = [0] * arms
            moves[arm] = move
            actions.append(encode_action(moves))
    return actions


def learner_env(config: ClothConfig) -> gym.Env[Any, Any]:
    """The cloth env as the learner sees it: scaled rewards, single-arm moves."""
    scaled = TransformReward(ClothEnv(config), lambda r: REWARD_SCALE * float(r))
    return ActionSubset(scaled, candidate_actions(config.arms))


@dataclass(frozen=True)
class LearnConfig:
    episodes: int = 100
    gamma: float = 0.9  # horizon ~10 steps: an offset's cost shows within a few steps of the move
    learning_rate: float = 1e-3
    batch_size: int = 64
    train_freq: int = 2
    learning_starts: int = 400
    target_update_interval: int = 200  # gradient steps
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    explore_fraction: float = 0.2  # of all steps, over which epsilon falls
    hidden: tuple[int, ...] = (64, 64)
    eval_every: int = 5  # episodes between greedy evaluations (the learning curve)
    # analytic initialisation
    demo_episodes: int = 4
    demo_epsilon: float = 0.3
    margin: float = 0.05  # in scaled reward units: how much worse a non-demonstrated action is taken to be
    pretrain_steps: int = 1500  # 500 did not reproduce the analytic policy on contours 9 and 13
    finetune_epsilon: float = 0.1
    finetune_learning_rate: float = 1e-4
    finetune_margin_updates: bool = True  # keep the margin targets in every fine-tuning update phase
    eval_episodes: int = 2  # held-out sheets per curve point: model selection averages them
    min_improvement: float = 0.02  # a later curve point replaces the kept one only if its error is 2% lower
    buffer: int = 100_000

    def dqn(self, steps: int, pretrained: bool = False) -> DQNConfig:
        """`learn()`'s settings for ``steps`` env steps; a pre-trained network fine-tunes gently from step one
        (its buffer is pre-filled, so no ``learning_starts``)."""
        eps = self.finetune_epsilon if pretrained else self.epsilon_start
        return DQNConfig(
            gamma=self.gamma, learning_rate=self.finetune_learning_rate if pretrained else self.learning_rate,
            batch_size=self.batch_size, target_update_interval=self.target_update_interval, buffer_size=self.buffer,
            learning_starts=0 if pretrained else self.learning_starts, train_freq=self.train_freq,
            exploration=LinearSchedule(eps, min(self.epsilon_end, eps), max(1, int(self.explore_fraction * steps))),
        )  # fmt: skip


@dataclass
class CurvePoint:
    episode: int
    error: float
    seconds: float  # training wall time (pre-training included), evaluations excluded


@dataclass
class Learned:
    policy: QPolicy  # with the weights of the curve's best point (`kept`)
    curve: list[CurvePoint] = field(default_factory=list)
    kept: int = 0  # the episode whose weights were kept: the lowest error on the held-out sheet


class Greedy:
    """A trained Q-network acting greedily over the single-arm moves, on the observation alone."""

    def __init__(self, policy: QPolicy, arms: int) -> None:
        self.choose = greedy_chooser(policy)
        self.info = {ACTION_MASK: np.isin(np.arange(5**arms), candidate_actions(arms))}

    def reset(self, env: ClothEnv) -> None:
        pass

    def act(self, env: ClothEnv, observation: np.ndarray) -> int:
        c = choice(observation, self.info, env.action_space)
        return int(c.actions[self.choose(c)])


def demonstrator(prior: Policy, env: ClothEnv, noise: float, rng: np.random.Generator) -> Chooser:
    """``prior`` as an `rl` chooser on ``env``'s candidates, with ``noise`` random moves; a move outside the
    candidates (several arms at once) becomes hold. The prior is reset at each episode's first step."""

    def choose(c: Choice) -> int:
        if env.t == 0:
            prior.reset(env)
        if rng.random() < noise:
            return int(rng.integers(len(c.actions)))
        rows = np.flatnonzero(c.actions == prior.act(env, c.state))
        return int(rows[0]) if rows.size else int(np.flatnonzero(c.actions == 0)[0])

    return choose


def train(
    config: ClothConfig, learn: LearnConfig, seed: int, init_from_analytic: bool = False, eval_seed: int = EVAL_SEED
) -> Learned:
    """Train a DQN tensioning policy for one contour; its curve is the greedy error every ``eval_every`` episodes."""
    configure_torch_threads(1)
    env = learner_env(config)
    policy = policy_for(env, MLPConfig(hidden=learn.hidden), seed=seed)
    steps = learn.episodes * config.steps
    every = learn.eval_every * config.steps
    curve = EvalCallback(learner_env(config), every, learn.eval_episodes, eval_seed, initial=True, keep_best=True,
                         min_improvement=learn.min_improvement)  # fmt: skip
    demonstrations, algo = None, DQN(policy, learn.dqn(steps))
    start = time.perf_counter()  # the clock counts demonstrations, pre-training and training, not set-up
    if init_from_analytic:
        rng = np.random.default_rng(seed)
        cloth = env.unwrapped
        assert isinstance(cloth, ClothEnv)
        demos = [
            episode(env, demonstrator(Analytic(), cloth, 0.0 if n == 0 else learn.demo_epsilon, rng), seed * 1000 + n)
            for n in range(learn.demo_episodes)
        ]
        demonstrations = margin_targets(demos, learn.gamma, learn.margin)
        algo.train(demonstrations, learn.pretrain_steps, rng)
        policy.sync_target()
        algo = DQN(policy, learn.dqn(steps, pretrained=True))
        for t in (t for demo in demos for t in demo):
            algo.remember(t)
    before = time.perf_counter() - start
    kept_targets = demonstrations if learn.finetune_margin_updates else None
    algo.learn(env, steps, curve, seed=seed * 1000 + 100, demonstrations=kept_targets)
    points = [
        CurvePoint(e.step // config.steps, -e.mean_return / REWARD_SCALE, before + e.seconds) for e in curve.history
    ]
    assert curve.best is not None and curve.best_weights is not None
    policy.q_net.load_state_dict(curve.best_weights)  # the best greedy policy on the held-out sheet
    return Learned(policy, points, kept=curve.best.step // config.steps)
