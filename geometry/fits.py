"""Geometric primitives for axis calibration: plane, circle and 3D line fits.

Every function takes metres and returns metres; residuals are per point. Wrong shapes are refused with a
ValueError naming the argument (articap.geometry.checks).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.geometry.checks import checked


@dataclass(frozen=True)
class Circle3D:
    """centre : (3,) metres ; normal : (3,) unit ; radius : float metres
    residual : (N,) float metres, distance of each point to the circle (in-plane and out-of-plane)
    arc : float radians, angle the points span about the centre
    """

    centre: np.ndarray
    normal: np.ndarray
    radius: float
    residual: np.ndarray
    arc: float

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.residual**2)))


def fit_plane(points):
    """points (N, 3) -> centroid (3,), unit normal (3,) (smallest singular direction), singular values (3,)."""
    points = checked(points, "points", ("N", 3))
    c = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[2], s


def fit_circle_2d(xy, *, iterations: int = 20):
    """Least-squares circle through (N, 2) points: algebraic (Kasa) start, then geometric Gauss-Newton.

    Returns centre (2,), radius float. The geometric step removes the Kasa bias on short arcs.
    """
    xy = checked(xy, "xy", ("N", 2))
    A = np.column_stack([xy, np.ones(len(xy))])
    b = -(xy**2).sum(axis=1)
    (D, E, F), *_ = np.linalg.lstsq(A, b, rcond=None)
    c = -0.5 * np.array([D, E])
    r = np.sqrt(max(c @ c - F, 0.0))
    for _ in range(iterations):
        diff = xy - c
        dist = np.linalg.norm(diff, axis=1)
        dist = np.where(dist > 0, dist, 1e-12)
        res = dist - r
        J = np.column_stack([-diff / dist[:, None], -np.ones(len(xy))])  # d res / d (cx, cy, r)
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        if not np.isfinite(step).all():
            break
        c = c + step[:2]
        r = r + step[2]
        if np.abs(step).max() < 1e-12:
            break
    return c, abs(float(r))


def fit_circle_3d(points, *, outlier: float | None = None, rounds: int = 2) -> Circle3D:
    """Circle through (N, 3) points: plane by SVD, circle least squares in that plane, centre back in 3D.

    outlier : metres or None; when given, points farther than max(outlier, 5 x the median residual)
        from the fitted circle are dropped and the circle refitted (`rounds` times): spikes and label
        swaps in a calibration capture must not pull the circle. Residuals are reported for all points.
    """
    points = checked(points, "points", ("N", 3))
    keep = np.ones(len(points), bool)
    c = _circle_3d(points)
    for _ in range(rounds if outlier is not None else 0):
        res = _circle_residual(points, c)
        new = res <= max(outlier, 5 * np.median(res))
        if new.sum() < max(5, len(points) // 2) or (new == keep).all():
            break
        keep = new
        c = _circle_3d(points[keep])
    return Circle3D(centre=c.centre, normal=c.normal, radius=c.radius, residual=_circle_residual(points, c), arc=c.arc)


def _circle_residual(points, c):
    rel = points - c.centre
    h = rel @ c.normal
    radial = np.linalg.norm(rel - h[:, None] * c.normal, axis=1) - c.radius
    return np.hypot(radial, h)


def _circle_3d(points) -> Circle3D:
    c0, n, _ = fit_plane(points)
    e1 = np.linalg.svd(points - c0, full_matrices=False)[2][0]
    e2 = np.cross(n, e1)
    xy = np.column_stack([(points - c0) @ e1, (points - c0) @ e2])
    cc, r = fit_circle_2d(xy)
    centre = c0 + cc[0] * e1 + cc[1] * e2
    rel = points - centre
    h = rel @ n
    radial = np.linalg.norm(rel - h[:, None] * n, axis=1) - r
    # sorted angles in (-pi, pi]; no unwrap: it shifts values past a gap > pi and breaks the order
    # (negative gaps, then a negative arc and negative weights downstream)
    ang = np.sort(np.arctan2(xy[:, 1] - cc[1], xy[:, 0] - cc[0]))
    # arc spanned = 2 pi minus the largest empty gap between sorted angles
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    arc = float(2 * np.pi - gaps.max()) if len(ang) > 1 else 0.0
    return Circle3D(centre=centre, normal=n, radius=r, residual=np.hypot(radial, h), arc=arc)


def fit_line(points, weights=None):
    """3D line through (K, 3) points (principal direction): point (3,) centroid, direction (3,) unit,
    and the RMS spread of the points along the line (metres)."""
    points = checked(points, "points", ("K", 3))
    w = np.ones(len(points)) if weights is None else checked(weights, "weights", (len(points),))
    c = (w[:, None] * points).sum(0) / w.sum()
    _, s, vt = np.linalg.svd(np.sqrt(w)[:, None] * (points - c), full_matrices=False)
    return c, vt[0], float(s[0] / np.sqrt(w.sum()))


def closest_point_on_line(point, direction, reference):
    """The point of the line (point, unit direction) closest to `reference` (3,)."""
    d = checked(direction, "direction", (3,))
    d = d / np.linalg.norm(d)
    p = checked(point, "point", (3,))
    return p + ((checked(reference, "reference", (3,)) - p) @ d) * d


def line_distance_at(point_a, dir_a, point_b, dir_b, reference):
    """Distance (metres) from line A's point closest to `reference` to line B: how far apart the lines are there."""
    point_a, dir_a = checked(point_a, "point_a", (3,)), checked(dir_a, "dir_a", (3,))
    point_b, dir_b = checked(point_b, "point_b", (3,)), checked(dir_b, "dir_b", (3,))
    qa = closest_point_on_line(point_a, dir_a, checked(reference, "reference", (3,)))
    return float(np.linalg.norm(qa - closest_point_on_line(point_b, dir_b, qa)))
