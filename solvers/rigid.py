"""Rigid-body pose from markers: batched weighted Kabsch, outlier rejection, rigid-body gap fill.

Convention (named once, used everywhere): `fit_rigid(source, target)` returns R, t with
`target ≈ source @ R.T + t`, i.e. R maps the source (canonical) frame to the target (world) frame.
All functions are batched over frames with numpy; no per-frame Python loop.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.errors import MarkerDataError

#: second principal spread (RMS, metres) below which a frame's markers count as collinear
MIN_SPREAD = 0.003


def _as_frames(source, target, weights):
    """Convert and shape-check; returns source (T,M,3), target (T,M,3), w (T,M) with 0 where unusable."""
    target = np.asarray(target, dtype=np.float64)
    if target.ndim != 3 or target.shape[2] != 3:
        raise MarkerDataError(f"Expected `target` to have shape (T, M, 3), got {target.shape}")
    T, M, _ = target.shape
    source = np.asarray(source, dtype=np.float64)
    if source.shape == (M, 3):
        source = np.broadcast_to(source, (T, M, 3))
    elif source.shape != (T, M, 3):
        raise MarkerDataError(f"Expected `source` to have shape ({M}, 3) or ({T}, {M}, 3), got {source.shape}")
    if weights is None:
        w = np.ones((T, M))
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (T, M):
            raise MarkerDataError(f"Expected `weights` to have shape ({T}, {M}), got {w.shape}")
        if (w < 0).any() or not np.isfinite(w).all():
            raise MarkerDataError("`weights` must be finite and >= 0")
    finite = np.isfinite(target).all(axis=2) & np.isfinite(source).all(axis=2)
    w = np.where(finite, w, 0.0)
    return source, target, w


def fit_rigid(source, target, weights=None, *, min_spread: float = MIN_SPREAD):
    """Weighted least-squares rigid transform per frame (Kabsch with reflection correction).

    source : (M, 3) or (T, M, 3) float, metres (e.g. canonical marker positions)
    target : (T, M, 3) float, metres, NaN where unseen
    weights : (T, M) float >= 0 or bool visibility, or None (all ones); NaN positions get weight 0
    min_spread : float, metres; a frame whose weighted markers spread less than this in their second
        principal direction (collinear, or fewer than 3 markers) is invalid
    Returns R (T, 3, 3), t (T, 3) with target ≈ source @ R.T + t; NaN in invalid frames, never a guess.
    """
    source, target, w = _as_frames(source, target, weights)
    T = target.shape[0]
    n = (w > 0).sum(axis=1)
    W = w.sum(axis=1)
    Wsafe = np.where(W > 0, W, 1.0)
    wz = w[..., None]
    s = np.where(wz > 0, source, 0.0)
    q = np.where(wz > 0, target, 0.0)
    sbar = (wz * s).sum(axis=1) / Wsafe[:, None]
    qbar = (wz * q).sum(axis=1) / Wsafe[:, None]
    sc = np.where(wz > 0, s - sbar[:, None], 0.0)
    qc = np.where(wz > 0, q - qbar[:, None], 0.0)
    H = np.matmul((sc * wz).transpose(0, 2, 1), qc)  # (T,3,3) = sum_m w s_m q_m^T
    U, S, Vt = np.linalg.svd(H)
    # sign of det(V U^T): flip the weakest direction rather than return a reflection
    det = np.linalg.det(U) * np.linalg.det(Vt)
    Vt[:, 2, :] *= np.where(det < 0, -1.0, 1.0)[:, None]
    R = np.matmul(Vt.transpose(0, 2, 1), U.transpose(0, 2, 1))
    t = qbar - np.einsum("tij,tj->ti", R, sbar)
    # S[1] ≈ sum w * (second principal spread)^2 since target ≈ R source
    spread2 = S[:, 1] / Wsafe
    ok = (n >= 3) & (spread2 >= min_spread**2)
    R[~ok] = np.nan
    t[~ok] = np.nan
    return R, t


def fit_rigid_naive(source, target, weights=None, *, min_spread: float = MIN_SPREAD):
    """Per-frame reference for `fit_rigid` with scipy's Rotation.align_vectors (slow, obvious)."""
    from scipy.spatial.transform import Rotation

    source, target, w = _as_frames(source, target, weights)
    T = target.shape[0]
    R = np.full((T, 3, 3), np.nan)
    t = np.full((T, 3), np.nan)
    for f in range(T):
        m = w[f] > 0
        if m.sum() < 3:
            continue
        ws = w[f, m]
        sb = (ws[:, None] * source[f, m]).sum(0) / ws.sum()
        qb = (ws[:, None] * target[f, m]).sum(0) / ws.sum()
        sc = source[f, m] - sb
        ev = np.linalg.eigvalsh((ws[:, None] * sc).T @ sc / ws.sum())
        if ev[1] < min_spread**2:
            continue
        rot, _ = Rotation.align_vectors(target[f, m] - qb, sc, weights=ws)  # a ≈ rot(b)
        R[f] = rot.as_matrix()
        t[f] = qb - R[f] @ sb
    return R, t


