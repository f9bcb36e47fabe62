"""Gymnasium environments as the Q(s, a) core sees them, and the one loop that steps them.

The core scores (state, candidate) feature pairs, so every environment is read as a state vector
and a matrix of candidate actions (`Choice`). Two shapes of environment are understood:

* **Candidate observations** (variable action sets whose actions have features: join ordering).
  ``obs`` is a dict with ``obs["state"]`` ([S] float32) and ``obs["candidates"]`` ([K, A] float32,
  K varying per state; declared as ``Sequence(Box((A,)), stack=True)``), and action k means row k.
  The action space is ``Discrete(K_max)``; ``info["action_mask"]`` may mark the first K as legal.
* **Fixed discrete actions** (``spaces.Discrete(n)`` over an array observation: the simulators).
  The candidates are one-hot actions (``one_hot_actions``), so Q(s, a) is the MLP over
  [obs, one_hot(a)]; ``info["action_mask"]`` (bool [n]), when present, keeps only the legal ones.

`ActionSubset` wraps a ``Discrete`` env so the learner sees only some of its actions (through the mask).

`transitions` is the loop: reset, step on what ``choose`` picks, yield each `Transition`, reset when
an episode ends. `rl.dqn.DQN.learn`, `evaluate` and the optimizer's sampling walks all run it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from copy import deepcopy
from dataclasses import dataclass, field
from itertools import islice
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from rlqopt.rl.network import MLPConfig, QNetworkSpec
from rlqopt.rl.policy import QPolicy

STATE, CANDIDATES, ACTION_MASK = "state", "candidates", "action_mask"


@dataclass(frozen=True)
class Choice:
    """One state as the network sees it: its vector, its candidates' rows, and the env action of each row."""

    state: np.ndarray  # [S] float32
    candidates: np.ndarray  # [K, A] float32
    actions: np.ndarray  # [K] int64
    info: dict[str, Any] = field(default_factory=dict)  # the env's info that came with the observation

    def state_actions(self) -> np.ndarray:
        """[K, S + A]: the network's input for every candidate (what the replay buffer stores)."""
        return np.concatenate(
            [np.broadcast_to(self.state, (len(self.candidates), len(self.state))), self.candidates], 1
        )


def choice(obs: Any, info: dict[str, Any], action_space: gym.Space[Any]) -> Choice:
    """Read an observation (and its info's action mask) as a `Choice`."""
    if isinstance(obs, dict) and CANDIDATES in obs:
        candidates = np.asarray(obs[CANDIDATES], dtype=np.float32)
        return Choice(np.asarray(obs[STATE], np.float32), candidates, np.arange(len(candidates), dtype=np.int64), info)
    if not isinstance(action_space, spaces.Discrete):
        raise TypeError(f"rl reads Discrete action spaces or candidate observations, not {action_space}")
    n = int(action_space.n)
    mask = np.asarray(info.get(ACTION_MASK, np.ones(n, dtype=bool)), dtype=bool)
    legal = np.flatnonzero(mask)
    state = np.asarray(obs, dtype=np.float32).reshape(-1)
    rows = np.zeros((len(legal), n), dtype=np.float32)  # one-hot rows of the legal actions (no n x n eye per step)
    rows[np.arange(len(legal)), legal] = 1.0
    return Choice(state, rows, legal + int(action_space.start), info)


class ActionSubset(gym.Wrapper[Any, Any, Any, Any]):
    """Offer the learner only ``actions`` of a ``Discrete`` env, through ``info["action_mask"]``.

    For product action spaces too large to explore (several arms, 5^arms joint moves) where a small
    subset suffices; the env itself still accepts every action (baselines may use them), and a mask
    the env already gives is intersected, not replaced.
    """

    def __init__(self, env: gym.Env[Any, Any], actions: Sequence[int]) -> None:
        super().__init__(env)
        space = env.action_space
        if not isinstance(space, spaces.Discrete):
            raise TypeError(f"ActionSubset needs a Discrete action space, not {space}")
        index = np.asarray(actions, dtype=np.int64) - int(space.start)
        if index.size == 0 or index.min() < 0 or index.max() >= int(space.n):
            raise ValueError(f"ActionSubset: actions {list(actions)} are not all in {space}")
        self.mask = np.zeros(int(space.n), dtype=bool)
        self.mask[index] = True

    def _masked(self, info: dict[str, Any]) -> dict[str, Any]:
        inner = np.asarray(info.get(ACTION_MASK, self.mask), dtype=bool)
        return {**info, ACTION_MASK: inner & self.mask}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._masked(info)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._masked(info)


