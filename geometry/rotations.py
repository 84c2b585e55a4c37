"""Batched rotation helpers: axis-angle <-> matrix (Rodrigues), the SO(3) logarithm and right Jacobians,
and rotation about an arbitrary axis.

Matrices inside solvers, axis-angle in files. All functions take (..., 3) / (..., 3, 3); other shapes
are refused with a ValueError naming the argument (articap.geometry.checks).

Right Jacobian of SO(3): exp(phi + d) = exp(phi) exp(J_r(phi) d) to first order in d, so a local
(right) increment delta = J_r(phi) d; its inverse maps increments back, log(exp(phi) exp(delta)) =
phi + J_r(phi)^-1 delta. With K = [phi]x and t = |phi|:
  J_r      = I - (1 - cos t) / t^2 K + (t - sin t) / t^3 K^2
  J_r^-1   = I + K / 2 + (1 / t^2 - (1 + cos t) / (2 t sin t)) K^2
(series below 1e-4 rad). The left Jacobian is J_r(-phi) = J_r(phi)^T.
"""
from __future__ import annotations

import numpy as np

from articap.geometry.checks import check_shape, checked


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    check_shape(np.shape(v), "v", ("...", 3))
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([z, -w, y, w, z, -x, -y, x, z], axis=-1).reshape(v.shape[:-1] + (3, 3))


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """rotvec : (..., 3) float, radians -> (..., 3, 3) rotation matrices."""
    rotvec = checked(rotvec, "rotvec", ("...", 3))
    theta = np.linalg.norm(rotvec, axis=-1)[..., None, None]
    K = skew(rotvec)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """R : (..., 3, 3) rotation matrices -> (..., 3) axis-angle, angle in [0, pi]; NaN stays NaN.

    The skew-part formula (fast, vectorised), with scipy only near pi where it loses precision.
    """
    R = checked(R, "R", ("...", 3, 3))
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    angle = np.arccos(np.clip((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) / 2.0, -1.0, 1.0))
    small = angle < 1e-4
    scale = np.where(small, 0.5 + angle**2 / 12.0, angle / (2.0 * np.sin(np.where(small, 1.0, angle))))
    out = v * scale[..., None]
    near_pi = angle > 3.0  # sin(angle) small: v carries too little of the axis
    if np.any(near_pi):
        from scipy.spatial.transform import Rotation

        out[near_pi] = Rotation.from_matrix(R[near_pi]).as_rotvec()
    return out


log_so3 = matrix_to_axis_angle  # the SO(3) logarithm, named as the Lie-group maths reads


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """(..., 3) radians -> (..., 3, 3): d exp(phi + d) = exp(phi) [J_r(phi) d]x at d = 0."""
    phi = checked(phi, "phi", ("...", 3))
    t = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = skew(phi)
    small = t < 1e-4
    safe = np.where(small, 1.0, t)
    a = np.where(small, 0.5 - t**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0 - t**2 / 120.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) - a * K + b * (K @ K)


def so3_right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """(..., 3) radians -> (..., 3, 3): d log(exp(phi) exp(delta)) / d delta at delta = 0."""
    check_shape(np.shape(phi), "phi", ("...", 3))
    theta = np.linalg.norm(phi, axis=-1)
    K = skew(phi)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    c = np.where(small, 1.0 / 12.0 + theta**2 / 720.0,
                 1.0 / t**2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(np.where(small, 1.0, t))))
    return np.eye(3) + 0.5 * K + c[..., None, None] * (K @ K)


def rotate_about_axis(points: np.ndarray, axis_point: np.ndarray, axis_direction: np.ndarray,
                      angle: np.ndarray) -> np.ndarray:
    """Rotate points about the line (p, d) by angle (right-handed about d).

    points : (N, 3) or (T, N, 3) float, metres ((..., 3) with a scalar angle)
    axis_point : (3,) ; axis_direction : (3,) (normalised here)
    angle : scalar or (T,) float, radians -> (T, N, 3) when angle is (T,), else points' shape
    """
    p = checked(axis_point, "axis_point", (3,))
    d = checked(axis_direction, "axis_direction", (3,))
    d = d / np.linalg.norm(d)
    angle = checked(angle, "angle", (), ("T",))
    if angle.ndim == 0:
        points = checked(points, "points", ("...", 3))
    else:
        points = checked(points, "points", ("N", 3), (len(angle), "N", 3))
    R = axis_angle_to_matrix(angle[..., None] * d)  # (..., 3, 3)
    pts = points - p
    if angle.ndim == 0:
        return pts @ R.T + p
    if pts.ndim == 2:  # the same points at every angle
        return np.einsum("tij,nj->tni", R, pts) + p
    return np.einsum("tij,tnj->tni", R, pts) + p
