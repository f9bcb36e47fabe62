"""The cutting episode as a Gymnasium environment: one arm cuts open-loop, up to four arms tension.

Each step the cutting tool advances one stroke along the desired contour, traced in the world frame of
time 0 (the settled sheet): every spring the stroke crosses in the sheet's *current* configuration is cut,
and the crossing, mapped back to the material frame, is where the cut really went. Meanwhile each
tensioning arm moves its pinch point 1 mm in +x, -x, +y or -y, or holds (5 actions per arm; with several
arms the action is their product, ``Discrete(5 ** arms)``, arm 0 the least significant digit).
With ``arms=0`` nothing is grasped: the no-tension baseline.

Observation (the thesis' choice): the time index t / T, each pinch's displacement over its limit, and the
displacement of 12 random fiducial nodes (fixed per ``fiducial_seed``) in grid spacings.

Reward: minus the error increment, so an episode's return is minus its final error. Each step is charged
the area its new cut points sweep away from the desired contour (distance times the arc they add, the
first-order area between the two curves); the last step adds the exact symmetric difference less what was
charged, so the return is exactly -error while the signal stays dense.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlqopt.rl import configure_blas_threads
from rlqopt.sim.cloth.contours import Contour, contour
from rlqopt.sim.cloth.geometry import (
    area,
    contains,
    distance_to_polyline,
    region,
    stroke_crossings,
    symmetric_difference,
)
from rlqopt.sim.cloth.sheet import Sheet, SheetParams

MOVES = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])  # hold, +x, -x, +y, -y (mm)


@dataclass(frozen=True)
class ClothConfig:
    contour: int = 1
    arms: int = 1
    steps: int = 200
    sheet: SheetParams = field(default_factory=SheetParams)
    pinch_limit: float = 8.0  # mm: each pinch stays within this box around where it was grasped
    fiducials: int = 12
    fiducial_seed: int = 0
    pinches: tuple[int, ...] | None = None  # grasped nodes; None: `default_pinches`
    tool_drag: float = 0.05  # the blades' push along the stroke, x stiffness x spacing, spread over nearby nodes
    tool_radius: float = 1.5  # grid spacings: the Gaussian width of that push

    def __post_init__(self) -> None:
        contour(self.contour)
        if not 0 <= self.arms <= 4 or self.steps < 2 or self.pinch_limit <= 0 or self.fiducials < 1:
            raise ValueError(f"ClothConfig needs 0-4 arms, >= 2 steps, a positive pinch limit, fiducials: {self}")
        if self.pinches is not None and len(self.pinches) != self.arms:
            raise ValueError(f"ClothConfig.pinches names {len(self.pinches)} nodes for {self.arms} arms")


def decode_action(action: int, arms: int) -> np.ndarray:
    """[arms, 2] moves of the product action (base 5, arm 0 least significant)."""
    digits = [(int(action) // 5**k) % 5 for k in range(arms)]
    return MOVES[digits].reshape(arms, 2)


def encode_action(moves: list[int]) -> int:
    return sum(m * 5**k for k, m in enumerate(moves))


def default_pinches(shape: Contour, sheet: Sheet, arms: int, steps: int) -> tuple[int, ...]:
    """Where the arms grasp by default: inside the piece being cut free, spread out.

    The piece is the smaller side of the cut (the region or its complement, for an open contour). The first
    arm takes the interior node nearest the piece's centroid, each further arm the interior node farthest
    from those already taken (farthest-point sampling), so four arms hold four parts of the piece.
    """
    if arms == 0:
        return ()
    p = sheet.params
    path = shape.points(p.width, p.height, steps)
    piece = region(path, shape.closed, p.width, p.height)
    inside = contains(piece, sheet.x)
    if area(piece) > 0.5 * p.width * p.height:
        inside = ~inside
    inside[sheet.corner_nodes()] = False
    near = distance_to_polyline(sheet.x, path, shape.closed) > p.spacing
    candidates = np.flatnonzero(inside & near)
    if candidates.size == 0:
        candidates = np.flatnonzero(inside)
    centre = sheet.x[candidates].mean(axis=0)
    chosen = [int(candidates[np.argmin(np.linalg.norm(sheet.x[candidates] - centre, axis=1))])]
    while len(chosen) < arms:
        gap = np.min(np.linalg.norm(sheet.x[candidates][:, None] - sheet.x[chosen][None], axis=2), axis=1)
        chosen.append(int(candidates[np.argmax(gap)]))
    return tuple(chosen)


class ClothEnv(gym.Env[np.ndarray, np.int64]):
    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium declares it a plain attribute)

    def __init__(self, config: ClothConfig | None = None) -> None:
        configure_blas_threads(1)  # the banded solves are tiny; BLAS threads only contend (rl/seeding.py)
        self.config = cfg = config or ClothConfig()
        self.shape = contour(cfg.contour)
        self.action_space = spaces.Discrete(5**cfg.arms)
        obs_dim = 1 + 2 * cfg.arms + 2 * cfg.fiducials
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float64)
        p = cfg.sheet
        self.path = self.shape.points(p.width, p.height, cfg.steps)
        if self.shape.closed:
            self.path = np.vstack([self.path, self.path[:1]])
        self.desired = region(self.path[:-1] if self.shape.closed else self.path, self.shape.closed, p.width, p.height)
        reference = Sheet(p)
        reference.settle()
        self.pinches = (
            cfg.pinches if cfg.pinches is not None else default_pinches(self.shape, reference, cfg.arms, cfg.steps)
        )
        fiducial_rng = np.random.default_rng(cfg.fiducial_seed)
        movable = np.setdiff1d(np.arange(reference.n), reference.corner_nodes())
        self.fiducials = fiducial_rng.choice(movable, cfg.fiducials, replace=False)
        self.sheet = reference
        self.rest = reference.x.copy()
        self.t = 0
        self.offsets = np.zeros((cfg.arms, 2))
        self.cut_points: list[np.ndarray] = []
        self.charged = 0.0

    # --- the episode ---

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.sheet = Sheet(self.config.sheet, self.np_random)
        self.sheet.settle()
        self.rest = self.sheet.x.copy()
        for node in self.pinches:
            self.sheet.pin(node, self.rest[node])
        self.t = 0
        self.offsets = np.zeros((self.config.arms, 2))
        self.cut_points = []
        self.charged = 0.0
        return self._observation(), {}

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        cfg = self.config
        if not self.action_space.contains(int(action)):
            raise ValueError(f"action {action} is outside {self.action_space}")
        if self.t >= cfg.steps:
            raise RuntimeError("step() after the episode ended; call reset()")
        limit = cfg.pinch_limit
        self.offsets = np.clip(self.offsets + decode_action(int(action), cfg.arms), -limit, limit)
        for node, offset in zip(self.pinches, self.offsets, strict=True):
            self.sheet.pin(node, self.rest[node] + offset)
        p, q = self.path[self.t], self.path[self.t + 1]
        new_points = self._stroke(p, q)
        self.sheet.step(self._drag(p, q))
        self.t += 1
        increment = self._charge(new_points)
        terminated = self.t == cfg.steps
        info: dict[str, Any] = {}
        if terminated:
            error = self.error()
            increment += error - self.charged
            self.charged = error
            info["error"] = error
        return self._observation(), -increment, terminated, False, info

    def _stroke(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Cut every alive spring the stroke p->q crosses; the crossings in the material frame, in stroke order."""
        s = self.sheet
        alive = np.flatnonzero(s.alive)
        hit, along_stroke, along_spring = stroke_crossings(s.x[s.i[alive]], s.x[s.j[alive]], p, q)
        springs = alive[hit]
        s.cut(springs)
        order = np.argsort(along_stroke, kind="stable")
        springs, along_spring = springs[order], along_spring[order]
        material = self.rest[s.i[springs]] + along_spring[:, None] * (self.rest[s.j[springs]] - self.rest[s.i[springs]])
        return material

    def _drag(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The tool's push on the material around it, along the stroke."""
        cfg, s = self.config, self.sheet
        direction = (q - p) / max(float(np.linalg.norm(q - p)), 1e-12)
        width = cfg.tool_radius * cfg.sheet.spacing
        weight = np.exp(-0.5 * np.sum((s.x - q) ** 2, axis=1) / width**2)
        weight[s.pinned] = 0.0
        magnitude = cfg.tool_drag * cfg.sheet.stiffness * cfg.sheet.spacing
        return magnitude * weight[:, None] * direction[None, :]

    def _charge(self, points: np.ndarray) -> float:
        if not len(points):
            return 0.0
        previous = self.cut_points[-1][-1:] if self.cut_points else points[:1]
        arcs = np.linalg.norm(np.diff(np.vstack([previous, points]), axis=0), axis=1)
        deviation = distance_to_polyline(points, self.path, closed=False)
        self.cut_points.append(points)
        increment = float(np.sum(arcs * deviation))
        self.charged += increment
        return increment

    # --- what is measured ---

    def achieved(self) -> np.ndarray:
        """The achieved cut's polygon in the material frame (open cuts joined to the contour's ends on the edges)."""
        p = self.config.sheet
        points = np.vstack(self.cut_points) if self.cut_points else np.empty((0, 2))
        if not self.shape.closed:
            points = np.vstack([self.path[:1], points, self.path[-1:]])
        return region(points, self.shape.closed, p.width, p.height)

    def error(self) -> float:
        """Symmetric difference (mm^2) between the desired region and the achieved cut's so far."""
        return symmetric_difference(self.desired, self.achieved(), self.config.sheet.height)

    def tool(self) -> np.ndarray:
        return self.path[min(self.t, self.config.steps)]

    def _observation(self) -> np.ndarray:
        cfg = self.config
        fiducial = (self.sheet.x[self.fiducials] - self.rest[self.fiducials]) / cfg.sheet.spacing
        return np.concatenate([[self.t / cfg.steps], (self.offsets / cfg.pinch_limit).ravel(), fiducial.ravel()])
