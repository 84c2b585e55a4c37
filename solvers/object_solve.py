"""Whole-object solve: base 6D pose by Kabsch, articulation by projection, posed meshes, ARCTIC export.

Pure functions of arrays and an ArticulatedObject (+ its AxisCalibration for a two-part object);
pipelines/commands/object.py is the file edge.

ARCTIC's object.npy row is [arti, rot (3), trans (3, mm)] and poses its meshes (given in ARCTIC's
canonical frame, where the top part turns about the line through the origin along -z) as
    top:    R(rot) @ rotz(-arti) @ v + trans / 1000,     bottom: R(rot) @ v + trans / 1000
(zc-alexfan/arctic, common/object_tensors.py: quat_arti from z_axis = (0, 0, -1) times the angle).
Our canonical frame has the axis (p, d) from the calibration; A(x) = A_R x + A_t takes it to ARCTIC's
(calib.axis.arctic_transform), so the exported pose is R_arc = R A_R^T, t_arc = t - R_arc A_t.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.errors import CalibrationError, LayoutError, MarkerDataError

from .articulation import solve_articulation
from .rigid import fill_from_rigid, solve_rigid
from .rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotate_about_axis


@dataclass(frozen=True, eq=False)
class ObjectSolution:
    """Per-frame solution of one object.

    arti : (T,) float radians, unwrapped; 0 for a rigid object; NaN where not solved
    rot : (T, 3) axis-angle of R (canonical -> world), radians ; R : (T, 3, 3) ; trans : (T, 3) metres
    valid : (T,) bool, base pose and articulation both solved
    base_valid : (T,) bool, >= 3 non-collinear base markers (rot/trans finite there)
    residual_mm : (T,) float, RMS distance (mm) of the markers used to the solved object; NaN if invalid
    marker_residual : (T, M) float metres per marker (NaN where unseen) ; used, rejected : (T, M) bool
    labels : (M,) marker labels in column order (the object's)
    """

    arti: np.ndarray
    rot: np.ndarray
    R: np.ndarray
    trans: np.ndarray
    valid: np.ndarray
    base_valid: np.ndarray
    residual_mm: np.ndarray
    marker_residual: np.ndarray
    used: np.ndarray
    rejected: np.ndarray
    labels: tuple

    def summary(self) -> dict:
        """Counts and residual statistics for reports."""
        v = self.valid
        r = self.residual_mm[v]
        return {
            "frames": int(len(v)), "valid": int(v.sum()), "invalid": int((~v).sum()),
            "residual_mm_median": float(np.median(r)) if len(r) else float("nan"),
            "residual_mm_p95": float(np.percentile(r, 95)) if len(r) else float("nan"),
            "residual_mm_max": float(r.max()) if len(r) else float("nan"),
            "rejected_markers": int(self.rejected.sum()),
        }


def solve_object(obj, positions, visible=None, calib=None, *, outlier_mm: float = 3.0,
                 refine: int = 2) -> ObjectSolution:
    """Solve base pose and articulation per frame.

    obj : solvers.objects.ArticulatedObject ; calib : calib.axis.AxisCalibration (None for a rigid object)
    positions : (T, M, 3) float metres in obj.marker_labels order, NaN where unseen ; visible : (T, M) bool or None
    outlier_mm : a marker farther than this from the solved object is dropped for that frame (reported)
    refine : Gauss-Newton iterations of the joint 7-dof polish on all inlier markers (`refine_pose`),
        started from Kabsch + projection; 0 keeps the pure Kabsch + projection answer
    Rigid-body gap fill of the base markers is `filled_positions(obj, positions, solution)`.
    """
    positions = np.asarray(positions, dtype=np.float64)
    M = len(obj.marker_labels)
    if positions.ndim != 3 or positions.shape[1:] != (M, 3):
        raise MarkerDataError(f"object {obj.name}: expected positions of shape (T, {M}, 3), got {positions.shape}")
    if visible is not None:
        positions = np.where(np.asarray(visible, bool)[..., None], positions, np.nan)
    T = positions.shape[0]
    b, m = obj.part_mask("base"), obj.part_mask("moving")
    base = solve_rigid(obj.marker_positions[b], positions[:, b], outlier_mm=outlier_mm)
    R, t = base.R, base.t
    used = np.zeros((T, M), bool)
    rejected = np.zeros((T, M), bool)
    resid = np.full((T, M), np.nan)
    used[:, b], rejected[:, b], resid[:, b] = base.used, base.rejected, base.residual
    if obj.is_rigid or not m.any():
        arti = np.where(base.valid, 0.0, np.nan)
        valid = base.valid.copy()
    else:
        if calib is None:
            raise CalibrationError(f"object {obj.name} has a moving part: it needs its axis calibration (run articap calibrate)")
        p, d = calib.axis_point, calib.axis_direction
        rest, base_rest = obj.marker_positions[m], obj.marker_positions[b]
        mov, xb = positions[:, m], positions[:, b]
        seen_m = np.isfinite(mov).all(axis=2)
        seen_b = np.isfinite(xb).all(axis=2)
        thr = outlier_mm / 1000.0
        arti, valid, _ = solve_articulation(mov, None, R, t, rest, p, d)  # median: robust to a bad marker
        r_m = np.linalg.norm(mov - _posed_moving(R, t, rest, p, d, arti), axis=2)
        use_b = base.used.copy()
        if refine:
            # Kabsch on the base alone can be a few mm off at the far end of the moving part: gate loosely
            use_m = seen_m & (r_m <= 4 * thr)
            for _ in range(3):
                R, t, arti = refine_pose(base_rest, np.where(use_b[..., None], xb, np.nan), rest,
                                         np.where(use_m[..., None], mov, np.nan), R, t,
                                         np.where(valid & base.valid, arti, np.nan), p, d, iterations=refine)
                r_b = _distance(xb, base_rest, R, t)
                r_m = np.linalg.norm(mov - _posed_moving(R, t, rest, p, d, arti), axis=2)
                # inliers judged against the joint fit; a base marker Kabsch dropped may come back
                new_b = seen_b & (r_b <= thr) & base.valid[:, None]
                new_b = np.where((new_b.sum(axis=1) >= 3)[:, None], new_b, use_b)
                new_m = seen_m & (r_m <= thr)
                if (new_b == use_b).all() and (new_m == use_m).all():
                    break
                use_b, use_m = new_b, new_m
            resid[:, b] = np.where(base.valid[:, None] & seen_b, r_b, np.nan)
        else:
            use_m = seen_m & (r_m <= thr)
            if (seen_m & ~use_m).any():
                arti, valid, _ = solve_articulation(np.where(use_m[..., None], mov, np.nan), None, R, t, rest, p, d)
                r_m = np.linalg.norm(mov - _posed_moving(R, t, rest, p, d, arti), axis=2)
        valid = valid & base.valid & use_m.any(axis=1)
        used[:, b] = use_b & valid[:, None]
        rejected[:, b] = seen_b & ~use_b & base.valid[:, None]
        used[:, m] = use_m & valid[:, None]
        rejected[:, m] = seen_m & ~use_m & valid[:, None]
        resid[:, m] = np.where(valid[:, None], r_m, np.nan)
    arti = np.where(valid, arti, np.nan)
    r2 = np.where(used, resid, 0.0) ** 2
    n = used.sum(axis=1)
    residual_mm = np.where(valid, 1000.0 * np.sqrt(r2.sum(axis=1) / np.maximum(n, 1)), np.nan)
    return ObjectSolution(arti=arti, rot=matrix_to_axis_angle(R), R=R, trans=t, valid=valid,
                          base_valid=base.valid, residual_mm=residual_mm, marker_residual=resid,
                          used=used & valid[:, None], rejected=rejected, labels=tuple(obj.marker_labels))


def refine_pose(base_rest, base_obs, moving_rest, moving_obs, R, t, arti, axis_point, axis_direction, *,
                iterations: int = 2, damping: float = 1e-9):
    """Joint Gauss-Newton polish of (R, t, arti) per frame on all markers, batched over frames.

    Minimises sum_base |x - (R s + t)|^2 + sum_moving |x - (R rot(d, p, w) s + t)|^2: the maximum
    likelihood pose under isotropic noise. Kabsch on the base alone cannot see a rotation about the
    line of nearly collinear base markers (a scissors half); the moving markers can, through the axis.
    base_rest (B, 3), moving_rest (K, 3) canonical ; base_obs (T, B, 3), moving_obs (T, K, 3) world with
    NaN where unused ; R (T, 3, 3), t (T, 3), arti (T,) the start (frames with NaN arti are left alone).
    Update: R <- exp(dw) R (about the object origin), t <- t + dt, w <- w + dw_arti; the 7x7 normal
    equations are built from per-marker sums (no (T, M, 3, 7) Jacobian) and solved batched.
    Returns R, t, arti.
    """
    p = np.asarray(axis_point, dtype=np.float64)
    d = np.asarray(axis_direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    ok = np.isfinite(arti) & np.isfinite(t).all(axis=1)
    idx = np.flatnonzero(ok)
    if not len(idx):
        return R, t, arti
    R, t, arti = R.copy(), t.copy(), arti.copy()
    Rk, tk, wk = R[idx], t[idx], arti[idx]
    xb, xm = base_obs[idx], moving_obs[idx]
    ub = np.isfinite(xb).all(axis=2)
    um = np.isfinite(xm).all(axis=2)
    xb = np.where(ub[..., None], xb, 0.0)
    xm = np.where(um[..., None], xm, 0.0)
    n = len(idx)
    for _ in range(iterations):
        qm = rotate_about_axis(moving_rest, p, d, wk)                  # (n, K, 3) canonical
        ab = np.einsum("tij,bj->tbi", Rk, base_rest)                   # R s, base
        am = np.einsum("tij,tkj->tki", Rk, qm)                         # R q(w), moving
        bm = np.einsum("tij,tkj->tki", Rk, np.cross(d, qm - p))        # d y / d w
        eb = np.where(ub[..., None], xb - ab - tk[:, None], 0.0)
        em = np.where(um[..., None], xm - am - tk[:, None], 0.0)
        a = np.concatenate([ab, am], axis=1)
        e = np.concatenate([eb, em], axis=1)
        u = np.concatenate([ub, um], axis=1).astype(np.float64)
        b = np.concatenate([np.zeros_like(ab), bm], axis=1)
        ua = u[..., None] * a
        H = np.zeros((n, 7, 7))
        aa = (ua * a).sum(axis=(1, 2))
        H[:, :3, :3] = aa[:, None, None] * np.eye(3) - np.einsum("tmi,tmj->tij", ua, a)
        S = ua.sum(axis=1)                                             # sum u a -> skew block
        K = np.zeros((n, 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -S[:, 2], S[:, 1], -S[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = S[:, 2], -S[:, 1], S[:, 0]
        H[:, :3, 3:6] = K
        H[:, 3:6, :3] = K.transpose(0, 2, 1)
        H[:, 3:6, 3:6] = u.sum(axis=1)[:, None, None] * np.eye(3)
        ub_ = u[..., None] * b
        H[:, :3, 6] = H[:, 6, :3] = np.cross(ua, b).sum(axis=1)
        H[:, 3:6, 6] = H[:, 6, 3:6] = ub_.sum(axis=1)
        H[:, 6, 6] = (ub_ * b).sum(axis=(1, 2))
        g = np.concatenate([np.cross(ua, e).sum(axis=1), (u[..., None] * e).sum(axis=1),
                            (ub_ * e).sum(axis=(1, 2))[:, None]], axis=1)
        H += damping * np.eye(7)
        step = np.linalg.solve(H, g[..., None])[..., 0]
        Rk = np.matmul(axis_angle_to_matrix(step[:, :3]), Rk)
        tk = tk + step[:, 3:6]
        wk = wk + step[:, 6]
    R[idx], t[idx], arti[idx] = Rk, tk, wk
    return R, t, arti


def _distance(x, source, R, t):
    """(T, M) distance between world points x and the rigidly posed source (NaN where x is missing)."""
    return np.linalg.norm(x - (np.einsum("tij,mj->tmi", R, source) + t[:, None]), axis=2)


def _posed_moving(R, t, rest, p, d, arti):
    """(T, K, 3) world positions of the moving markers at the solved pose and articulation."""
    can = rotate_about_axis(rest, p, d, np.where(np.isfinite(arti), arti, 0.0))
    out = np.einsum("tij,tkj->tki", R, can) + t[:, None]
    return np.where(np.isfinite(arti)[:, None, None], out, np.nan)


def match_labels(wanted, labels):
    """Column of each wanted label in `labels`: exact match first, else the unique label whose part
    after the last ':' matches (Vicon writes "Subject:marker"). -> dict wanted label -> column."""
    exact = {s: i for i, s in enumerate(labels)}
    short: dict = {}
    for i, s in enumerate(labels):
        short.setdefault(s.rsplit(":", 1)[-1], []).append(i)
    out = {}
    for w in wanted:
        if w in exact:
            out[w] = exact[w]
        elif len(short.get(w, [])) == 1:
            out[w] = short[w][0]
    return out


def stream_positions(obj, stream):
    """Columns of a MarkerStream in obj.marker_labels order: (T, M, 3) metres, NaN where unseen.

    Labels match exactly or after a "Subject:" prefix (match_labels). A marker of the object absent
    from the capture is never seen (the caller warns); fewer than 3 base markers present at all is
    an error naming the missing labels. Returns positions, missing labels (list).
    """
    cols = match_labels(obj.marker_labels, stream.labels)
    missing = [s for s in obj.marker_labels if s not in cols]
    base_missing = [s for s in obj.labels_of("base") if s not in cols]
    if len(obj.labels_of("base")) - len(base_missing) < 3:
        src = stream.meta.get("source", "capture")
        raise LayoutError(f"{src}: object {obj.name}: base markers {base_missing} are not in the capture "
                          f"(it has {len(stream.labels)} labels, e.g. {list(stream.labels[:4])}); check the marker labels")
    T = stream.n_frames
    out = np.full((T, len(obj.marker_labels), 3), np.nan)
    for j, s in enumerate(obj.marker_labels):   # loop over labels (a dozen), not frames
        if s in cols:
            i = cols[s]
            out[:, j] = np.where(stream.visible[:, i, None], stream.positions[:, i], np.nan)
    return out, missing


def filled_positions(obj, positions, solution):
    """Rigid-body gap fill of the base markers: (T, M, 3) with missing base markers of valid frames
    placed on the solved body, and the (T, M) bool mask of what was filled."""
    positions = np.array(positions, dtype=np.float64)
    b = obj.part_mask("base")
    filled = np.zeros(positions.shape[:2], bool)
    pos_b, f_b = fill_from_rigid(obj.marker_positions[b], positions[:, b], solution.R, solution.trans)
    positions[:, b] = pos_b
    filled[:, b] = f_b
    return positions, filled


def posed_vertices(obj, solution, calib=None, part: str = "base"):
    """World vertices of a part: (T, V, 3) float metres, NaN in invalid frames."""
    if part not in obj.meshes:
        raise LayoutError(f"object {obj.name} has no part {part!r} (parts: {sorted(obj.meshes)})")
    v = np.asarray(obj.meshes[part].vertices, dtype=np.float64)
    return pose_part(v, part, solution.R, solution.trans, solution.arti, calib)


def pose_part(vertices, part, R, t, arti, calib=None, axis_point=None, axis_direction=None):
    """Pose canonical points of `part` by (R, t) and, for the moving part, arti about the axis.

    vertices : (V, 3) ; R : (T, 3, 3) ; t : (T, 3) metres ; arti : (T,) radians
    The axis comes from calib, or axis_point / axis_direction (e.g. ground truth).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if part == "moving":
        p = calib.axis_point if axis_point is None else axis_point
        d = calib.axis_direction if axis_direction is None else axis_direction
        can = rotate_about_axis(vertices, p, d, np.where(np.isfinite(arti), arti, 0.0))
        out = np.einsum("tij,tvj->tvi", R, can) + t[:, None]
    else:
        out = np.einsum("tij,vj->tvi", R, vertices) + t[:, None]
    ok = np.isfinite(arti) & np.isfinite(t).all(axis=1)
    return np.where(ok[:, None, None], out, np.nan)


# -- ARCTIC export -------------------------------------------------------------------------------

def arctic_rows(solution, calib=None):
    """ARCTIC object.npy rows: float32 (T, 7) [arti, rot (3), trans (3, mm)], NaN in invalid frames.

    The pose is expressed for meshes in ARCTIC's frame (the canonical meshes moved by the calibration's
    arctic transform A); a rigid object (calib None) is exported as is with arti 0.
    """
    if calib is None:
        A_R, A_t = np.eye(3), np.zeros(3)
    else:
        A_R, A_t = calib.arctic_rotation, calib.arctic_translation
    R_arc = solution.R @ A_R.T
    t_arc = solution.trans - np.einsum("tij,j->ti", R_arc, A_t)
    out = np.column_stack([solution.arti, matrix_to_axis_angle(R_arc), 1000.0 * t_arc])
    out[~solution.valid] = np.nan
    return out.astype(np.float32)


def to_arctic_frame(vertices, calib=None):
    """Canonical points (V, 3) -> ARCTIC's object frame (V, 3): A_R v + A_t (identity for rigid)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if calib is None:
        return vertices.copy()
    return vertices @ calib.arctic_rotation.T + calib.arctic_translation


def pose_arctic(rows, vertices, part):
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
    """ARCTIC rows (T, 7) -> (arti (T,), R (T,3,3), trans (T,3) metres) in ARCTIC's frame (for truth)."""
    rows = np.asarray(rows, dtype=np.float64)
    return rows[:, 0].copy(), axis_angle_to_matrix(rows[:, 1:4]), rows[:, 4:7] / 1000.0


# -- evaluation against ground truth ---------------------------------------------------------------

def object_errors(obj, solution, calib, truth) -> dict:
    """Errors of a solution against simulated ground truth (arrays, no files).

    truth : dict with arti (T,), rot (T, 3), trans (T, 3) metres, and for articulated objects
        axis_point (3,), axis_direction (3,) (capture.synth's truth dict)
    Returns dict: valid, axis_direction_deg, axis_distance_mm (at the object's centre),
    arti_mae_deg, vertex_mean_mm (both parts, valid frames), vertex_max_mm, trans_mean_mm, rot_mean_deg.
    """
    from calib.fits import line_distance_at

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
        dt = np.asarray(truth["axis_direction"], dtype=np.float64)
        dt = dt / np.linalg.norm(dt)
        out["axis_direction_deg"] = float(np.degrees(np.arccos(np.clip(calib.axis_direction @ dt, -1, 1))))
        centre = np.concatenate([np.asarray(m.vertices) for m in obj.meshes.values()]).mean(axis=0)
        out["axis_distance_mm"] = 1000 * line_distance_at(truth["axis_point"], dt, calib.axis_point,
                                                          calib.axis_direction, centre)
        out["arti_mae_deg"] = float(np.degrees(np.abs(solution.arti[v] - np.asarray(truth["arti"])[v])).mean())
    return out
