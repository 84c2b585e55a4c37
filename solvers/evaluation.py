"""Errors of solved objects and fitted hands against ground truth (simulated or a dataset's own).

Pure functions of arrays and solver results, no files. Conventions: metres and radians in, the
returned numbers in the units their names say (``_mm``, ``_deg``); hand errors stay in metres.

- `object_errors`: an object solution against its truth pose, articulation and axis;
- `mpjpe`: root-relative mean per-joint position error of a hand (ARCTIC's MPJPE);
- `rest_shape_error`: the distance of two hand shapes' rest-pose vertices.
"""
from __future__ import annotations

import numpy as np

from articap.geometry.fits import line_distance_at
from articap.geometry.rotations import axis_angle_to_matrix

from .lbs import LBSModel
from .object_solve import pose_part


def object_errors(obj, solution, calib, truth) -> dict:
    """Errors of an object solution against ground truth (arrays, no files).

    obj : articap.solvers.objects.ArticulatedObject ; solution : articap.solvers.object_solve.ObjectSolution
    calib : articap.calib.axis.AxisCalibration (None for a rigid object)
    truth : dict with arti (T,) radians, rot (T, 3) axis-angle, trans (T, 3) metres, and for articulated
        objects axis_point (3,), axis_direction (3,) (articap.sim.captures's truth dict)
    Returns dict: frames, valid (counts); rot_mean_deg, trans_mean_mm (base pose, valid frames);
    vertex_mean_mm, vertex_max_mm (mesh vertices of both parts, valid frames); for an articulated object
    also axis_direction_deg, axis_distance_mm (the axes' distance at the object's centre), arti_mae_deg.
    """
    v = solution.valid
    R_true = axis_angle_to_matrix(np.asarray(truth["rot"], dtype=np.float64))
    t_true = np.asarray(truth["trans"], dtype=np.float64)
    out = {"frames": int(len(v)), "valid": int(v.sum())}
    dR = np.einsum("tji,tjk->tik", R_true[v], solution.R[v])
    cosang = np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)
    out["rot_mean_deg"] = float(np.degrees(np.arccos(cosang)).mean())
    out["trans_mean_mm"] = float(1000 * np.linalg.norm(solution.trans[v] - t_true[v], axis=1).mean())
    errs = []
    for part in obj.meshes:
        verts = np.asarray(obj.meshes[part].vertices, dtype=np.float64)
        if part == "moving":
            est = pose_part(verts, part, solution.R[v], solution.trans[v], solution.arti[v], calib)
            tru = pose_part(verts, part, R_true[v], t_true[v], np.asarray(truth["arti"])[v],
                            axis_point=truth["axis_point"], axis_direction=truth["axis_direction"])
        else:
            est = pose_part(verts, part, solution.R[v], solution.trans[v], np.zeros(v.sum()))
            tru = pose_part(verts, part, R_true[v], t_true[v], np.zeros(v.sum()))
        errs.append(np.linalg.norm(est - tru, axis=2))
    e = np.concatenate(errs, axis=1) if errs else np.zeros((0, 0))
    out["vertex_mean_mm"] = float(1000 * e.mean()) if e.size else float("nan")
    out["vertex_max_mm"] = float(1000 * e.max()) if e.size else float("nan")
    if not obj.is_rigid:
        out.update(axis_errors(obj, calib, truth))
        out["arti_mae_deg"] = float(np.degrees(np.abs(solution.arti[v] - np.asarray(truth["arti"])[v])).mean())
    return out


def axis_errors(obj, calib, truth) -> dict:
    """A calibrated axis against the true one (truth: axis_point, axis_direction): axis_direction_deg, and
    axis_distance_mm, the axes' distance at the object's centre (mean of its mesh vertices)."""
    dt = np.asarray(truth["axis_direction"], dtype=np.float64)
    dt = dt / np.linalg.norm(dt)
    centre = np.concatenate([np.asarray(m.vertices) for m in obj.meshes.values()]).mean(axis=0)
    return {"axis_direction_deg": float(np.degrees(np.arccos(np.clip(calib.axis_direction @ dt, -1, 1)))),
            "axis_distance_mm": 1000 * line_distance_at(truth["axis_point"], dt, calib.axis_point,
                                                        calib.axis_direction, centre)}


def mpjpe(joints: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Root-relative mean per-joint position error, as ARCTIC's evaluation defines it: both hands
    translated to their wrist (joint 0), then the distance averaged over every joint (all 21 with the
    fingertips) and the valid frames.

    joints, truth : (T, K, 3) float, metres ; valid : (T,) bool or None (all frames)
    returns (mean error, metres; NaN when no frame is valid), (T, K) per-joint errors, metres
    """
    joints, truth = np.asarray(joints, float), np.asarray(truth, float)
    e = np.linalg.norm((joints - joints[:, :1]) - (truth - truth[:, :1]), axis=-1)
    sel = e if valid is None else e[np.asarray(valid, bool)]
    return (float(sel.mean()) if sel.size else float("nan")), e


def rest_shape_error(model: LBSModel, shape_fit: np.ndarray, shape_true: np.ndarray) -> float:
    """Mean distance (metres) between the vertices of two shapes' rest-pose (zero pose) hands, each
    relative to its own wrist joint: a shape error free of the fit's translation.

    model : the LBSModel both shapes belong to ; shape_fit, shape_true : (S,) shape coefficients
    """
    def rel(b):
        v = model.v_template + model.shapedirs @ np.asarray(b, float)
        return v - (model.J_regressor @ v)[0]
    return float(np.linalg.norm(rel(shape_fit) - rel(shape_true), axis=1).mean())
