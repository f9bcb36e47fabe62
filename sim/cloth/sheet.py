"""A planar sheet of gauze: a grid of point masses joined by damped springs, clipped at its corners.

Lengths are in millimetres, time in seconds, masses and stiffnesses in consistent arbitrary units.
Springs join each node to its right and upper neighbours (structural) and to both diagonal neighbours
(shear, softer, so the sheet resists in-plane shearing as woven gauze does). Rest lengths are shorter than
the grid's spacing by ``prestretch``: the gauze is mounted taut, so a cut releases tension and the material
retracts. That retraction, not the tool, is what makes an open-loop cut miss its contour.

**Integrator: backward (implicit) Euler, solved by local/global iterations (Liu et al. 2013, "Fast
simulation of mass-spring systems").** The controller moves a pinch point 1 mm per 0.1 s step, far slower
than the sheet's stiffest modes, so the sheet should be close to its equilibrium at every step. Backward
Euler is unconditionally stable and damps modes faster than one step, so one step per control step does
that; symplectic Euler would need a step below 2/omega_max of the stiffest spring, hundreds of sub-steps
for the same control step. Each backward-Euler step minimises inertia plus spring energy; the local step
projects every spring onto its rest length (its direction from the current iterate), the global step solves
one linear system whose matrix, (m/dt^2 + c/dt) I + (1 + c_s/dt) L with L the weighted graph Laplacian,
is the same for x and y and changes only when a cut removes springs, so it is factorised once per cut
and reused by every iteration. Every iteration lowers the step's energy, so it cannot blow up. Drag ``c``
damps absolute velocity, ``c_s`` relative velocity along the graph (both taken implicitly).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import cholesky_banded
from scipy.linalg.lapack import dpbtrs


@dataclass(frozen=True)
class SheetParams:
    rows: int = 25
    cols: int = 25
    spacing: float = 4.0  # mm between grid neighbours before pretension
    mass: float = 1.0  # per node
    stiffness: float = 1.0e4  # structural springs; shear springs get shear_ratio of it
    shear_ratio: float = 0.5
    prestretch: float = 0.06  # rest length = (1 - prestretch) x grid distance: the mounted gauze is taut
    drag: float = 20.0
    spring_damping: float = 0.0
    dt: float = 0.1  # s per control step
    iterations: int = 6  # local/global iterations per step
    heterogeneity: float = 0.15  # each spring's stiffness x U(1 - h, 1 + h), drawn per sheet

    def __post_init__(self) -> None:
        if self.rows < 2 or self.cols < 2 or self.spacing <= 0 or self.mass <= 0 or self.stiffness <= 0:
            raise ValueError(
                f"SheetParams needs a grid of at least 2 x 2 and positive spacing, mass, stiffness: {self}"
            )
        if not 0.0 <= self.prestretch < 1.0 or not 0.0 <= self.heterogeneity < 1.0:
            raise ValueError(f"SheetParams.prestretch and heterogeneity must lie in [0, 1): {self}")
        if self.dt <= 0 or self.iterations < 1 or self.drag < 0 or self.spring_damping < 0:
            raise ValueError(f"SheetParams needs dt > 0, iterations >= 1, non-negative damping: {self}")

    @property
    def width(self) -> float:
        return (self.cols - 1) * self.spacing

    @property
    def height(self) -> float:
        return (self.rows - 1) * self.spacing

    def scaled(self, stiffness: float = 1.0, mass: float = 1.0) -> SheetParams:
        """The same sheet with its spring constant and node mass multiplied (the robustness study)."""
        return replace(self, stiffness=self.stiffness * stiffness, mass=self.mass * mass)


def grid_springs(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, is_shear) of every structural and shear spring of a rows x cols grid; node id = r * cols + c."""
    ids = np.arange(rows * cols).reshape(rows, cols)
    pairs = [
        (ids[:, :-1], ids[:, 1:], False),  # horizontal
        (ids[:-1, :], ids[1:, :], False),  # vertical
        (ids[:-1, :-1], ids[1:, 1:], True),  # diagonal /
        (ids[:-1, 1:], ids[1:, :-1], True),  # diagonal \
    ]
    i = np.concatenate([a.ravel() for a, _, _ in pairs])
    j = np.concatenate([b.ravel() for _, b, _ in pairs])
    shear = np.concatenate([np.full(a.size, s) for a, _, s in pairs])
    return i, j, shear


def banded_system(
    n: int, band: int, i: np.ndarray, j: np.ndarray, weight: np.ndarray, alpha: float, beta: float, pinned: np.ndarray
) -> np.ndarray:
    """Cholesky factor (LAPACK upper banded form) of alpha I + beta L over the free nodes, identity on the pinned.

    L is the weighted graph Laplacian sum_e w_e (e_i - e_j)(e_i - e_j)^T. Grid neighbours differ by at most
    ``band`` (= cols + 1) in node id, so the matrix is banded and its factor costs O(n band^2), a fraction of
    a millisecond on a 25 x 25 sheet; pinned rows and columns are replaced by the identity, which keeps the
    band, so a pinned node's target enters through the right-hand side (``pinned_rhs``).
    """
    ab = np.zeros((band + 1, n))
    ab[band] = alpha
    for end in (i, j):
        ab[band] += beta * np.bincount(end, weight, n)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    both_free = ~pinned[lo] & ~pinned[hi]
    ab[band + lo[both_free] - hi[both_free], hi[both_free]] = -beta * weight[both_free]  # one spring per pair
    ab[band, pinned] = 1.0
    factor: np.ndarray = cholesky_banded(ab, check_finite=False)
    return factor


