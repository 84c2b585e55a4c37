"""Rigid-body pose from markers: outlier rejection around the batched Kabsch fit, rigid-body gap fill.

The fit itself and its convention (`target ≈ source @ R.T + t`) are `articap.geometry.kabsch`.
All functions are batched over frames with numpy; no per-frame Python loop.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.geometry.kabsch import MIN_SPREAD, apply_rigid, as_frames, finite3, fit_rigid, norm3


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
    source, target, w = as_frames(source, target, visible, broadcast=False)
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
            src = source if source.ndim == 2 else source[cand]
            Rj, tj = fit_rigid(src, target[cand], uj, min_spread=min_spread)
            rj = _residual(src, target[cand], Rj, tj)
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
    present = finite3(target)
    res = np.where(present & valid[:, None], res, np.nan)
    rejected = present & (w > 0) & ~used & valid[:, None]
    return RigidSolution(R=R, t=t, valid=valid, residual=res, used=used & valid[:, None], rejected=rejected)


def _residual(source, target, R, t):
    """(T, M) distance between target and the posed source (NaN where either is missing)."""
    pred = np.matmul(source, R.transpose(0, 2, 1)) + t[:, None]
    return norm3(target - pred)


def fill_from_rigid(source, target, R, t):
    """Rigid-body gap fill: missing markers of valid frames take their position on the solved body.

    source : (M, 3) canonical ; target : (T, M, 3) world with NaN ; R, t from fit_rigid/solve_rigid
    Returns positions (T, M, 3) and filled (T, M) bool (True where a NaN was replaced).
    """
    target = np.asarray(target, dtype=np.float64)
    pred = apply_rigid(R, t, source)
    missing = ~finite3(target) & np.isfinite(t).all(axis=1)[:, None]
    out = np.where(missing[..., None], pred, target)
    return out, missing
