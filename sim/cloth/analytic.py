"""The analytic tensioning prior (thesis §6.4): a linearised equilibrium and a convex program over the pinches.

**Linearised equilibrium.** Fix every spring's direction at the settled sheet's: spring e = (i, j) wants
x_j - x_i = r_e, its rest length along its time-0 direction. With A the incidence matrix and W the
stiffnesses, equilibrium is A^T W A X = A^T W R; partitioning the masses into free (f) and tensioned, i.e.
clipped or pinched (p), the free ones satisfy L_ff X_f = (A^T W R)_f - L_fp X_p, so

    X_free = C U + D,   C = -L_ff^{-1} L_f,pinch,   D = L_ff^{-1} ((A^T W R)_f - L_f,clips X_clips),

the same C for x and y. The settled sheet is itself this model's equilibrium (its springs already point
along r_e), so on the uncut sheet X_free(U_0) is exactly the time-0 configuration. Cutting removes rows
of A, which changes C and D: the prediction is how the sheet moves as the cut releases it.

**Convex program.** Replaying the tool's strokes on the time-0 sheet gives the springs a perfect cut
removes by each step. For every step t (graphs refreshed every ``keyframe`` steps), I_t is the squared
distance, predicted at the pinch offsets u_t, between the material about to be cut (the ends of the springs
the next strokes cross) and where the tool will pass (their time-0 positions). The plan minimises
sum_t I_t + q ||u_{t+1} - u_t||^2 subject to the arm's kinematics (|dx| + |dy| <= 1 mm per step, one axis
at a time, within the pinch limit, u_0 = 0), a quadratic program solved with cvxpy (its default solver).
The policy then follows the plan open-loop, rounding each step to the nearest of the five moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_solve_banded

from rlqopt.sim.cloth.env import MOVES, ClothEnv, encode_action
from rlqopt.sim.cloth.geometry import stroke_crossings
from rlqopt.sim.cloth.sheet import Sheet, banded_system, pinned_rhs

_ANCHOR = 1e-6  # x the stiffness: holds a piece cut free of every tensioned mass where it was, not at infinity


@dataclass(frozen=True)
class Equilibrium:
    """X_free = C U + D over the nodes ``free``; ``C`` is [free, pinches] and acts on x and y alike."""

    free: np.ndarray
    C: np.ndarray
    D: np.ndarray  # [free, 2]

    def positions(self, pinch_positions: np.ndarray) -> np.ndarray:
        """[free, 2] predicted positions for the pinches at [pinches, 2]."""
        return self.C @ pinch_positions + self.D


def equilibrium(sheet: Sheet, rest: np.ndarray, alive: np.ndarray, pinches: tuple[int, ...]) -> Equilibrium:
    """The linearised equilibrium of ``sheet``'s springs ``alive`` around the configuration ``rest``."""
    p = sheet.params
    i, j, k = sheet.i[alive], sheet.j[alive], sheet.k[alive]
    pinned = np.zeros(sheet.n, dtype=bool)
    pinned[sheet.corner_nodes()] = True
    pinned[list(pinches)] = True
    anchor = _ANCHOR * p.stiffness
    factor = banded_system(sheet.n, p.cols + 1, i, j, k, anchor, 1.0, pinned)
    direction = rest[j] - rest[i]
    r = (sheet.rest[alive] / np.linalg.norm(direction, axis=1))[:, None] * direction
    force = np.zeros((sheet.n, 2))
    for axis in (0, 1):
        force[:, axis] = np.bincount(j, k * r[:, axis], sheet.n) - np.bincount(i, k * r[:, axis], sheet.n)
    clips_only = np.where(pinned[:, None], rest, 0.0)
    clips_only[list(pinches)] = 0.0
    base = cho_solve_banded((factor, False), pinned_rhs(force + anchor * rest, clips_only, i, j, k, 1.0, pinned))
    columns = []
    for node in pinches:
        unit = np.zeros((sheet.n, 1))
        unit[node] = 1.0
        columns.append(
            cho_solve_banded((factor, False), pinned_rhs(np.zeros((sheet.n, 1)), unit, i, j, k, 1.0, pinned))
        )
    free = np.flatnonzero(~pinned)
    C = np.hstack(columns)[free] if columns else np.zeros((free.size, 0))
    return Equilibrium(free=free, C=C, D=base[free])