def graph_apply(x: np.ndarray, i: np.ndarray, j: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """L x for the weighted graph Laplacian L, x of shape [n, 2]."""
    d = weight[:, None] * (x.take(i, axis=0) - x.take(j, axis=0))
    out = np.zeros_like(x)
    for axis in (0, 1):
        out[:, axis] = np.bincount(i, d[:, axis], x.shape[0]) - np.bincount(j, d[:, axis], x.shape[0])
    return out


def pinned_rhs(
    rhs: np.ndarray, x: np.ndarray, i: np.ndarray, j: np.ndarray, weight: np.ndarray, beta: float, pinned: np.ndarray
) -> np.ndarray:
    """Move the pinned nodes' columns to the right-hand side: free rows gain beta w x_pinned, pinned rows = x."""
    out = rhs.copy()
    for a, b in ((i, j), (j, i)):
        link = ~pinned[a] & pinned[b]
        for axis in range(x.shape[1]):
            out[:, axis] += np.bincount(a[link], beta * weight[link] * x[b[link], axis], x.shape[0])
    out[pinned] = x[pinned]
    return out


class Sheet:
    """The sheet's topology (springs, which are cut) and state (positions, velocities, pinned targets).

    ``pinned`` nodes follow ``targets`` kinematically: the corner clips, and the pinch points while grasped.
    """

    def __init__(self, params: SheetParams, rng: np.random.Generator | None = None) -> None:
        self.params = p = params
        rc = np.indices((p.rows, p.cols)).reshape(2, -1)
        self.grid = np.stack([rc[1] * p.spacing, rc[0] * p.spacing], axis=1).astype(float)
        self.n = p.rows * p.cols
        self.i, self.j, shear = grid_springs(p.rows, p.cols)
        self.rest = (1.0 - p.prestretch) * np.linalg.norm(self.grid[self.j] - self.grid[self.i], axis=1)
        jitter = rng.uniform(1.0 - p.heterogeneity, 1.0 + p.heterogeneity, self.i.size) if rng else 1.0
        self.k = p.stiffness * np.where(shear, p.shear_ratio, 1.0) * jitter
        self.alive = np.ones(self.i.size, dtype=bool)
        self.x = self.grid.copy()
        self.v = np.zeros_like(self.x)
        self.pinned = np.zeros(self.n, dtype=bool)
        self.pinned[self.corner_nodes()] = True
        self.targets = self.grid.copy()
        self._factor: np.ndarray | None = None

    def corner_nodes(self) -> np.ndarray:
        r, c = self.params.rows, self.params.cols
        return np.array([0, c - 1, (r - 1) * c, r * c - 1])

    def node_at(self, point: np.ndarray) -> int:
        """The node nearest ``point`` in the current configuration."""
        return int(np.argmin(np.linalg.norm(self.x - point, axis=1)))

    def pin(self, node: int, target: np.ndarray) -> None:
        if not self.pinned[node]:
            self.pinned[node] = True
            self._factor = None
        self.targets[node] = target

    def release(self, node: int) -> None:
        if self.pinned[node] and node not in self.corner_nodes():
            self.pinned[node] = False
            self._factor = None

    def cut(self, springs: np.ndarray) -> None:
        if springs.size:
            self.alive[springs] = False
            self._factor = None

    def energy(self) -> float:
        """Kinetic plus elastic energy of the alive springs."""
        a = self.alive
        stretch = np.linalg.norm(self.x[self.j[a]] - self.x[self.i[a]], axis=1) - self.rest[a]
        elastic = 0.5 * float(np.sum(self.k[a] * stretch**2))
        return elastic + 0.5 * self.params.mass * float(np.sum(self.v**2))

    def _factorisation(self) -> np.ndarray:
        if self._factor is None:
            p, a = self.params, self.alive
            alpha = p.mass / p.dt**2 + p.drag / p.dt
            beta = 1.0 + p.spring_damping / p.dt
            self._factor = banded_system(self.n, p.cols + 1, self.i[a], self.j[a], self.k[a], alpha, beta, self.pinned)
        return self._factor

    def step(self, external: np.ndarray | None = None) -> None:
        """One backward-Euler step of ``params.dt``; ``external`` is an optional [n, 2] force."""
        p, a = self.params, self.alive
        factor = self._factorisation()
        beta = 1.0 + p.spring_damping / p.dt
        i, j, k, rest = self.i[a], self.j[a], self.k[a], self.rest[a]
        x_old = self.x
        constant = p.mass / p.dt**2 * (x_old + p.dt * self.v) + p.drag / p.dt * x_old
        if p.spring_damping:
            constant += (p.spring_damping / p.dt) * graph_apply(x_old, i, j, k)
        if external is not None:
            constant = constant + external
        x = x_old + p.dt * self.v
        x[self.pinned] = self.targets[self.pinned]
        constant = pinned_rhs(constant, x, i, j, k, beta, self.pinned)
        for _ in range(p.iterations):
            d = x.take(j, axis=0) - x.take(i, axis=0)  # take: row fancy-indexing is ~25x slower here
            d *= (k * rest / np.maximum(np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2), 1e-12))[:, None]
            rhs = constant.copy()
            for axis in (0, 1):
                rhs[:, axis] += np.bincount(j, d[:, axis], self.n) - np.bincount(i, d[:, axis], self.n)
            rhs[self.pinned] = x[self.pinned]
            x, info = dpbtrs(factor, rhs)  # LAPACK directly: cho_solve_banded's checks cost a third of a step
            assert info == 0, f"dpbtrs failed ({info})"
        self.v = (x - x_old) / p.dt
        self.x = x

    def settle(self, steps: int = 400, tol: float = 1e-6) -> int:
        """Step until the fastest node moves less than ``tol`` mm per step; returns the steps taken."""
        for n in range(1, steps + 1):
            self.step()
            if np.max(np.abs(self.v)) * self.params.dt < tol:
                return n
        return steps
