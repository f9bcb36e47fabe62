"""Options as actions: how long the wrapper runs one, and the SMDP target its transition gets."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from rlqopt.rl import DQNConfig, MLPConfig, QNetworkSpec, QPolicy, ReplayBuffer
from rlqopt.sim.options.ddo import DDOConfig, Hierarchy, OptionLevel
from rlqopt.sim.options.dqn_options import SMDPDQN
from rlqopt.sim.options.fourrooms import FourRoomsEnv, coordinate_features
from rlqopt.sim.options.hierarchy import OptionsWrapper


def _hierarchy(end_logit: float, depth: int = 1) -> Hierarchy:
    torch.manual_seed(0)
    levels = []
    for d in range(depth):
        level = OptionLevel(4, 4, DDOConfig(n_options=4))
        with torch.no_grad():
            level.termination.w2.zero_()
            level.termination.b2.fill_(end_logit if d == depth - 1 else -50.0)
        levels.append(level)
    return Hierarchy(levels)


def test_an_option_runs_until_its_termination_fires() -> None:
    for end_logit, duration in ((50.0, 1), (-50.0, 7)):
        env = OptionsWrapper(FourRoomsEnv(horizon=100), _hierarchy(end_logit), coordinate_features, 0.9, 7)
        env.reset(seed=0)
        assert env.action_space == gym.spaces.Discrete(8)
        _, _, _, _, info = env.step(4)
        assert info["duration"] == duration
        _, _, _, _, info = env.step(0)  # an atomic action is one step
        assert info["duration"] == 1


def test_options_stop_at_the_episode_end_and_discount_their_reward() -> None:
    env = OptionsWrapper(FourRoomsEnv(horizon=5), _hierarchy(-50.0, depth=2), coordinate_features, 0.5, 100)
    env.reset(seed=1)
    _, reward, _, truncated, info = env.step(8)  # the first level-2 option
    assert truncated and info["duration"] == 5
    assert reward <= info["undiscounted"]


def test_smdp_target_discounts_the_bootstrap_by_gamma_to_the_duration() -> None:
    policy = QPolicy(QNetworkSpec(3, 2, MLPConfig((8,))), "max", seed=0)
    dqn = SMDPDQN(policy, DQNConfig(gamma=0.9))
    buffer = ReplayBuffer(4, 5)
    nxt = np.array([[1, 0, 0, 1, 0], [1, 0, 0, 0, 1]], dtype=np.float32)
    buffer.add(np.array([0, 1, 0, 1, 0], dtype=np.float32), 2.0, False, nxt)
    batch = buffer.gather(np.array([0]))
    one_step = float(dqn.td_targets(batch)[0])
    value = (one_step - 2.0) / 0.9
    dqn._extra_discount = torch.tensor([0.9**3])  # what update_smdp sets for a 4-step option
    assert np.isclose(float(dqn.td_targets(batch)[0]), 2.0 + 0.9**4 * value, atol=1e-5)
    dqn._extra_discount = None
    loss = dqn.update_smdp(batch, np.array([4.0]))
    assert np.isfinite(loss) and dqn._extra_discount is None
