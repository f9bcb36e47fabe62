"""sim/cloth: what the learner sees (the displacement at the tool) and how its rewards are scaled."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sim.cloth.env import TOOL_FEATURES, ClothConfig, ClothEnv
from sim.cloth.learning import SCALE_SEED, learner_env, reward_scale
from sim.cloth.sheet import SheetParams

SMALL = SheetParams(rows=8, cols=8, spacing=96 / 7)


def test_tool_features_extend_the_thesis_observation_and_pass_the_checker() -> None:
    plain = ClothEnv(ClothConfig(contour=2, steps=8, sheet=SMALL))
    rich = ClothEnv(ClothConfig(contour=2, steps=8, sheet=SMALL, tool_features=True))
    check_env(rich, skip_render_check=True)
    a, _ = plain.reset(seed=1)
    b, _ = rich.reset(seed=1)
    assert b.shape == (a.size + TOOL_FEATURES,) == rich.observation_space.shape
    np.testing.assert_array_equal(b[: a.size], a)  # the thesis' features come first, unchanged


def test_the_displacement_at_the_tool_is_zero_at_rest_and_follows_a_moved_sheet() -> None:
    env = ClothEnv(ClothConfig(contour=9, steps=10, sheet=SMALL, tool_features=True))
    obs, _ = env.reset(seed=0)
    tool = obs[-TOOL_FEATURES:]
    np.testing.assert_allclose(tool[:4], 0.0, atol=1e-12)  # the settled sheet has not moved from itself
    stroke = env.path[1] - env.path[0]
    np.testing.assert_allclose(tool[4:], stroke / np.linalg.norm(stroke))
    shift = np.array([1.5, -0.5])
    env.sheet.x = env.rest + shift  # every node moved alike: the material under the tool moved by the same
    np.testing.assert_allclose(env.displacement(env.path[:3]), np.tile(shift, (3, 1)), atol=1e-9)
    field = np.random.default_rng(0).normal(size=env.rest.shape)
    env.sheet.x = env.rest + field  # at a node, its own displacement exactly
    np.testing.assert_allclose(env.displacement(env.rest[[5, 20]]), field[[5, 20]], atol=1e-6)


def test_the_reward_scale_makes_holding_still_cost_one_per_step() -> None:
    config = ClothConfig(contour=2, steps=12, sheet=SMALL)
    scale = reward_scale(config)
    env = learner_env(config, scale)
    env.reset(seed=SCALE_SEED)
    total, done = 0.0, False
    while not done:
        _, reward, terminated, truncated, _ = env.step(0)
        total += float(reward)
        done = terminated or truncated
    assert total == pytest.approx(-config.steps, rel=1e-9)
