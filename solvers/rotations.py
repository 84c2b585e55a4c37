"""Batched rotation helpers: axis-angle <-> matrix (Rodrigues) and rotation about an arbitrary axis.

Matrices inside solvers, axis-angle in files (DESIGN.md). All functions take (..., 3) / (..., 3, 3).
"""
from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([z, -w, y, w, z, -x, -y, x, z], axis=-1).reshape(v.shape[:-1] + (3, 3))


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """rotvec : (..., 3) float, radians -> (..., 3, 3) rotation matrices."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(rotvec, axis=-1)[..., None, None]
    K = skew(rotvec)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """R : (..., 3, 3) rotation matrices -> (..., 3) axis-angle, angle in [0, pi]."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    out = np.full((flat.shape[0], 3), np.nan)
    ok = np.isfinite(flat).all(axis=(1, 2))
    if ok.any():
        out[ok] = Rotation.from_matrix(flat[ok]).as_rotvec()
    return out.reshape(R.shape[:-2] + (3,))


def rotate_about_axis(points: np.ndarray, axis_point: np.ndarray, axis_direction: np.ndarray,
                      angle: np.ndarray) -> np.ndarray:
    """Rotate points about the line (p, d) by angle (right-handed about d).

    points : (N, 3) or (T, N, 3) float, metres
    axis_point : (3,) ; axis_direction : (3,) (normalised here)
    angle : scalar or (T,) float, radians -> (T, N, 3) when angle is (T,), else points' shape
    """
    p = np.asarray(axis_point, dtype=np.float64)
    d = np.asarray(axis_direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    angle = np.asarray(angle, dtype=np.float64)
    R = axis_angle_to_matrix(angle[..., None] * d)  # (..., 3, 3)
    pts = np.asarray(points, dtype=np.float64) - p
    if angle.ndim == 0:
        return pts @ R.T + p
    if pts.ndim == 2:  # the same points at every angle
        return np.einsum("tij,nj->tni", R, pts) + p
    return np.einsum("tij,tnj->tni", R, pts) + p
