"""Whole-object solve: base 6D pose by Kabsch, articulation by projection, posed meshes.

Pure functions of arrays and an ArticulatedObject (+ its AxisCalibration for a two-part object);
the files are read and written in pipelines/.

Per frame, batched over frames (no per-frame Python loop):
1. base pose by weighted Kabsch (articap.solvers.rigid: closed-form quaternion, leave-one-out outlier
   rejection); fewer than 3 non-collinear base markers -> invalid, NaN, never guessed;
2. articulation by projection (articap.solvers.articulation: median over the moving markers, unwrapped);
3. a joint Gauss-Newton polish of the 7 unknowns (R, t, w) on every inlier marker (`refine_pose`,
   `refine=1` iteration by default), then inliers re-judged against it. This goes beyond
   Kabsch + projection: it is the least-squares answer of the whole object and halves
   the vertex error where the base markers are nearly collinear (the procedural scissors: 0.6 -> 0.3
   mm); `refine=0` returns steps 1-2 alone.

The ARCTIC export of a solution (object.npy rows) is articap.capture.formats.arctic; errors
against ground truth are articap.solvers.evaluation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.capture.layout import match_labels
from articap.errors import CalibrationError, LayoutError, MarkerDataError
from articap.geometry.kabsch import finite3, norm3, to_canonical
from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotate_about_axis

from .articulation import combine_angles, marker_angles, solve_articulation
from .rigid import fill_from_rigid, solve_rigid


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
    bridged : (T,) bool or None, frames the sequence estimate bridged (articap.solvers.object_sequence):
        not valid, yet their pose is estimated (finite) ; uncertainty_mm : (T,) float or None, there the RMS
        over the object's markers of their position's standard deviation, NaN elsewhere
    per_frame : (T, 7) float or None, the per-frame solve a sequence estimate started from: [arti, rot (3),
        trans (3) metres], NaN where it had no answer (kept for the report's comparison)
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
    bridged: np.ndarray | None = None
    uncertainty_mm: np.ndarray | None = None
    per_frame: np.ndarray | None = None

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
            **({"bridged": int(self.bridged.sum())} if self.bridged is not None else {}),
        }


def solve_object(obj, positions, visible=None, calib=None, *, outlier_mm: float = 3.0,
                 refine: int = 1) -> ObjectSolution:
    """Solve base pose and articulation per frame.

    obj : articap.solvers.objects.ArticulatedObject ; calib : articap.calib.axis.AxisCalibration (None for a rigid object)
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
        rest, base_rest = obj.marker_positions[m].copy(), obj.marker_positions[b]
        for k, lab in enumerate(obj.labels_of("moving")):   # the rest positions the calibration measured from
            if lab in getattr(calib, "moving_rest", {}):
                rest[k] = calib.moving_rest[lab]
        mov, xb = positions[:, m], positions[:, b]
        seen_m = finite3(mov)
        seen_b = finite3(xb)
        thr = outlier_mm / 1000.0
        arti, valid, _ = solve_articulation(mov, None, R, t, rest, p, d)  # median: robust to a bad marker
        r_m = norm3(mov - _posed_moving(R, t, rest, p, d, arti))
        use_b = base.used.copy()
        if refine:
            # Kabsch on the base alone can be a few mm off at the far end of the moving part: gate loosely
            use_m = seen_m & (r_m <= 4 * thr)
            todo = np.flatnonzero(valid & base.valid)
            r_b = _distance(xb, base_rest, R, t)
            for _ in range(3):
                if not len(todo):
                    break
                R, t, arti = refine_pose(base_rest, xb, rest, mov, R, t, arti, p, d, iterations=refine,
                                         base_used=use_b, moving_used=use_m, frames=todo)
                r_b[todo] = _distance(xb[todo], base_rest, R[todo], t[todo])
                r_m[todo] = norm3(mov[todo] - _posed_moving(R[todo], t[todo], rest, p, d, arti[todo]))
                # inliers judged against the joint fit; a base marker Kabsch dropped may come back
                new_b = seen_b[todo] & (r_b[todo] <= thr)
                new_b = np.where((new_b.sum(axis=1) >= 3)[:, None], new_b, use_b[todo])
                new_m = seen_m[todo] & (r_m[todo] <= thr)
                changed = (new_b != use_b[todo]).any(axis=1) | (new_m != use_m[todo]).any(axis=1)
                use_b[todo], use_m[todo] = new_b, new_m
                todo = todo[changed]
            resid[:, b] = np.where(base.valid[:, None] & seen_b, r_b, np.nan)
        else:
            use_m = seen_m & (r_m <= thr)
            redo = np.flatnonzero((seen_m & ~use_m).any(axis=1))
            if len(redo):   # the angle again without the dropped markers, on those frames only
                per = marker_angles(to_canonical(R[redo], t[redo], np.where(use_m[redo, :, None], mov[redo], np.nan)),
                                    rest, p, d)
                raw = combine_angles(per)
                # stay on the branch the unwrapped sequence chose for that frame
                arti[redo] = np.where(np.isfinite(arti[redo]), arti[redo] + np.angle(np.exp(1j * (raw - arti[redo]))), np.nan)
                arti[redo] = np.where(np.isfinite(raw), arti[redo], np.nan)
                valid[redo] &= np.isfinite(raw)
                r_m[redo] = norm3(mov[redo] - _posed_moving(R[redo], t[redo], rest, p, d, arti[redo]))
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


