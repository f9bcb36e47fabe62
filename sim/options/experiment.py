"""One trial of the thesis' Fig. 2.23 experiment: DQN with atomic actions (A) against DQN whose actions
are augmented by DDO options (H1u, H2u: one or two levels, uniform meta-control; H1s, H2s: MLP
meta-control), with options discovered from the supervisor's demonstrations ("supervised") or from a
partially trained atomic agent's greedy trajectories ("exploration").

A one-level variant is the first level of the two-level fit with the same meta-control (DDO fits the
levels bottom-up, so that level is exactly what a one-level fit would give), which halves the fitting.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from rlqopt.sim.options.ddo import DDOConfig, Hierarchy, MetaControl, fit_hierarchy
from rlqopt.sim.options.dqn_options import OptionsDQNConfig, greedy_demonstrations, learn
from rlqopt.sim.options.fourrooms import FourRoomsEnv, Supervisor, coordinate_features, demonstrate, q_features
from rlqopt.sim.options.hierarchy import OptionsWrapper

Setting = Literal["supervised", "exploration"]
OPTION_METHODS = ("H1u", "H2u", "H1s", "H2s")


@dataclass(frozen=True)
class TrialConfig:
    horizon: int = 100  # steps per DQN episode
    atomic_episodes: int = 5000
    option_episodes: int = 5000
    demonstrations: int = 50
    demonstration_length: int = 1000
    exploration_episodes: int = 2000  # atomic training before the exploration setting's discovery
    ddo: DDOConfig = field(default_factory=DDOConfig)
    dqn: OptionsDQNConfig = field(default_factory=OptionsDQNConfig)
    max_option_duration: int = 50


@dataclass(frozen=True)
class References:
    """Apples per episode of fixed policies at a learner's horizon: the floor a learner starts from (a uniformly
    random walk) and the ceiling (the value-iteration supervisor, alone and with the learner's epsilon of
    random moves, which bounds what an epsilon-greedy learning curve can show). A learner whose curve stays
    at the floor has not learned, and no comparison against it says anything."""

    random: float
    supervisor: float
    supervisor_epsilon: float


def references(
    horizon: int, epsilon: float, episodes: int = 200, seed: int = 0, rooms: tuple[int, ...] = (0, 1, 2, 3)
) -> References:
    supervisor = Supervisor.solve()
    rng = np.random.default_rng(seed)

    def mean_return(explore: float) -> float:
        env, total = FourRoomsEnv(horizon, rooms=rooms), 0.0
        for episode in range(episodes):
            obs, _ = env.reset(seed=seed + episode)
            for _ in range(horizon):
                action = int(rng.integers(4)) if rng.random() < explore else supervisor.act(obs)
                obs, reward, *_ = env.step(action)
                total += float(reward)
        return total / episodes

    return References(mean_return(1.0), mean_return(0.0), mean_return(epsilon))


def _features(observations: np.ndarray) -> np.ndarray:
    n, T = observations.shape[:2]
    return np.stack([coordinate_features(o) for o in observations.reshape(n * T, -1)]).reshape(n, T, -1)


def discover(observations: np.ndarray, actions: np.ndarray, cfg: TrialConfig, seed: int) -> dict[str, Hierarchy]:
    """The four option sets from one data set: {H1u, H2u, H1s, H2s}."""
    x = _features(observations)
    found: dict[str, Hierarchy] = {}
    metas: tuple[tuple[MetaControl, str], ...] = (("uniform", "u"), ("mlp", "s"))
    for meta, tag in metas:
        two = fit_hierarchy(x, actions, 4, 2, replace(cfg.ddo, meta=meta), seed=seed)
        found[f"H2{tag}"] = two
        found[f"H1{tag}"] = Hierarchy(two.levels[:1])
    return found


def run_trial(
    seed: int,
    cfg: TrialConfig,
    settings: tuple[Setting, ...] = ("supervised", "exploration"),
    progress: Callable[[str], None] | None = None,
) -> dict[tuple[str, str], list[float]]:
    """Per-episode rewards of every (setting, method) in one seeded trial. A is trained once: its
    snapshot after `exploration_episodes` is the partially trained agent of the exploration setting,
    and its curve is reported under both settings."""
    say = progress or (lambda _m: None)
    say("A")
    atomic = learn(
        FourRoomsEnv(cfg.horizon), q_features, replace(cfg.dqn, episodes=cfg.atomic_episodes), seed,
        snapshot_at=cfg.exploration_episodes if "exploration" in settings else None,
    )  # fmt: skip
    curves: dict[tuple[str, str], list[float]] = {}
    for setting in settings:
        curves[setting, "A"] = atomic.returns
        say(f"{setting}: data")
        if setting == "supervised":
            data = demonstrate(Supervisor.solve(), cfg.demonstrations, cfg.demonstration_length, seed=seed * 1000)
            observations, actions = data.observations, data.actions
        else:
            if atomic.snapshot is None:
                raise ValueError("the exploration setting needs exploration_episodes < atomic_episodes")
            observations, actions = greedy_demonstrations(
                FourRoomsEnv(cfg.demonstration_length), atomic.snapshot, q_features,
                cfg.demonstrations, cfg.demonstration_length, seed * 1000,
            )  # fmt: skip
        say(f"{setting}: DDO")
        hierarchies = discover(observations, actions, cfg, seed)
        for method in OPTION_METHODS:
            say(f"{setting}: {method}")
            env = OptionsWrapper(
                FourRoomsEnv(cfg.horizon), hierarchies[method], coordinate_features, cfg.dqn.gamma,
                cfg.max_option_duration, seed,
            )  # fmt: skip
            curves[setting, method] = learn(
                env, q_features, replace(cfg.dqn, episodes=cfg.option_episodes), seed
            ).returns
    return curves
