"""Plane geometry of cutting: where a tool stroke crosses springs, and how far a cut is from its contour.

The error is the area of the symmetric difference between the region the desired contour encloses and the
region the achieved cut encloses, both in the material frame (the sheet at time 0). It is computed exactly
along horizontal scanlines: under the even-odd rule a point lies in exactly one of two regions iff a ray
from it crosses the two boundaries an odd number of times in total, so on each scanline the symmetric
difference is the sum of every other gap between the merged, sorted crossings of both polygons. Identical
polygons give identical crossings, so a perfect cut scores exactly zero.
"""

from __future__ import annotations

import numpy as np


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def stroke_crossings(
    a: np.ndarray, b: np.ndarray, p: np.ndarray, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which segments a[k]->b[k] the stroke p->q crosses: (indices, where along the stroke in [0, 1), where
    along the segment in [0, 1]).

    The stroke is half-open at q, so consecutive strokes never cut the same crossing twice.
    """
    r, s = b - a, q - p
    denom = _cross(r, s)
    ok = np.abs(denom) > 1e-12
    safe = np.where(ok, denom, 1.0)
    along_spring = _cross(p - a, s) / safe
    along_stroke = _cross(p - a, r) / safe
    hit = ok & (along_spring >= 0) & (along_spring <= 1) & (along_stroke >= 0) & (along_stroke < 1)
    return np.flatnonzero(hit), along_stroke[hit], along_spring[hit]


def _perimeter_position(point: np.ndarray, width: float, height: float) -> float:
    """Counter-clockwise arc position of the box-edge point nearest ``point``, from (0, 0)."""
    x, y = float(np.clip(point[0], 0, width)), float(np.clip(point[1], 0, height))
    gaps = [y, width - x, height - y, x]  # bottom, right, top, left
    edge = int(np.argmin(gaps))
    return [x, width + y, 2 * width + height - x, 2 * (width + height) - y][edge]


def _perimeter_point(position: float, width: float, height: float) -> np.ndarray:
    position %= 2 * (width + height)
    if position <= width:
        return np.array([position, 0.0])
    if position <= width + height:
        return np.array([width, position - width])
    if position <= 2 * width + height:
        return np.array([2 * width + height - position, height])
    return np.array([0.0, 2 * (width + height) - position])


def region(points: np.ndarray, closed: bool, width: float, height: float) -> np.ndarray:
    """The polygon a cut encloses: itself if closed, else closed counter-clockwise along the box's edges.

    Which side of an open cut counts as "the region" does not matter: within the box, the symmetric
    difference of two regions equals that of their complements.
    """
    if closed or len(points) < 2:
        return points
    start = _perimeter_position(points[0], width, height)
    end = _perimeter_position(points[-1], width, height)
    total = 2 * (width + height)
    span = (start - end) % total
    corners = np.array([width, width + height, 2 * width + height, total])
    passed = sorted(((c - end) % total, c) for c in corners if 0 < (c - end) % total < span)
    walk = [_perimeter_point(end, width, height)]
    walk += [_perimeter_point(c, width, height) for _, c in passed]
    walk.append(_perimeter_point(start, width, height))
    return np.vstack([points, np.array(walk)])


def _scan_crossings(polygon: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """[rows, edges] x where each scanline crosses each edge of the closed ring; NaN where it does not."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    y0, y1 = a[:, 1][None, :], b[:, 1][None, :]
    y = ys[:, None]
    spans = ((y0 <= y) & (y < y1)) | ((y1 <= y) & (y < y0))
    slope = (b[:, 0] - a[:, 0]) / np.where(y1 == y0, 1.0, y1 - y0)
    x = a[:, 0][None, :] + (y - y0) * slope
    return np.where(spans, x, np.nan)


def symmetric_difference(first: np.ndarray, second: np.ndarray, height: float, dy: float = 0.2) -> float:
    """Area (mm^2) of the symmetric difference of two polygons inside [0, height] in y, even-odd rule."""
    if len(first) < 3 and len(second) < 3:
        return 0.0
    ys = np.arange(dy / 2, height, dy)
    rings = [_scan_crossings(poly, ys) for poly in (first, second) if len(poly) >= 3]
    xs = np.sort(np.concatenate(rings, axis=1), axis=1)  # NaN sorts last
    gaps = xs[:, 1::2] - xs[:, 0::2][:, : xs[:, 1::2].shape[1]]
    return float(np.nansum(gaps) * dy)


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray, closed: bool) -> np.ndarray:
    """Distance from each point to the nearest segment of the polyline (closed: last joins first)."""
    a = polyline if closed else polyline[:-1]
    b = np.roll(polyline, -1, axis=0) if closed else polyline[1:]
    d = b - a
    t = np.einsum("pkj,kj->pk", points[:, None, :] - a[None], d) / np.maximum(np.einsum("kj,kj->k", d, d), 1e-12)
    nearest = a[None] + np.clip(t, 0, 1)[..., None] * d[None]
    return np.asarray(np.min(np.linalg.norm(points[:, None, :] - nearest, axis=2), axis=1))


def contains(polygon: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Whether each point lies inside the closed ring (even-odd rule: crossings of a ray to its left)."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    y = points[:, 1:2]
    spans = ((a[:, 1] <= y) & (y < b[:, 1])) | ((b[:, 1] <= y) & (y < a[:, 1]))
    slope = (b[:, 0] - a[:, 0]) / np.where(b[:, 1] == a[:, 1], 1.0, b[:, 1] - a[:, 1])
    x = a[:, 0] + (y - a[:, 1]) * slope
    return np.asarray(np.sum(spans & (x < points[:, 0:1]), axis=1) % 2 == 1)


def area(polygon: np.ndarray) -> float:
    """Area of a simple polygon (shoelace)."""
    return 0.5 * abs(float(np.sum(_cross(polygon, np.roll(polygon, -1, axis=0)))))