def _cross(a, b):
    """Cross product over the last axis (np.cross is several times slower on (T, M, 3) arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _solve_spd(H, g, damping=0.0):
    """Solve H x = g for many small symmetric positive (semi)definite H (n, k, k) by a vectorised
    Cholesky (np.linalg.solve pays a LAPACK call per 7x7 matrix). A pivot that vanishes (an unseen
    direction) gets `damping` and its unknown comes out ~0 instead of inf."""
    n, k = g.shape
    Lc = np.zeros((k, k, n))
    A = H.transpose(1, 2, 0)
    scale = np.maximum(np.abs(np.einsum("tii->t", H)), 1e-300)
    for j in range(k):
        dj = A[j, j] - (Lc[j, :j] ** 2).sum(axis=0)
        dj = np.sqrt(np.maximum(dj, damping * scale + 1e-300))
        Lc[j, j] = dj
        if j + 1 < k:
            Lc[j + 1:, j] = (A[j + 1:, j] - (Lc[j + 1:, :j] * Lc[j, :j][None]).sum(axis=1)) / dj
    yv = np.zeros((k, n))
    gt = g.T
    for j in range(k):
        yv[j] = (gt[j] - (Lc[j, :j] * yv[:j]).sum(axis=0)) / Lc[j, j]
    xv = np.zeros((k, n))
    for j in range(k - 1, -1, -1):
        xv[j] = (yv[j] - (Lc[j + 1:, j] * xv[j + 1:]).sum(axis=0)) / Lc[j, j]
    return xv.T


def refine_pose(base_rest, base_obs, moving_rest, moving_obs, R, t, arti, axis_point, axis_direction, *,
                iterations: int = 2, damping: float = 1e-9, base_used=None, moving_used=None, frames=None):
    """Joint Gauss-Newton polish of (R, t, arti) per frame on all markers, batched over frames.

    Minimises sum_base |x - (R s + t)|^2 + sum_moving |x - (R rot(d, p, w) s + t)|^2: the maximum
    likelihood pose under isotropic noise. Kabsch on the base alone cannot see a rotation about the
    line of nearly collinear base markers (a scissors half); the moving markers can, through the axis.

    base_rest (B, 3), moving_rest (K, 3) canonical ; base_obs (T, B, 3), moving_obs (T, K, 3) world with
    NaN where unused ; R (T, 3, 3), t (T, 3), arti (T,) the start (frames with NaN arti are left alone).
    base_used (T, B), moving_used (T, K) bool : optional masks of the observations to use (saves NaN copies)
    frames : optional (n,) int rows to polish (default: every frame with a finite start)
    Returns R, t, arti (new arrays).

    Residuals are taken in the object frame, y = R^T (x - t) against the model q(w), with the update
    R <- R exp(dw), t <- t + R dt, w <- w + dw_arti. Every model point is q = alpha + cos(w) beta +
    sin(w) gamma (beta = gamma = 0 on the base), so the 7x7 normal matrix is a sum of constant per-marker
    tensors weighted by visibility and by 1, c, s, c^2, s^2, cs: a few (T, M) @ (M, 9) products; only the
    gradient touches every observation.
    """
    p = np.asarray(axis_point, dtype=np.float64)
    d = np.asarray(axis_direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    R, t, arti = R.copy(), t.copy(), arti.copy()
    ok = np.isfinite(arti) & np.isfinite(t).all(axis=1)
    idx = np.flatnonzero(ok) if frames is None else np.asarray(frames)[ok[np.asarray(frames)]]
    if not len(idx):
        return R, t, arti
    v = np.asarray(moving_rest, dtype=np.float64) - p
    al = np.concatenate([np.asarray(base_rest, dtype=np.float64), p + (v @ d)[:, None] * d])   # (M, 3)
    be = np.concatenate([np.zeros_like(base_rest), v - (v @ d)[:, None] * d])
    ga = np.concatenate([np.zeros_like(base_rest), np.cross(d, v)])
    eye = np.eye(3).ravel()

    def outer(x, y):     # (M, 3), (M, 3) -> (M, 9) of x y^T + y x^T (symmetrised)
        return (x[:, :, None] * y[:, None, :] + y[:, :, None] * x[:, None, :]).reshape(-1, 9)

    dot = lambda x, y: (x * y).sum(axis=1)
    # |q|^2 I - q q^T = sum_j f_j N_j with f = (1, c, s, c^2, s^2, cs)
    N = np.stack([
        dot(al, al)[:, None] * eye - outer(al, al) / 2,
        2 * dot(al, be)[:, None] * eye - outer(al, be),
        2 * dot(al, ga)[:, None] * eye - outer(al, ga),
        dot(be, be)[:, None] * eye - outer(be, be) / 2,
        dot(ga, ga)[:, None] * eye - outer(ga, ga) / 2,
        2 * dot(be, ga)[:, None] * eye - outer(be, ga),
    ])                                                                   # (6, M, 9)
    axg, axb, bxg = np.cross(al, ga), np.cross(al, be), np.cross(be, ga)  # q x b = c axg - s axb + bxg
    # |b|^2 = c^2 |g|^2 + s^2 |b|^2 - 2 cs b.g ; b.q = c g.a - s b.a + c^2 g.b - s^2 b.g + cs (|g|^2 - |b|^2)
    ww = np.stack([dot(ga, ga), dot(be, be), -2 * dot(be, ga)], axis=1)
    bq = np.stack([dot(ga, al), -dot(be, al), dot(ga, be), -dot(be, ga), dot(ga, ga) - dot(be, be)], axis=1)

    x = np.concatenate([base_obs[idx], moving_obs[idx]], axis=1)          # (n, M, 3)
    um = np.isfinite(x[..., 0] + x[..., 1] + x[..., 2])
    if base_used is not None or moving_used is not None:
        B = len(base_rest)
        if base_used is not None:
            um[:, :B] &= base_used[idx]
        if moving_used is not None:
            um[:, B:] &= moving_used[idx]
    x = np.where(um[..., None], x, 0.0)
    u = um.astype(np.float64)
    Rk, tk, wk = R[idx], t[idx], arti[idx]
    n, M = u.shape
    # everything linear in the observations y_m: one (n, 3M) @ (3M, 14) product per iteration gives
    # sum alpha_m x y_m, sum beta_m x y_m, sum gamma_m x y_m (9), sum gamma.y, sum beta.y (2), sum y (3)
    def skew_rows(v):    # (M, 3) -> (3M, 3) with  y_flat @ out = sum_m v_m x y_m
        out = np.zeros((M, 3, 3))
        out[:, 1, 0], out[:, 2, 0] = -v[:, 2], v[:, 1]
        out[:, 0, 1], out[:, 2, 1] = v[:, 2], -v[:, 0]
        out[:, 0, 2], out[:, 1, 2] = -v[:, 1], v[:, 0]
        return out.reshape(3 * M, 3)
    G = np.hstack([skew_rows(al), skew_rows(be), skew_rows(ga), ga.reshape(-1, 1), be.reshape(-1, 1),
                   np.tile(np.eye(3), (M, 1))])
    Su_al, Su_be, Su_ga = u @ al, u @ be, u @ ga
    Hww_c = u @ ww
    Hwq_c = u @ bq
    Hwx = (u @ axg, u @ axb, u @ bxg)
    NN = [u @ N[j] for j in range(6)]                                      # each (n, 9)
    nu = np.maximum(u.sum(axis=1), 1e-300)
    eye3 = np.eye(3)
    for _ in range(iterations):
        c, s_ = np.cos(wk), np.sin(wk)
        z = np.einsum("tij,ti->tj", Rk, tk)                                 # R^T t: y_m = R^T x_m - z
        L = np.matmul(x, Rk).reshape(n, 3 * M) @ G                          # sums over R^T x_m
        Sq = Su_al + c[:, None] * Su_be + s_[:, None] * Su_ga               # sum u q
        Sb = c[:, None] * Su_ga - s_[:, None] * Su_be                       # sum u b
        Hoo = (NN[0] + c[:, None] * NN[1] + s_[:, None] * NN[2] + (c * c)[:, None] * NN[3]
               + (s_ * s_)[:, None] * NN[4] + (c * s_)[:, None] * NN[5]).reshape(n, 3, 3)
        How = c[:, None] * Hwx[0] - s_[:, None] * Hwx[1] + Hwx[2]
        Hww = c * c * Hww_c[:, 0] + s_ * s_ * Hww_c[:, 1] + c * s_ * Hww_c[:, 2]
        # gradient: sum u q x y = sum q x (R^T x) - (sum u q) x z, and so on
        go = L[:, 0:3] + c[:, None] * L[:, 3:6] + s_[:, None] * L[:, 6:9] - _cross(Sq, z)
        gt = L[:, 11:14] - nu[:, None] * z - Sq
        bdotq = (c * Hwq_c[:, 0] + s_ * Hwq_c[:, 1] + c * c * Hwq_c[:, 2] + s_ * s_ * Hwq_c[:, 3]
                 + c * s_ * Hwq_c[:, 4])
        gw = c * L[:, 9] - s_ * L[:, 10] - (Sb * z).sum(axis=1) - bdotq
        # the translation block is nu I with coupling skew(Sq) (rotation) and Sb (angle): eliminate it
        # and solve the 4x4 Schur system in (rotation, angle); skew(a) skew(a)^T = |a|^2 I - a a^T
        S4 = np.empty((n, 4, 4))
        S4[:, :3, :3] = Hoo - ((Sq * Sq).sum(axis=1)[:, None, None] * eye3 - Sq[:, :, None] * Sq[:, None, :]) / nu[:, None, None]
        S4[:, :3, 3] = S4[:, 3, :3] = How - _cross(Sq, Sb) / nu[:, None]
        S4[:, 3, 3] = Hww - (Sb * Sb).sum(axis=1) / nu
        r4 = np.empty((n, 4))
        r4[:, :3] = go - _cross(Sq, gt) / nu[:, None]
        r4[:, 3] = gw - (Sb * gt).sum(axis=1) / nu
        dx = _solve_spd(S4, r4, damping)
        step = np.empty((n, 7))
        step[:, :3], step[:, 6] = dx[:, :3], dx[:, 3]
        step[:, 3:6] = (gt - _cross(dx[:, :3], Sq) - Sb * dx[:, 3:4]) / nu[:, None]
        tk = tk + np.einsum("tij,tj->ti", Rk, step[:, 3:6])
        Rk = np.matmul(Rk, axis_angle_to_matrix(step[:, :3]))
        wk = wk + step[:, 6]
    R[idx], t[idx], arti[idx] = Rk, tk, wk
    return R, t, arti


def _distance(x, source, R, t):
    """(T, M) distance between world points x and the rigidly posed source (NaN where x is missing)."""
    return norm3(x - (np.matmul(source, R.transpose(0, 2, 1)) + t[:, None]))


def _posed_moving(R, t, rest, p, d, arti):
    """(T, K, 3) world positions of the moving markers at the solved pose and articulation."""
    ok = np.isfinite(arti)
    can = _rotate_fixed(rest, p, d, np.where(ok, arti, 0.0))
    out = np.matmul(can, R.transpose(0, 2, 1)) + t[:, None]
    return np.where(ok[:, None, None], out, np.nan)


def _rotate_fixed(points, p, d, w):
    """rotate_about_axis for fixed points (K, 3) and angles (T,) -> (T, K, 3), without building matrices."""
    d = np.asarray(d, dtype=np.float64) / np.linalg.norm(d)
    v = np.asarray(points, dtype=np.float64) - p
    along = p + (v @ d)[:, None] * d
    v_perp = v - (v @ d)[:, None] * d
    dxv = np.cross(d, v)
    return along + np.cos(w)[:, None, None] * v_perp + np.sin(w)[:, None, None] * dxv


def stream_positions(obj, stream):
    """Columns of a MarkerStream in obj.marker_labels order: (T, M, 3) metres, NaN where unseen.

    Labels match exactly or after a "Subject:" prefix (match_labels). A marker of the object absent
    from the capture is never seen (the caller warns); fewer than 3 base markers present at all is
    an error naming the missing labels. Returns positions, missing labels (list).
    """
    src = stream.meta.get("source", "capture")
    cols = match_labels(obj.marker_labels, stream.labels, subject=obj.name, where=src)
    for s in obj.marker_labels:   # two subjects carrying the marker: taking neither silently would lose it
        cands = [c for c in stream.labels if c.rsplit(":", 1)[-1] == s]
        if s not in cols and len(cands) > 1:
            raise LayoutError(f"{src}: object {obj.name}: marker {s} matches {cands}; name the Vicon subject "
                              f"{obj.name!r} or give the object's markers unique labels")
    missing = [s for s in obj.marker_labels if s not in cols]
    base_missing = [s for s in obj.labels_of("base") if s not in cols]
    if len(obj.labels_of("base")) - len(base_missing) < 3:
        raise LayoutError(f"{src}: object {obj.name}: base markers {base_missing} are not in the capture "
                          f"(it has {len(stream.labels)} labels, e.g. {list(stream.labels[:4])}); check the marker labels")
    T = stream.n_frames
    out = np.full((T, len(obj.marker_labels), 3), np.nan)
    for j, s in enumerate(obj.marker_labels):   # loop over labels (a dozen), not frames
        if s in cols:
            i = cols[s]
            out[:, j] = np.where(stream.visible[:, i, None], stream.positions[:, i], np.nan)
    return out, missing


def check_marker_scale(obj, positions, where: str = "capture", *, tolerance: float = 0.1) -> float:
    """The capture's marker spacing against object.json's: the median over frames and marker pairs of
    each part of observed / canonical distance. Off by more than `tolerance` (10 %) is a LayoutError
    (positions in mm in object.json, a capture in other units, another object): without this check the
    solve rejects every marker and calibration writes an axis metres away. -> the ratio.

    positions : (T, M, 3) float metres in obj.marker_labels order, NaN where unseen.
    """
    positions = np.asarray(positions, dtype=np.float64)
    positions = positions[:: max(1, len(positions) // 2000)]   # a median: 2000 frames say as much as all
    ratios = []
    for part in obj.meshes:
        k = obj.part_mask(part)
        can = obj.marker_positions[k]
        dc = np.linalg.norm(can[:, None] - can[None], axis=-1)
        iu = np.triu_indices(len(can), 1)
        keep = dc[iu] > 0.005                           # pairs a few mm apart say nothing about scale
        x = positions[:, k]
        do = np.linalg.norm(x[:, :, None] - x[:, None], axis=-1)[:, iu[0], iu[1]][:, keep]   # (T, pairs)
        ratios.append((do / dc[iu][keep]).ravel())
    r = np.concatenate(ratios) if ratios else np.zeros(0)
    r = r[np.isfinite(r)]
    if not len(r):
        return float("nan")
    ratio = float(np.median(r))
    if abs(ratio - 1) > tolerance:
        units = 5e-4 < ratio < 2e-3 or 500 < ratio < 2000
        hint = (" (a unit mix-up: object.json positions are metres, the capture's units come from the file)"
                if units else " (another object's markers or object.json, or mislabelled markers?)")
        raise LayoutError(f"{where}: object {obj.name}: the captured markers are spaced {float(f'{ratio:.2g}'):g} times as far "
                          f"apart as in object.json{hint}")
    return ratio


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


def posed_object(obj, R, t, arti, calib=None, axis=None) -> np.ndarray:
    """Every part's mesh vertices posed, concatenated in obj.meshes' order: (T, V, 3) metres, NaN in invalid frames.
    The axis comes from calib, or axis = (point, direction) (e.g. ground truth)."""
    ap, ad = (None, None) if axis is None else axis
    return np.concatenate([pose_part(m.vertices, part, R, t, arti if part == "moving" else np.zeros(len(t)), calib,
                                     axis_point=ap, axis_direction=ad) for part, m in obj.meshes.items()], axis=1)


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