def apply_rigid(R, t, points):
    """points (M, 3) or (T, M, 3) canonical -> (T, M, 3) world: points @ R.T + t."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim == 2:
        return np.einsum("tij,mj->tmi", R, points) + t[:, None]
    return np.einsum("tij,tmj->tmi", R, points) + t[:, None]


def to_canonical(R, t, points):
    """points (T, M, 3) world -> (T, M, 3) canonical: R^T (x - t)."""
    return np.matmul(np.asarray(points, dtype=np.float64) - t[:, None], R)


@dataclass(frozen=True, eq=False)
class RigidSolution:
    """R : (T,3,3) ; t : (T,3) metres ; valid : (T,) bool
    residual : (T, M) float metres, distance of each present marker to the solved rigid body, NaN where unseen
    used : (T, M) bool, markers that entered the final fit
    rejected : (T, M) bool, markers seen but dropped as outliers
    """

    R: np.ndarray
    t: np.ndarray
    valid: np.ndarray
    residual: np.ndarray
    used: np.ndarray
    rejected: np.ndarray

    @property
    def rms_mm(self) -> np.ndarray:
        """(T,) float, RMS residual (mm) of the used markers; NaN in invalid frames."""
        r2 = np.where(self.used, self.residual, 0.0) ** 2
        n = self.used.sum(axis=1)
        out = 1000.0 * np.sqrt(r2.sum(axis=1) / np.maximum(n, 1))
        return np.where(self.valid, out, np.nan)


def solve_rigid(source, target, visible=None, *, outlier_mm: float = 3.0, outlier_factor: float = 5.0,
                max_rounds: int = 2, min_spread: float = MIN_SPREAD) -> RigidSolution:
    """Rigid pose per frame with outlier rejection.

    source : (M, 3) canonical positions, metres ; target : (T, M, 3) world, metres, NaN where unseen
    visible : (T, M) bool or None (finite = visible)
    A marker is rejected in a frame when, refitted without it, its residual exceeds
    max(outlier_mm, outlier_factor * the largest residual of the others) and at least 3 markers
    remain: the test uses a fit the suspect did not pull towards itself (leave-one-out, run only on
    frames whose worst residual exceeds outlier_mm / 2). Up to `max_rounds` markers per frame.
    """
    source, target, w = _as_frames(source, target, visible)
    used = w > 0
    R, t = fit_rigid(source, target, used, min_spread=min_spread)
    res = _residual(source, target, R, t)
    thr = outlier_mm / 1000.0
    M = target.shape[1]
    for _ in range(max_rounds):
        rr = np.where(used, res, 0.0)
        # the suspect pulls the fit towards itself, so screen at half the threshold
        cand = np.flatnonzero((used.sum(axis=1) >= 4) & (rr.max(axis=1) > 0.5 * thr))
        if not len(cand):
            break
        best = np.zeros(len(cand))            # best margin r_out / max(thr, factor * r_rest)
        pick = np.full(len(cand), -1)
        keep = {}
        for j in range(M):                    # leave-one-out over markers, batched over frames
            uj = used[cand].copy()
            has = uj[:, j].copy()
            uj[:, j] = False
            Rj, tj = fit_rigid(source[cand], target[cand], uj, min_spread=min_spread)
            rj = _residual(source[cand], target[cand], Rj, tj)
            r_out = rj[:, j]
            r_rest = np.where(uj, rj, 0.0).max(axis=1)
            margin = np.where(has & np.isfinite(r_out), r_out / np.maximum(thr, outlier_factor * r_rest), 0.0)
            better = margin > np.maximum(best, 1.0)
            best = np.where(better, margin, best)
            pick = np.where(better, j, pick)
            keep[j] = (Rj, tj, rj)
        acc = pick >= 0
        if not acc.any():
            break
        for j in np.unique(pick[acc]):
            sel = pick == j
            f = cand[sel]
            Rj, tj, rj = keep[j]
            used[f, j] = False
            R[f], t[f], res[f] = Rj[sel], tj[sel], rj[sel]
    valid = np.isfinite(t).all(axis=1)
    present = np.isfinite(target).all(axis=2)
    res = np.where(present & valid[:, None], res, np.nan)
    rejected = present & (w > 0) & ~used & valid[:, None]
    return RigidSolution(R=R, t=t, valid=valid, residual=res, used=used & valid[:, None], rejected=rejected)


def _residual(source, target, R, t):
    """(T, M) distance between target and the posed source (NaN where either is missing)."""
    pred = np.matmul(source, R.transpose(0, 2, 1)) + t[:, None]
    return np.linalg.norm(target - pred, axis=2)


def fill_from_rigid(source, target, R, t):
    """Rigid-body gap fill: missing markers of valid frames take their position on the solved body.

    source : (M, 3) canonical ; target : (T, M, 3) world with NaN ; R, t from fit_rigid/solve_rigid
    Returns positions (T, M, 3) and filled (T, M) bool (True where a NaN was replaced).
    """
    target = np.asarray(target, dtype=np.float64)
    pred = apply_rigid(R, t, source)
    missing = ~np.isfinite(target).all(axis=2) & np.isfinite(t).all(axis=1)[:, None]
    out = np.where(missing[..., None], pred, target)
    return out, missing
