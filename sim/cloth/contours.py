"""The 17 cutting contours, closed and open, in order of increasing difficulty.

Each is a parametric curve s in [0, 1] -> (u, v) in the unit square, mapped onto the sheet's bounding box.
Open contours run from one edge of the sheet to another; the region they cut is closed with the sheet's
edges (`region`). Difficulty grows with length, curvature and sharp corners: a straight chord and a circle
first, deep stars and zigzags last, open and closed interleaved so a subset of the first N still has both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Curve = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Contour:
    name: str
    closed: bool
    curve: Curve  # s [m] -> points [m, 2] in the unit square

    def points(self, width: float, height: float, n: int) -> np.ndarray:
        """``n`` points (``n + 1`` for open contours, both ends included) equally spaced in arc length, in mm."""
        s = np.linspace(0.0, 1.0, 4000)
        dense = self.curve(s) * np.array([width, height])
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
        stops = np.linspace(0.0, arc[-1], n + 1)
        if self.closed:
            stops = stops[:-1]
        return np.stack([np.interp(stops, arc, dense[:, 0]), np.interp(stops, arc, dense[:, 1])], axis=1)


def _polar(radius: Callable[[np.ndarray], np.ndarray], centre: tuple[float, float] = (0.5, 0.5)) -> Curve:
    def curve(s: np.ndarray) -> np.ndarray:
        theta = 2 * np.pi * s
        r = radius(theta)
        return np.stack([centre[0] + r * np.cos(theta), centre[1] + r * np.sin(theta)], axis=1)

    return curve


def _graph(y: Callable[[np.ndarray], np.ndarray], x0: float = 0.0, x1: float = 1.0) -> Curve:
    """An open curve v = y(u) from the left edge to the right edge (or between x0 and x1)."""

    def curve(s: np.ndarray) -> np.ndarray:
        u = x0 + (x1 - x0) * s
        return np.stack([u, y(s)], axis=1)

    return curve


def _heart(s: np.ndarray) -> np.ndarray:
    t = 2 * np.pi * s
    x = 16 * np.sin(t) ** 3
    y = 13 * np.cos(t) - 5 * np.cos(2 * t) - 2 * np.cos(3 * t) - np.cos(4 * t)
    return np.stack([0.5 + x / 64, 0.53 + y / 64], axis=1)


def _corner_arc(s: np.ndarray) -> np.ndarray:
    theta = 0.5 * np.pi * s
    return np.stack([0.55 * np.cos(theta), 0.55 * np.sin(theta)], axis=1)


def _u_shape(s: np.ndarray) -> np.ndarray:
    """Down from the top edge, round the bottom, back up: a tongue of material left hanging."""
    return np.stack([0.5 - 0.22 * np.cos(np.pi * s), 1.0 - 0.75 * np.sin(np.pi * s)], axis=1)


def _zigzag(s: np.ndarray) -> np.ndarray:
    teeth = 3
    phase = (s * teeth * 2) % 2
    tri = np.where(phase < 1, phase, 2 - phase)
    return np.stack([s, 0.35 + 0.3 * tri], axis=1)


CONTOURS: tuple[Contour, ...] = (
    Contour("chord", False, _graph(lambda s: 0.3 + 0.4 * s)),
    Contour("circle", True, _polar(lambda t: 0.2 + 0 * t)),
    Contour("corner arc", False, _corner_arc),
    Contour("ellipse", True, _polar(lambda t: 0.3 * 0.18 / np.hypot(0.18 * np.cos(t - 0.5), 0.3 * np.sin(t - 0.5)))),
    Contour("wave", False, _graph(lambda s: 0.5 + 0.12 * np.sin(2 * np.pi * s))),
    Contour(
        "rounded square", True, _polar(lambda t: 0.25 / (np.abs(np.cos(t)) ** 6 + np.abs(np.sin(t)) ** 6) ** (1 / 6))
    ),
    Contour("egg", True, _polar(lambda t: 0.22 + 0.06 * np.cos(t))),
    Contour("double wave", False, _graph(lambda s: 0.5 + 0.14 * np.sin(4 * np.pi * s))),
    Contour("triangle", True, _polar(lambda t: 0.16 / np.cos(((t + np.pi / 2) % (2 * np.pi / 3)) - np.pi / 3))),
    Contour("clover", True, _polar(lambda t: 0.22 + 0.07 * np.cos(4 * t))),
    Contour("tongue", False, _u_shape),
    Contour("heart", True, _heart),
    Contour("star", True, _polar(lambda t: 0.23 + 0.08 * np.cos(5 * t))),
    Contour("zigzag", False, _zigzag),
    Contour("cross", True, _polar(lambda t: 0.2 + 0.1 * np.cos(4 * t) ** 3)),
    Contour("triple wave", False, _graph(lambda s: 0.5 + 0.15 * np.sin(6 * np.pi * s))),
    Contour("deep star", True, _polar(lambda t: 0.22 + 0.12 * np.cos(6 * t))),
)


def contour(number: int) -> Contour:
    """Contour ``number``, 1-based as in the reports."""
    if not 1 <= number <= len(CONTOURS):
        raise ValueError(f"contours are numbered 1..{len(CONTOURS)}, got {number}")
    return CONTOURS[number - 1]