def planned_cuts(env: ClothEnv) -> list[np.ndarray]:
    """The springs a perfect cut removes at each step: the strokes replayed on the time-0 sheet."""
    s, rest = env.sheet, env.rest
    alive = np.ones(s.i.size, dtype=bool)
    cuts = []
    for t in range(env.config.steps):
        idx = np.flatnonzero(alive)
        hit, _, _ = stroke_crossings(rest[s.i[idx]], rest[s.j[idx]], env.path[t], env.path[t + 1])
        alive[idx[hit]] = False
        cuts.append(idx[hit])
    return cuts


@dataclass(frozen=True)
class AnalyticPlan:
    offsets: np.ndarray  # [steps + 1, arms, 2] planned pinch offsets (mm), offsets[0] = 0
    objective: float


def plan(env: ClothEnv, q: float = 1.0, keyframe: int = 5, lookahead: int = 5) -> AnalyticPlan:
    """Solve the convex program for the episode ``env`` was just reset into."""
    cfg, s, rest = env.config, env.sheet, env.rest
    arms, steps = cfg.arms, cfg.steps
    if arms == 0:
        return AnalyticPlan(np.zeros((steps + 1, 0, 2)), 0.0)
    cuts = planned_cuts(env)
    alive = np.ones(s.i.size, dtype=bool)
    u0 = rest[list(env.pinches)]
    blocks, targets = [], []
    model: tuple[Equilibrium, np.ndarray] | None = None
    for t in range(steps):
        if t % keyframe == 0:
            eq = equilibrium(s, rest, alive.copy(), env.pinches)
            model = (eq, np.full(s.n, -1))
            model[1][eq.free] = np.arange(eq.free.size)
        assert model is not None
        eq, row = model
        upcoming = np.concatenate(cuts[t : t + lookahead])
        nodes = np.unique(np.concatenate([s.i[upcoming], s.j[upcoming]]))
        nodes = nodes[row[nodes] >= 0]
        alive[cuts[t]] = False
        blocks.append(eq.C[row[nodes]])
        targets.append(rest[nodes] - eq.positions(u0)[row[nodes]])  # what the offsets must make up
    B = sp.block_diag(blocks, format="csr") if blocks else sp.csr_matrix((0, steps * arms))
    target = np.vstack(targets)
    ux, uy = cp.Variable((steps + 1, arms)), cp.Variable((steps + 1, arms))
    dx, dy = ux[1:] - ux[:-1], uy[1:] - uy[:-1]
    deformation = cp.sum_squares(B @ cp.vec(ux[1:].T, order="F") - target[:, 0]) + cp.sum_squares(
        B @ cp.vec(uy[1:].T, order="F") - target[:, 1]
    )
    limit = cfg.pinch_limit
    problem = cp.Problem(
        cp.Minimize(deformation + q * (cp.sum_squares(dx) + cp.sum_squares(dy))),
        [ux[0] == 0, uy[0] == 0, cp.abs(dx) + cp.abs(dy) <= 1.0, cp.abs(ux) <= limit, cp.abs(uy) <= limit],
    )
    problem.solve()
    if ux.value is None or uy.value is None:
        raise RuntimeError(f"the analytic program did not solve: {problem.status}")
    offsets = np.stack([ux.value, uy.value], axis=2)
    return AnalyticPlan(offsets=offsets, objective=float(problem.value))


def follow(plan_offsets: np.ndarray, current: np.ndarray, t: int) -> int:
    """The product action whose moves bring each pinch nearest its planned offset for step t + 1."""
    moves = []
    for arm in range(current.shape[0]):
        gap = plan_offsets[t + 1, arm] - current[arm]
        moves.append(int(np.argmin(np.linalg.norm(gap[None] - MOVES, axis=1))))
    return encode_action(moves)
