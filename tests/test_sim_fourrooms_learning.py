"""Whether a Four Rooms learning curve shows learning: the references it is judged against, a primitive DQN
that beats a random walk in one room, and a bench goal that a baseline at chance cannot meet."""

from __future__ import annotations

import numpy as np

from rlqopt.bench.sim_ddo import goal_verdict
from rlqopt.sim.options.dqn_options import OptionsDQNConfig, learn
from rlqopt.sim.options.experiment import references
from rlqopt.sim.options.fourrooms import ROOM_CELLS, FourRoomsEnv, q_features


def test_one_room_keeps_the_agent_and_its_apples_in_that_room() -> None:
    env = FourRoomsEnv(horizon=30, rooms=(2,))
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        assert (int(obs[0]), int(obs[1])) in ROOM_CELLS[2] and (int(obs[2]), int(obs[3])) in ROOM_CELLS[2]


def test_references_order_chance_below_the_noisy_and_the_clean_supervisor() -> None:
    refs = references(horizon=50, epsilon=0.2, episodes=30)
    assert refs.random < 0.5 < refs.supervisor_epsilon < refs.supervisor


def test_a_primitive_dqn_beats_a_random_walk_in_one_room() -> None:
    env = FourRoomsEnv(horizon=50, rooms=(0,))
    returns = learn(env, q_features, OptionsDQNConfig(episodes=250), seed=0).returns
    chance = references(horizon=50, epsilon=0.2, episodes=100, seed=1, rooms=(0,)).random
    assert np.mean(returns[:50]) < 2 * chance  # it starts near chance ...
    assert np.mean(returns[-50:]) > 2 * chance  # ... and learns


def test_the_goal_is_not_met_by_a_baseline_that_stayed_at_chance() -> None:
    assert "not decidable" in goal_verdict(h2u_at=1.0, a_final=0.11, a_low=0.05, random=0.15)
    assert "**met**" in goal_verdict(h2u_at=1.0, a_final=0.9, a_low=0.7, random=0.15)
    assert "**not met**" in goal_verdict(h2u_at=0.5, a_final=0.9, a_low=0.7, random=0.15)
