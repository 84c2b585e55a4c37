"""Sequence estimate of a marker rig's stage II (a hand): every frame's joint rotations and translation at once.

The tracked per-frame poses (articap.solvers.tracking) are the start; the estimate minimises, over all valid
frames together,

    sum_t [ data_t + pose prior_t ]  +  sum_t sum_j w_j |a_tj|^2  +  w_t |a_t|^2

with data_t and the pose prior the per-frame cost of articap.solvers.marker_solve.FrameProblem (robust,
metres^2; its normal equations are reused as the diagonal blocks), a_tj the second difference over frames
t-1, t, t+1 of joint j's local rotation (relative rotation vectors log(R_t^T R_t+1), on the manifold) and a_t
that of the translation. The prior replaces the per-frame velocity term to the previous frame and the Jacobi
sweeps: each frame is pulled towards its neighbours' motion, not towards their positions, so constant
velocity costs nothing (no lag). The normal matrix is block-banded (3 J + 3 unknowns a frame, two neighbours
each side) and solved exactly (articap.solvers.banded) in damped Gauss-Newton steps.

Weights from the data: the marker noise sigma^2 from the tracked fit's residuals (degrees of freedom counted),
the acceleration variance q_j of each joint and of the translation from the tracked poses' second differences
(their mean square), and one factor on q chosen by cross-validation on held-out marker samples (every tenth,
on a fixed pattern) over a short grid; w = sigma^2 / (factor q).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.geometry.rotations import log_so3, so3_right_jacobian_inv

from .banded import add_second_differences, overlapping_pieces, solve_banded_spd, spread_windows, zero_blocks
from .kinematics import Kinematics, positions
from .marker_solve import FitConfig, FrameProblem, apply_step

#: cross-validation grid of the factor on the acceleration variance (strong prior first)
CV_FACTORS = (0.002, 0.006, 0.02)
#: share of a long sequence the cross-validation solves (windows of CV_WINDOW frames spread over it, at most
#: CV_WINDOWS of them)
CV_SHARE, CV_WINDOW, CV_WINDOWS = 0.25, 240, 2
#: frames solved at once (longer sequences in overlapping pieces: the memory of a piece is ~6 of its
#: (frames, 51, 51) arrays, 125 MB for 1024 frames)
SEQUENCE_PIECE, SEQUENCE_OVERLAP = 1024, 80
#: frames whose normal equations are built at once (the dense Jacobian is (B, M, 3, 3 J + 3))
PIECE = 512
#: a larger rig's pieces (sequence_piece): at most this many times a hand piece's memory (its 3 J + 3 = 51
#: unknowns a frame), never shorter than MIN_SEQUENCE_PIECE frames
SEQUENCE_UNKNOWNS, SEQUENCE_MEMORY, MIN_SEQUENCE_PIECE = 51, 2.0, 256


def sequence_piece(n_unknowns: int) -> int:
    """Frames solved at once for a rig of n_unknowns a frame: SEQUENCE_PIECE up to a hand's, shorter for a
    larger rig (a body's 3 J + 3 = 75 or more: 946 frames, ~250 MB) so that the (frames, n, n) arrays of a
    piece grow with n at most to SEQUENCE_MEMORY times a hand piece's."""
    scale = SEQUENCE_MEMORY * (SEQUENCE_UNKNOWNS / max(int(n_unknowns), 1)) ** 2
    return int(min(SEQUENCE_PIECE, max(MIN_SEQUENCE_PIECE, SEQUENCE_PIECE * scale)))


@dataclass(frozen=True, eq=False)
class HandSequenceReport:
    """sigma_mm : marker noise ; factor : the chosen factor ; cv : factor -> held-out RMS (mm) ;
    cost_start, cost_end : the cost before and after (metres^2; summed over the pieces of a long sequence)."""
    sigma_mm: float
    factor: float
    cv: dict
    cost_start: float
    cost_end: float


def _frame_terms(kin, obs, cfg, R, t, idx, with_normal=True):
    """Per-frame cost (n,) and, with_normal, H (n, N, N), g (n, N) of frames idx, PIECE frames at a time."""
    costs, Hs, gs = [], [], []
    for a in range(0, len(idx), PIECE):
        i = idx[a:a + PIECE]
        prob = FrameProblem(kin, obs[i], cfg)
        c, cache = prob.cost(R[i], t[i])
        costs.append(c)
        if with_normal:
            H, g = prob.normal(R[i], t[i], cache)
            Hs.append(H)
            gs.append(g)
    if not with_normal:
        return np.concatenate(costs), None, None
    return np.concatenate(costs), np.concatenate(Hs), np.concatenate(gs)


def _rotation_steps(R):
    """phi (T-1, J, 3) = log(R_t^T R_t+1) per joint, with its Jacobians A = d/d delta_t+1, B = d/d delta_t."""
    phi = log_so3(np.swapaxes(R[:-1], -1, -2) @ R[1:])
    return phi, so3_right_jacobian_inv(phi), -so3_right_jacobian_inv(-phi)


def prior_cost(R, t, weights) -> float:
    """sum of w |second difference|^2 ; weights (T-2, J + 1) (joints, then the translation)."""
    if len(t) < 3:
        return 0.0
    phi = log_so3(np.swapaxes(R[:-1], -1, -2) @ R[1:])
    a = phi[1:] - phi[:-1]
    at = t[:-2] - 2 * t[1:-1] + t[2:]
    return float((weights[:, :-1] * (a * a).sum(-1)).sum() + (weights[:, -1] * (at * at).sum(-1)).sum())


def _add_prior(R, t, weights, blocks, grad) -> float:
    T, J = R.shape[:2]
    if T < 3:
        return 0.0
    phi, A, B = _rotation_steps(R)
    cost = 0.0
    for j in range(J):                  # a loop over joints (16), each over all frames at once
        r = phi[1:, j] - phi[:-1, j]
        cost += add_second_differences(blocks, grad, r, (-B[:-1, j], B[1:, j] - A[:-1, j], A[1:, j]),
                                       np.arange(3 * j, 3 * j + 3), weights[:, j])
    eye = np.broadcast_to(np.eye(3), (T - 2, 3, 3))
    cost += add_second_differences(blocks, grad, t[:-2] - 2 * t[1:-1] + t[2:], (eye, -2 * eye, eye),
                                   np.arange(3 * J, 3 * J + 3), weights[:, -1])
    return cost


def _step(R, t, H, g, idx, active, weights, lam):
    """The damped Gauss-Newton step of the whole cost from per-frame normal equations H, g of frames idx."""
    T, J = R.shape[:2]
    n = 3 * J + 3
    blocks = zero_blocks(T, n)
    grad = np.zeros((T, n))
    blocks[0][idx] += H
    grad[idx] += g
    _add_prior(R, t, weights, blocks, grad)
    D = blocks[0]
    diag = np.einsum("tii->ti", D).copy()
    off = ~active
    D[off] = np.eye(n)
    for k in range(1, 3):
        blocks[k][off[:-k]] = 0.0
        blocks[k][off[k:]] = 0.0
    grad[off] = 0.0
    D[:, np.arange(n), np.arange(n)] += np.where(off[:, None], 0.0, lam * diag + 1e-12)
    return apply_step(R, t, -solve_banded_spd(blocks, grad))


def refine_sequence(kin: Kinematics, obs, cfg: FitConfig, R, t, active, weights, *, iterations: int = 2,
                    lam0: float = 1e-4):
    """Damped Gauss-Newton of the whole cost (module docstring) from R (T, J, 3, 3), t (T, 3) over the frames
    `active` (T,) bool (the others held) -> R, t, cost before, cost after.

    obs : (T, M, 3) metres, NaN where unseen ; weights (T-2, J + 1) : the prior weights of each frame triple
    (0 where a triple is not all active).
    """
    R, t = R.copy(), t.copy()
    idx = np.flatnonzero(active)
    if not len(idx):                   # a piece of a long sequence in which the hand is never valid
        return R, t, 0.0, 0.0
    lam = lam0
    c_data, H, g = _frame_terms(kin, obs, cfg, R, t, idx)
    cost = start = float(c_data.sum()) + prior_cost(R, t, weights)
    for it in range(iterations):
        Rn, tn = _step(R, t, H, g, idx, active, weights, lam)
        last = it == iterations - 1
        c_new, Hn, gn = _frame_terms(kin, obs, cfg, Rn, tn, idx, with_normal=not last)
        new = float(c_new.sum()) + prior_cost(Rn, tn, weights)
        if new <= cost:
            R, t, cost, H, g = Rn, tn, new, Hn, gn
            lam = max(lam / 10, 1e-9)
        else:
            lam *= 100
    return R, t, start, cost


def marker_noise(kin, obs, R, t, valid) -> float:
    """Per-coordinate marker noise (metres) from the tracked fit's residuals (medians: a mislabelled marker
    does not inflate it), with the 3 J + 3 unknowns of each frame counted off."""
    idx = np.flatnonzero(valid)
    d2 = []
    for a in range(0, len(idx), PIECE):      # PIECE frames at a time: the skinning's (n, J, M, 3) stays small
        i = idx[a:a + PIECE]
        r = positions(kin, R[i], t[i]) - obs[i]
        d2.append((r * r).sum(-1).ravel())
    d2 = np.concatenate(d2) if d2 else np.zeros(0)
    d2 = d2[np.isfinite(d2)]
    if not len(d2):
        return 3e-4
    n_obs, n_par = 3 * len(d2), (3 * R.shape[1] + 3) * len(idx)
    # a robust mean square: the median of |r|^2 of a 3D Gaussian is 2.37 sigma^2
    ms = np.median(d2) / 2.366 * 3
    return float(np.sqrt(ms * n_obs / max(n_obs - n_par, 0.25 * n_obs) / 3))


def acceleration_variance(R, t, valid) -> np.ndarray:
    """(J + 1,) mean square (per coordinate) of the second differences of each joint's rotation and of the
    translation over consecutive valid frames of the tracked poses."""
    ok = valid[:-2] & valid[1:-1] & valid[2:]
    J = R.shape[1]
    if not ok.any():
        return np.ones(J + 1)
    phi = log_so3(np.swapaxes(R[:-1], -1, -2) @ R[1:])
    a = (phi[1:] - phi[:-1])[ok]
    at = (t[:-2] - 2 * t[1:-1] + t[2:])[ok]
    return np.maximum(np.concatenate([(a * a).mean(axis=(0, 2)), [(at * at).mean()]]), 1e-14)


def cv_frames(T: int) -> np.ndarray:
    """(T,) bool: the frames the cross-validation uses (articap.solvers.banded.spread_windows)."""
    return spread_windows(T, CV_SHARE, CV_WINDOW, CV_WINDOWS)


def hand_sequence(kin: Kinematics, obs, cfg: FitConfig, R, t, valid, *, factor: float | None = None,
                  holdout: int = 10, iterations: int = 1, piece: int | None = None):
    """The sequence estimate from tracked poses R (T, J, 3, 3), t (T, 3) on the valid frames -> R, t, report.

    factor : None (cross-validation over CV_FACTORS), or the factor on the acceleration variance.
    piece : frames solved at once (None: sequence_piece of the rig's 3 J + 3 unknowns).
    """
    obs = np.asarray(obs, dtype=np.float64)
    T, J = R.shape[:2]
    if valid.sum() < 3:
        return R, t, HandSequenceReport(float("nan"), float("nan"), {}, float("nan"), float("nan"))
    sigma = marker_noise(kin, obs, R, t, valid)
    q = acceleration_variance(R, t, valid)
    triple = (valid[:-2] & valid[1:-1] & valid[2:]).astype(float)

    def weights(f):
        return triple[:, None] * (sigma ** 2 / (f * q))[None, :]

    cv = {}
    if factor is None:
        sub = np.flatnonzero(cv_frames(T))
        Rs, ts, vs, os_ = R[sub], t[sub], valid[sub], obs[sub]
        joined = np.diff(sub) == 1                          # no prior across the joins of two windows
        tri = (vs[:-2] & vs[1:-1] & vs[2:] & joined[:-1] & joined[1:]).astype(float)
        M = obs.shape[1]
        seen = np.isfinite(os_).all(-1)
        hold = seen & ((sub[:, None] * 7 + np.arange(M)[None, :] * 3) % holdout == 0) & vs[:, None]
        train = np.where(hold[..., None], np.nan, os_)
        # one Gauss-Newton step from the tracked poses per factor, on the same normal equations of the
        # training samples (the prior alone changes)
        act = np.flatnonzero(vs)
        _, H, g = _frame_terms(kin, train, cfg, Rs, ts, act)
        idx = np.flatnonzero(hold.any(1))
        for f in CV_FACTORS:
            Rk, tk = _step(Rs, ts, H, g, act, vs, tri[:, None] * (sigma ** 2 / (f * q))[None, :], 1e-4)
            d = np.linalg.norm(positions(kin, Rk[idx], tk[idx]) - os_[idx], axis=-1)[hold[idx]]
            d = d[d < (cfg.robust_scale or np.inf)]
            cv[float(f)] = float(1e3 * np.sqrt((d * d).mean()))
        factor = min(cv, key=cv.get)
    W = weights(factor)
    R2, t2 = R.copy(), t.copy()
    c0 = c1 = 0.0
    piece = sequence_piece(3 * J + 3) if piece is None else int(piece)
    for lo, hi, a, b in overlapping_pieces(T, piece, SEQUENCE_OVERLAP):
        Rp, tp, s0, s1 = refine_sequence(kin, obs[lo:hi], cfg, R[lo:hi], t[lo:hi], valid[lo:hi], W[lo:max(hi - 2, lo)],
                                         iterations=iterations)
        R2[a:b], t2[a:b] = Rp[a - lo:b - lo], tp[a - lo:b - lo]
        c0, c1 = c0 + s0, c1 + s1            # the pieces' costs (their overlaps counted twice)
    return R2, t2, HandSequenceReport(1e3 * sigma, float(factor), cv, c0, c1)
