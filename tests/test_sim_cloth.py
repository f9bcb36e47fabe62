"""sim/cloth: the physics against closed forms, the analytic equilibrium against the simulator, the error, the env."""

from __future__ import annotations

from dataclasses import replace
from itertools import pairwise
from typing import Any

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rlqopt.sim.cloth.analytic import equilibrium
from rlqopt.sim.cloth.contours import CONTOURS
from rlqopt.sim.cloth.env import ClothConfig, ClothEnv
from rlqopt.sim.cloth.geometry import area, region, symmetric_difference
from rlqopt.sim.cloth.learning import EVAL_SEED, Greedy, LearnConfig, candidate_actions, learner_env, train
from rlqopt.sim.cloth.policies import Analytic, run_episode
from rlqopt.sim.cloth.sheet import Sheet, SheetParams

SMALL = SheetParams(rows=6, cols=6, spacing=4.0, heterogeneity=0.0)


def test_sheet_at_rest_stays_at_rest() -> None:
    sheet = Sheet(replace(SMALL, prestretch=0.0))  # rest lengths = grid distances: zero force everywhere
    for _ in range(50):
        sheet.step()
    assert np.abs(sheet.x - sheet.grid).max() < 1e-9
    assert np.abs(sheet.v).max() < 1e-9


def test_energy_decays_with_damping() -> None:
    def energies(drag: float) -> list[float]:
        sheet = Sheet(replace(SMALL, prestretch=0.0, drag=drag, dt=0.002, iterations=10))
        sheet.x[14] += [1.5, -1.0]  # pluck an interior node
        out = []
        for _ in range(300):
            sheet.step()
            out.append(sheet.energy())
        return out

    damped, light = energies(200.0), energies(0.0)
    assert damped[-1] < 0.01 * damped[0]
    assert all(b <= a * (1 + 1e-9) for a, b in pairwise(damped))
    assert damped[-1] < light[-1]  # the drag, not only backward Euler's own dissipation, removes it


def test_single_spring_period_matches_theory() -> None:
    """Two masses, one clipped: the free one oscillates with period 2 pi sqrt(m / k)."""
    m, k = 1.0, 400.0
    period = 2 * np.pi * np.sqrt(m / k)
    params = SheetParams(rows=2, cols=2, spacing=10.0, mass=m, stiffness=k, shear_ratio=1e-9, prestretch=0.0,
                         drag=0.0, heterogeneity=0.0, dt=period / 400, iterations=20)  # fmt: skip
    sheet = Sheet(params)
    sheet.pinned[:] = True
    sheet.pinned[1] = False  # node 1 hangs on node 0 by the horizontal spring (shear springs ~0)
    sheet.alive[:] = False
    sheet.alive[0] = True  # the spring 0-1
    sheet.x[1, 0] += 1.0
    xs = []
    for _ in range(1200):
        sheet.step()
        xs.append(sheet.x[1, 0] - 10.0)
    signs = np.sign(xs)
    upward = np.flatnonzero((signs[:-1] < 0) & (signs[1:] >= 0))
    measured = np.mean(np.diff(upward)) * params.dt
    assert measured == pytest.approx(period, rel=0.02)


@pytest.mark.parametrize("prestretch", [0.0, 0.02])
def test_analytic_equilibrium_matches_the_settled_sheet(prestretch: float) -> None:
    """Cut a block of springs, move the pinch 1 mm: the linear model predicts where the sheet settles.

    The thesis' model is isotropic (each spring pulls x_j - x_i toward a fixed vector r_e, so it resists
    turning as much as stretching), a real spring only resists stretching; the model is therefore right to
    about a quarter of the largest displacement, not exactly. The no-model guess (nothing moves) is off by
    the whole displacement.
    """
    tolerance = 0.35
    params = replace(SMALL, rows=8, cols=8, prestretch=prestretch)
    sheet = Sheet(params)
    sheet.settle(2000, 1e-9)
    rest = sheet.x.copy()
    pinch = 27
    sheet.pin(pinch, rest[pinch])
    cut = np.flatnonzero((sheet.i == 44) | (sheet.j == 44) | (sheet.i == 45) | (sheet.j == 45))
    sheet.cut(cut)
    offset = np.array([1.0, -0.5])
    sheet.pin(pinch, rest[pinch] + offset)
    sheet.settle(4000, 1e-10)
    eq = equilibrium(sheet, rest, sheet.alive, (pinch,))
    predicted = eq.positions((rest[pinch] + offset)[None, :])
    moved = np.abs(sheet.x[eq.free] - rest[eq.free]).max()
    assert moved > 0.3  # the test has something to predict
    assert np.abs(predicted - sheet.x[eq.free]).max() < tolerance * moved


