"""ARCTIC's object pose rows (`<sequence>.object.npy`): writing them from a solution, posing meshes by them.

ARCTIC's object.npy row is [arti, rot (3), trans (3, mm)] and poses its meshes (given in ARCTIC's
canonical frame, where the top part turns about the line through the origin along -z) as
    top:    R(rot) @ rotz(-arti) @ v + trans / 1000,     bottom: R(rot) @ v + trans / 1000
(zc-alexfan/arctic, common/object_tensors.py: quat_arti from z_axis = (0, 0, -1) times the angle).
articap's canonical frame has the axis (p, d) from the calibration; A(x) = A_R x + A_t takes it to
ARCTIC's (articap.calib.axis.arctic_transform), so the exported pose is R_arc = R A_R^T,
t_arc = t - R_arc A_t.

This module sits with the ARCTIC reader (capture/formats/arctic.py) on the capture floor, so it takes
its inputs by their array attributes and imports no solver or calibration type:
  solution : anything with arti (T,) radians, R (T, 3, 3), trans (T, 3) metres, valid (T,) bool
             (an articap.solvers.object_solve.ObjectSolution)
  calib    : anything with arctic_rotation (3, 3) and arctic_translation (3,) metres
             (an articap.calib.axis.AxisCalibration), or None for a rigid object (A = identity)
"""
from __future__ import annotations

import numpy as np

from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle


def _arctic_transform(calib):
    if calib is None:
        return np.eye(3), np.zeros(3)
    return np.asarray(calib.arctic_rotation, dtype=np.float64), np.asarray(calib.arctic_translation, dtype=np.float64)


def arctic_rows(solution, calib=None) -> np.ndarray:
    """ARCTIC object.npy rows: float32 (T, 7) [arti, rot (3), trans (3, mm)], NaN in invalid frames.

    The pose is expressed for meshes in ARCTIC's frame (the canonical meshes moved by the calibration's
    arctic transform A); a rigid object (calib None) is exported as is with arti 0.
    """
    A_R, A_t = _arctic_transform(calib)
    R_arc = solution.R @ A_R.T
    t_arc = solution.trans - np.einsum("tij,j->ti", R_arc, A_t)
    out = np.column_stack([solution.arti, matrix_to_axis_angle(R_arc), 1000.0 * t_arc])
    out[~np.asarray(solution.valid, bool)] = np.nan
    return out.astype(np.float32)


def to_arctic_frame(vertices, calib=None) -> np.ndarray:
    """Canonical points (V, 3) metres -> ARCTIC's object frame (V, 3): A_R v + A_t (identity for rigid)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if calib is None:
        return vertices.copy()
    A_R, A_t = _arctic_transform(calib)
    return vertices @ A_R.T + A_t


def pose_arctic(rows, vertices, part) -> np.ndarray:
    """Pose points given in ARCTIC's object frame the way ARCTIC does (common/object_tensors.py).

    rows : (T, 7) [arti, rot, trans mm] ; vertices : (V, 3) metres ; part : "top"/"moving" or "bottom"/"base"
    -> (T, V, 3) metres.
    """
    rows = np.asarray(rows, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    R = axis_angle_to_matrix(rows[:, 1:4])
    if part in ("top", "moving"):
        Ra = axis_angle_to_matrix(rows[:, :1] * np.array([0.0, 0.0, -1.0]))
        v = np.einsum("tij,vj->tvi", Ra, v)
        return np.einsum("tij,tvj->tvi", R, v) + rows[:, None, 4:7] / 1000.0
    return np.einsum("tij,vj->tvi", R, v) + rows[:, None, 4:7] / 1000.0


def solution_from_arctic(rows):
    """ARCTIC rows (T, 7) -> (arti (T,) radians, R (T, 3, 3), trans (T, 3) metres) in ARCTIC's frame (for truth)."""
    rows = np.asarray(rows, dtype=np.float64)
    return rows[:, 0].copy(), axis_angle_to_matrix(rows[:, 1:4]), rows[:, 4:7] / 1000.0