def network_dims(env: gym.Env[Any, Any]) -> tuple[int, int]:
    """(state_dim, action_dim) of the Q-network for ``env``, from its declared spaces."""
    obs_space = env.observation_space
    if isinstance(obs_space, spaces.Dict) and CANDIDATES in obs_space.spaces:
        state, cands = obs_space[STATE], obs_space[CANDIDATES]
        if not isinstance(state, spaces.Box) or not isinstance(cands, spaces.Sequence):
            raise TypeError("a candidate observation needs a Box 'state' and a Sequence(Box) 'candidates'")
        feature = cands.feature_space
        if not isinstance(feature, spaces.Box):
            raise TypeError(f"candidate rows must be a Box space, got {feature}")
        return int(np.prod(state.shape)), int(np.prod(feature.shape))
    if isinstance(obs_space, spaces.Box) and isinstance(env.action_space, spaces.Discrete):
        return int(np.prod(obs_space.shape)), int(env.action_space.n)
    raise TypeError(f"rl needs a Box observation with Discrete actions, or a candidate observation; got {obs_space}")


def policy_for(env: gym.Env[Any, Any], mlp: MLPConfig | None = None, seed: int = 0) -> QPolicy:
    """A fresh return-maximising Q(s, a) policy shaped for ``env``'s spaces (what `DQN.learn` trains)."""
    state_dim, action_dim = network_dims(env)
    return QPolicy(QNetworkSpec(state_dim, action_dim, mlp or MLPConfig()), sense="max", seed=seed)


@dataclass(frozen=True)
class Transition:
    """One step: the state it left (``before``), the row taken, what the env answered, and the state reached.

    ``terminated`` ends the episode in a true terminal state (its value is 0: the TD target does not
    bootstrap); ``truncated`` cuts it off (a time limit) in a state that has a value (it does).
    """

    before: Choice
    row: int
    reward: float
    after: Choice
    terminated: bool
    truncated: bool
    info: dict[str, Any]

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


Chooser = Callable[[Choice], int]  # a state's candidates -> the row to take


def transitions(
    env: gym.Env[Any, Any], choose: Chooser, seed: int | None = None, options: dict[str, Any] | None = None
) -> Iterator[Transition]:
    """Step ``env`` forever on ``choose``'s picks, resetting (with ``options``) after every episode.

    Only the first reset gets ``seed``: later ones continue the env's own generator, as Gymnasium intends.
    """
    obs, info = env.reset(seed=seed, options=options)
    current = choice(obs, info, env.action_space)
    while True:
        if len(current.actions) == 0:
            raise ValueError("the environment offers no legal action in a state that has not ended")
        row = choose(current)
        obs, reward, terminated, truncated, info = env.step(int(current.actions[row]))
        after = choice(obs, info, env.action_space)
        yield Transition(current, row, float(reward), after, bool(terminated), bool(truncated), info)
        if terminated or truncated:
            obs, info = env.reset(options=options)
            after = choice(obs, info, env.action_space)
        current = after


def episode(
    env: gym.Env[Any, Any], choose: Chooser, seed: int | None = None, options: dict[str, Any] | None = None
) -> list[Transition]:
    """One episode of `transitions`."""
    out: list[Transition] = []
    for t in transitions(env, choose, seed, options):
        out.append(t)
        if t.done:
            return out
    raise AssertionError("unreachable: transitions() never ends")