def test_equilibrium_of_the_uncut_sheet_is_its_settled_state() -> None:
    sheet = Sheet(SMALL)
    sheet.settle(2000, 1e-10)
    eq = equilibrium(sheet, sheet.x, sheet.alive, (14,))
    assert np.abs(eq.positions(sheet.x[[14]]) - sheet.x[eq.free]).max() < 1e-5


@pytest.mark.parametrize("number", [2, 5])
def test_symmetric_difference_is_zero_for_a_perfect_cut_and_positive_otherwise(number: int) -> None:
    shape = CONTOURS[number - 1]
    pts = shape.points(96.0, 96.0, 200)
    desired = region(pts, shape.closed, 96.0, 96.0)
    assert symmetric_difference(desired, desired.copy(), 96.0) == 0.0
    shifted = region(pts + np.array([0.0, 1.0]), shape.closed, 96.0, 96.0)
    assert symmetric_difference(desired, shifted, 96.0) > 10.0


def test_symmetric_difference_of_two_squares_is_exact() -> None:
    a = np.array([[10, 10], [30, 10], [30, 30], [10, 30]], dtype=float)
    b = a + np.array([5.0, 0.0])
    assert area(a) == pytest.approx(400.0)
    assert symmetric_difference(a, b, 50.0) == pytest.approx(200.0, rel=1e-6)


def test_env_follows_the_gymnasium_api() -> None:
    env = ClothEnv(ClothConfig(contour=2, steps=8, sheet=replace(SMALL, rows=8, cols=8)))
    check_env(env, skip_render_check=True)


def test_env_return_is_minus_the_final_error() -> None:
    env = ClothEnv(ClothConfig(contour=9, steps=20, sheet=SheetParams(rows=10, cols=10, spacing=96 / 9)))
    env.reset(seed=3)
    total, done, info = 0.0, False, dict[str, Any]()
    rng = np.random.default_rng(0)
    while not done:
        _, reward, terminated, truncated, info = env.step(int(rng.integers(5)))
        total += reward
        done = terminated or truncated
    assert info["error"] > 0
    assert total == pytest.approx(-info["error"], rel=1e-9)


@pytest.mark.parametrize("init_from_analytic", [False, True])
def test_dqn_trains_through_learn_and_keeps_its_best_held_out_policy(init_from_analytic: bool) -> None:
    config = ClothConfig(contour=2, steps=20, sheet=SheetParams(rows=8, cols=8, spacing=96 / 7))
    learn = LearnConfig(
        episodes=3, eval_every=1, learning_starts=20, pretrain_steps=300, eval_episodes=1, min_improvement=0.0
    )  # every better point kept: the kept one is the curve's minimum
    learned = train(config, learn, seed=0, init_from_analytic=init_from_analytic)
    assert [p.episode for p in learned.curve] == [0, 1, 2, 3]
    errors = [p.error for p in learned.curve]
    assert learned.kept == int(np.argmin(errors))
    again = run_episode(ClothEnv(config), Greedy(learned.policy, config.arms), EVAL_SEED).error
    assert again == pytest.approx(min(errors), rel=1e-9)  # the curve's errors are the held-out sheet's, unscaled
    if init_from_analytic:  # pre-training on the analytic rollouts alone reproduces the analytic policy
        analytic = run_episode(ClothEnv(config), Analytic(), EVAL_SEED).error
        assert errors[0] == pytest.approx(analytic, rel=1e-9)


def test_learner_env_offers_single_arm_moves_only() -> None:
    env = learner_env(ClothConfig(contour=2, arms=2, steps=4, sheet=SMALL))
    _, info = env.reset(seed=0)
    assert sorted(np.flatnonzero(info["action_mask"])) == sorted(candidate_actions(2))
    assert candidate_actions(2) == [0, 1, 2, 3, 4, 5, 10, 15, 20]  # hold, arm 0's moves, arm 1's (base 5)


def test_cli_cuts_a_contour_and_refuses_an_unknown_method() -> None:
    from typer.testing import CliRunner

    from rlqopt.server.cli import app

    done = CliRunner().invoke(app, ["sim", "cloth", "--contour", "2", "--method", "analytic", "--trials", "1"])
    assert done.exit_code == 0, done.output
    assert "analytic improves on no tension by" in done.output
    refused = CliRunner().invoke(app, ["sim", "cloth", "--method", "nope"])
    assert refused.exit_code == 2
    assert "choose one of none, fixed, centroid, analytic" in refused.output