@dataclass(frozen=True)
class EpisodeStats:
    """What a finished episode is summed up as; `DQN.learn` hands one to every callback."""

    episode: int  # 0-based count of episodes finished in this run
    step: int  # environment steps taken when it ended (all episodes)
    episode_return: float  # undiscounted sum of rewards
    length: int
    terminated: bool  # False: truncated
    epsilon: float = 0.0  # the exploration rate at its last step
    loss: float = float("nan")  # mean TD loss of the updates made during it (nan: none yet)


def greedy_chooser(policy: QPolicy) -> Chooser:
    """The policy's best row (argmax or argmin by its sense)."""

    def choose(c: Choice) -> int:
        return policy.greedy(torch.from_numpy(c.state), torch.from_numpy(c.candidates))

    return choose


def evaluate(
    env: gym.Env[Any, Any], policy: QPolicy, episodes: int, seed: int | None = None, max_steps: int = 100_000
) -> list[EpisodeStats]:
    """``episodes`` greedy episodes; ``max_steps`` guards against a greedy policy that never ends one."""
    out: list[EpisodeStats] = []
    total, length = 0.0, 0
    for step, t in enumerate(islice(transitions(env, greedy_chooser(policy), seed), max_steps)):
        total, length = total + t.reward, length + 1
        if t.done:
            out.append(EpisodeStats(len(out), step + 1, total, length, t.terminated))
            total, length = 0.0, 0
            if len(out) == episodes:
                return out
    raise RuntimeError(f"evaluation ran {max_steps} steps without finishing {episodes} episodes")


def check_candidate_env(env: gym.Env[Any, Any], seed: int = 0, episodes: int = 2) -> None:
    """Gymnasium's API checks for an env whose legal actions change per state.

    `gymnasium.utils.env_checker.check_env` steps on ``action_space.sample()``, which in a state with
    fewer candidates than ``K_max`` is an illegal action, so it cannot check such an env past its first
    states. This runs its reset checks as they are and its step checks on legal actions instead.
    """
    from gymnasium.utils import env_checker as ec
    from gymnasium.utils.env_checker import data_equivalence
    from gymnasium.utils.passive_env_checker import data_shares_objects, env_reset_passive_checker

    ec.check_reset_return_type(env)
    ec.check_reset_seed_determinism(env)
    ec.check_reset_options(env)
    env_reset_passive_checker(env)
    first: list[tuple[Any, float, bool]] = []
    for run in range(2):  # the same seed and the same (random, legal) actions twice: the same episodes
        rng = np.random.default_rng(seed)
        returned: list[Any] = []
        obs, info = env.reset(seed=seed)
        returned += [obs, info]
        trace: list[tuple[Any, float, bool]] = [(deepcopy(obs), 0.0, False)]
        for _ in range(episodes):
            done = False
            while not done:
                c = choice(obs, info, env.action_space)
                assert len(c.actions), "no legal action in a state that has not ended"
                action = int(c.actions[int(rng.integers(len(c.actions)))])
                assert env.action_space.contains(action), f"legal action {action} outside {env.action_space}"
                result = env.step(action)
                assert len(result) == 5, "step must return (obs, reward, terminated, truncated, info)"
                obs, reward, terminated, truncated, info = result
                assert obs in env.observation_space, f"step's observation is outside {env.observation_space}"
                assert isinstance(reward, (int, float, np.floating)) and np.isfinite(reward), reward
                assert isinstance(terminated, bool) and isinstance(truncated, bool), (terminated, truncated)
                assert isinstance(info, dict)
                returned += [obs, info]
                trace.append((deepcopy(obs), float(reward), terminated))
                done = terminated or truncated
            obs, info = env.reset()
            returned += [obs, info]
            trace.append((deepcopy(obs), 0.0, False))
        if run == 0:
            first = trace
        else:
            assert len(trace) == len(first), "the same seed and actions gave episodes of other lengths"
            for (obs_a, r_a, t_a), (obs_b, r_b, t_b) in zip(first, trace, strict=True):
                assert data_equivalence(obs_a, obs_b) and (r_a, t_a) == (r_b, t_b), "same seed, other steps"
        for i, a in enumerate(returned):
            for b in returned[i + 1 :]:
                assert not data_shares_objects(a, b), "two observations or infos share an object"
