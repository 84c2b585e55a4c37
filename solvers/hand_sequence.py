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
(their mean square, and locally where the tracked motion is faster than on average: local_variance), and one
factor on q chosen by cross-validation on held-out marker samples (every tenth, on a fixed pattern) over a short
grid; w = sigma^2 / (factor q). The prior is heavy-tailed (robust_factors, by reweighted passes): a burst of
fast motion, many standard deviations of acceleration, is not pulled towards its neighbours' motion.

Occlusions: a run of frames with too few markers to be solved on their own (`bridged`, at most cfg.bridge
frames, a solved frame on either side) is estimated with the rest, started from the interpolation of its
neighbours: the markers it still sees constrain it and the acceleration prior carries it. Its uncertainty is
the posterior standard deviation of the hand's marker positions (RMS over the markers, from the banded normal
matrix's inverse over the run and its surroundings, scaled by sigma^2).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.geometry.rotations import axis_angle_to_matrix, log_so3, so3_right_jacobian_inv

from .banded import add_second_differences, overlapping_pieces, runs_of, solve_banded_spd, spread_windows, zero_blocks
from .kinematics import Kinematics, chain, jacobian, positions, skin_points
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
#: the heavy-tailed acceleration prior: a joint's acceleration beyond ROBUST_K standard deviations (of the
#: chosen prior) has its weight cut by (ROBUST_K / deviations)^2 (a Cauchy-like tail: its cost grows as the log
#: of the deviation), each Gauss-Newton step after the first reweighted, over the frames within ROBUST_PAD of
#: such triples
ROBUST_K, ROBUST_PAD = 1.5, 40
#: frames either side of a bridged run that its uncertainty is computed over (conditioned on those beyond)
UNCERTAINTY_PAD = 30


@dataclass(frozen=True, eq=False)
class HandSequenceReport:
    """sigma_mm : marker noise ; factor : the chosen factor ; cv : factor -> held-out RMS (mm) ;
    cost_start, cost_end : the first pass's cost before and after (metres^2; summed over the pieces of a long
    sequence) ;
    downweighted : joint accelerations the robust prior weighted down ; uncertainty_mm : (T,) the bridged
    frames' uncertainty (NaN elsewhere), None without bridged frames."""
    sigma_mm: float
    factor: float
    cv: dict
    cost_start: float
    cost_end: float
    downweighted: int = 0
    uncertainty_mm: np.ndarray | None = None


def _frame_terms(kin, obs, cfg, R, t, idx, with_normal=True, bare=None):
    """Per-frame cost (n,) and, with_normal, H (n, N, N), g (n, N) of frames idx, PIECE frames at a time.

    bare : (T,) bool or None, frames whose cost has no pose prior (bridged frames: the acceleration prior carries
    them; a pull towards the mean pose where no marker says otherwise would bend the fingers there)."""
    costs, Hs, gs = [], [], []
    n = 3 * R.shape[1] + 3
    for a in range(0, len(idx), PIECE):
        i = idx[a:a + PIECE]
        c = np.zeros(len(i))
        H, g = (np.zeros((len(i), n, n)), np.zeros((len(i), n))) if with_normal else (None, None)
        groups = (np.ones(len(i), bool),) if bare is None else (~bare[i], bare[i])
        for k, sel in enumerate(groups):
            if not sel.any():
                continue
            j = i[sel]
            prob = FrameProblem(kin, obs[j], cfg, prior_scale=0.0 if k else 1.0)
            c[sel], cache = prob.cost(R[j], t[j])
            if with_normal:
                H[sel], g[sel] = prob.normal(R[j], t[j], cache)
        costs.append(c)
        Hs.append(H)
        gs.append(g)
    if not with_normal:
        return np.concatenate(costs), None, None
    return np.concatenate(costs), np.concatenate(Hs), np.concatenate(gs)


def _rotation_steps(R):
    """phi (T-1, J, 3) = log(R_t^T R_t+1) per joint, with its Jacobians A = d/d delta_t+1, B = d/d delta_t."""
    phi = log_so3(np.swapaxes(R[:-1], -1, -2) @ R[1:])
    return phi, so3_right_jacobian_inv(phi), -so3_right_jacobian_inv(-phi)


def second_differences(R, t):
    """(T-2, J, 3) each joint's rotation second difference (of the relative rotation vectors log(R_t^T R_t+1): on
    the manifold) and (T-2, 3) the translation's."""
    phi = log_so3(np.swapaxes(R[:-1], -1, -2) @ R[1:])
    return phi[1:] - phi[:-1], t[:-2] - 2 * t[1:-1] + t[2:]


def prior_cost(R, t, weights) -> float:
    """sum of w |second difference|^2 ; weights (T-2, J + 1) (joints, then the translation)."""
    if len(t) < 3:
        return 0.0
    a, at = second_differences(R, t)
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
                    lam0: float = 1e-4, bare=None):
    """Damped Gauss-Newton of the whole cost (module docstring) from R (T, J, 3, 3), t (T, 3) over the frames
    `active` (T,) bool (the others held) -> R, t, cost before, cost after.

    obs : (T, M, 3) metres, NaN where unseen ; weights (T-2, J + 1) : the prior weights of each frame triple
    (0 where a triple is not all active) ; bare : (T,) bool or None, frames without the pose prior (bridged).
    """
    R, t = R.copy(), t.copy()
    idx = np.flatnonzero(active)
    if not len(idx):                   # a piece of a long sequence in which the hand is never valid
        return R, t, 0.0, 0.0
    lam = lam0
    c_data, H, g = _frame_terms(kin, obs, cfg, R, t, idx, bare=bare)
    cost = start = float(c_data.sum()) + prior_cost(R, t, weights)
    for it in range(iterations):
        Rn, tn = _step(R, t, H, g, idx, active, weights, lam)
        last = it == iterations - 1
        c_new, Hn, gn = _frame_terms(kin, obs, cfg, Rn, tn, idx, with_normal=not last, bare=bare)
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
    a, at = second_differences(R, t)
    a, at = a[ok], at[ok]
    return np.maximum(np.concatenate([(a * a).mean(axis=(0, 2)), [(at * at).mean()]]), 1e-14)


def robust_factors(R, t, base, triple) -> np.ndarray:
    """(T-2, J + 1) factors (<= 1) of the prior weights at R, t: 1 where a joint's (or the translation's)
    acceleration is within ROBUST_K standard deviations of the prior, (ROBUST_K / deviations)^2 beyond
    (the IRLS weights of a heavy-tailed prior: a burst of fast motion is not pulled towards its neighbours').

    base : (J + 1,) or (T-2, J + 1), the prior's per-coordinate acceleration variance ; triple : (T-2,) bool."""
    a, at = second_differences(R, t)
    a2 = np.concatenate([(a * a).sum(-1), (at * at).sum(-1)[:, None]], axis=1)
    dev = np.sqrt(a2 / (3 * np.atleast_2d(base)))
    out = np.minimum(1.0, (ROBUST_K / np.maximum(dev, 1e-12)) ** 2)
    return np.where(np.asarray(triple, bool)[:, None], out, 1.0)


def local_variance(R, t, valid, q, half: int = 8) -> np.ndarray:
    """(T-2, J + 1) >= 1: the tracked poses' mean square acceleration over 2 half + 1 triples around each one,
    over the whole sequence's (q): where the motion is faster than on average the prior is weaker by as much.
    half 8 (0.14 s at 120 Hz; 4 left the laptop's 12 rad/s wrist turn 0.01 mm worse than the per-frame fit there)."""
    ok = (valid[:-2] & valid[1:-1] & valid[2:]).astype(float)
    a, at = second_differences(R, t)
    a2 = np.concatenate([(a * a).mean(-1), (at * at).mean(-1)[:, None]], axis=1) * ok[:, None]
    a2 = np.nan_to_num(a2)
    k, n = np.ones(2 * half + 1), len(ok)

    def window_sum(x):               # "full" then cut: "same" would return the kernel's length for a short x
        return np.convolve(x, k, mode="full")[half:half + n]

    num = np.stack([window_sum(a2[:, j]) for j in range(a2.shape[1])], axis=1)
    den = window_sum(ok)[:, None]
    return np.maximum(1.0, num / np.maximum(den, 1) / q[None, :])


def fill_gaps(R, t, valid, bridged):
    """R, t with the bridged runs interpolated from the solved frames either side (each joint's rotation along
    the geodesic, the translation linearly): the start of their estimate."""
    R, t = R.copy(), t.copy()
    _fill_gaps(R, t, bridged)
    return R, t


def _fill_gaps(R, t, bridged) -> None:
    """fill_gaps in place."""
    for a, b in zip(*runs_of(bridged)):          # a loop over gaps
        p, q = a - 1, b
        s = ((np.arange(a, b) - p) / (q - p))[:, None, None]
        step = log_so3(np.swapaxes(R[p], -1, -2) @ R[q])                    # (J, 3)
        R[a:b] = R[p][None] @ axis_angle_to_matrix(s * step[None])
        t[a:b] = t[p] + s[:, 0] * (t[q] - t[p])


def bridge_uncertainty(kin, obs, cfg, R, t, active, bridged, weights, sigma) -> np.ndarray:
    """(T,) mm, the RMS over the hand's markers of their positions' posterior standard deviation in the bridged
    frames (NaN elsewhere): sigma^2 times the inverse of the whole cost's Gauss-Newton matrix over each run
    and UNCERTAINTY_PAD frames either side (conditioned on the frames beyond), by the banded solve on the
    run's unit vectors."""
    T, J = R.shape[:2]
    n = 3 * J + 3
    out = np.full(T, np.nan)
    for a, b in zip(*runs_of(bridged)):          # a loop over gaps
        lo, hi = max(a - UNCERTAINTY_PAD, 0), min(b + UNCERTAINTY_PAD, T)
        L, k = hi - lo, b - a
        act = active[lo:hi]
        idx = np.flatnonzero(act)
        _, H, _ = _frame_terms(kin, obs[lo:hi], cfg, R[lo:hi], t[lo:hi], idx, bare=bridged[lo:hi])
        blocks = zero_blocks(L, n)
        blocks[0][idx] += H
        _add_prior(R[lo:hi], t[lo:hi], weights[lo:lo + max(L - 2, 0)], blocks, np.zeros((L, n)))
        blocks[0][~act] = np.eye(n)                  # frames neither solved nor bridged: no unknowns
        diag = np.einsum("tii->ti", blocks[0])
        blocks[0] += (1e-9 * diag.mean() + 1e-15) * np.eye(n)
        rhs = np.zeros((L, n, n * k))
        f = np.arange(k)
        for c in range(n):
            rhs[a - lo + f, c, n * f + c] = 1.0
        C = solve_banded_spd(blocks, rhs)[a - lo:b - lo].reshape(k, n, k, n)[f, :, f, :]   # (k, n, n)
        Rg, o = chain(kin.parents, kin.J_rest, R[a:b], t[a:b])
        _, xk, _ = skin_points(kin, R[a:b], Rg, o)
        A = jacobian(kin, R[a:b], Rg, o, xk)                                     # (k, M, 3, n)
        var = np.einsum("kmab,kbc,kmac->km", A, C, A) * sigma ** 2
        out[a:b] = 1e3 * np.sqrt(var.mean(axis=1))
    return out


def cv_frames(T: int) -> np.ndarray:
    """(T,) bool: the frames the cross-validation uses (articap.solvers.banded.spread_windows)."""
    return spread_windows(T, CV_SHARE, CV_WINDOW, CV_WINDOWS)


def hand_sequence(kin: Kinematics, obs, cfg: FitConfig, R, t, valid, *, bridged=None, factor: float | None = None,
                  holdout: int = 10, iterations: int = 3, robust: bool = True, piece: int | None = None,
                  overwrite: bool = False):
    """The sequence estimate from tracked poses R (T, J, 3, 3), t (T, 3) on the valid frames -> R, t, report.

    bridged : (T,) bool, runs of unsolvable frames to estimate too (articap.solvers.banded.bridge_frames), or None
    factor : None (cross-validation over CV_FACTORS), or the factor on the acceleration variance.
    iterations : Gauss-Newton steps (bridged frames take one more: they start from an interpolation)
    robust : the heavy-tailed acceleration prior (every step after the first reweighted), weaker where the tracked
        motion is locally faster (local_variance); False: the quadratic one, the same everywhere
    piece : frames solved at once (None: sequence_piece of the rig's 3 J + 3 unknowns).
    overwrite : R and t are refined in place and returned (a caller that needs its tracked poses no more saves
        a copy of the sequence's rotations); False: on a copy.
    """
    obs = np.asarray(obs, dtype=np.float64)
    T, J = R.shape[:2]
    bridged = np.zeros(T, bool) if bridged is None else np.asarray(bridged, bool) & ~valid
    if valid.sum() < 3:
        return R, t, HandSequenceReport(float("nan"), float("nan"), {}, float("nan"), float("nan"))
    sigma = marker_noise(kin, obs, R, t, valid)
    q = acceleration_variance(R, t, valid)
    active = valid | bridged
    if not overwrite:                   # one working copy, refined in place pass by pass
        R, t = R.copy(), t.copy()
    _fill_gaps(R, t, bridged)
    triple = (active[:-2] & active[1:-1] & active[2:]).astype(float)
    loc = local_variance(R, t, valid, q) if robust else np.ones((max(T - 2, 0), len(q)))

    def weights(f):
        return triple[:, None] * (sigma ** 2 / (f * q))[None, :] / loc

    cv = {}
    if factor is None:
        sub = np.flatnonzero(cv_frames(T))
        Rs, ts, vs, os_ = R[sub], t[sub], valid[sub], obs[sub]
        joined = np.diff(sub) == 1                          # no prior across the joins of two windows
        tri = (vs[:-2] & vs[1:-1] & vs[2:] & joined[:-1] & joined[1:]).astype(float)
        loc_s = loc[np.minimum(sub[:-2], max(T - 3, 0))]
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
            Rk, tk = _step(Rs, ts, H, g, act, vs, tri[:, None] * (sigma ** 2 / (f * q))[None, :] / loc_s, 1e-4)
            d = np.linalg.norm(positions(kin, Rk[idx], tk[idx]) - os_[idx], axis=-1)[hold[idx]]
            d = d[d < (cfg.robust_scale or np.inf)]
            cv[float(f)] = float(1e3 * np.sqrt((d * d).mean()))
        factor = min(cv, key=cv.get)
    W = weights(factor)
    # bridged frames need a step more: they start from an interpolation, not from a solve of their own
    first = 1 if robust else iterations
    c0, c1 = _refine_pieces(kin, obs, cfg, R, t, active, W, first + int(bridged.any()), bridged, piece)
    n_down = 0
    if robust:
        # reweighted passes (IRLS of the heavy-tailed prior) around the accelerations beyond ROBUST_K deviations,
        # the frames further away held (their weights are unchanged, so is their answer to within the solve)
        W0 = W
        for _ in range(iterations - first):
            # only where the markers see the motion: across a bridged run no data could carry a burst, and the
            # quadratic prior's constant-acceleration path is the estimate
            hub = robust_factors(R, t, factor * q * loc, valid[:-2] & valid[1:-1] & valid[2:])
            W, down, n_down = W0 * hub, (hub < 1).any(1), int((hub < 1).sum())
            if not down.any():
                break
            near = np.convolve(down.astype(float), np.ones(2 * ROBUST_PAD + 3), mode="full")[ROBUST_PAD:ROBUST_PAD + T]
            _refine_pieces(kin, obs, cfg, R, t, active & (near > 0), W, 1, bridged, piece)
    unc = bridge_uncertainty(kin, obs, cfg, R, t, active, bridged, W, sigma) if bridged.any() else None
    return R, t, HandSequenceReport(1e3 * sigma, float(factor), cv, c0, c1, n_down, unc)


def _refine_pieces(kin, obs, cfg, R, t, active, W, iterations, bare=None, piece=None):
    """refine_sequence over the spans of the active frames (each widened by the two frames a prior triple
    reaches: the held frames beyond enter no term with an active one, so the spans are independent), a long
    span in overlapping pieces (articap.solvers.banded.overlapping_pieces), R, t updated in place (a piece
    starts from the poses before this pass: the frames the previous pieces wrote are taken from what the piece
    before read, one piece's memory, not another copy of the sequence) -> the pieces' summed cost before and
    after (their overlaps counted twice)."""
    c0 = c1 = 0.0
    piece = sequence_piece(3 * R.shape[1] + 3) if piece is None else int(piece)
    for s, e in zip(*runs_of(np.convolve(active, np.ones(5), mode="same") > 0)):
        done, prev, Rin, tin = s, s, None, None   # frames s:done written by this pass; the last piece: its start, input
        for lo, hi, a, b in overlapping_pieces(e - s, piece, SEQUENCE_OVERLAP):
            lo, hi, a, b = lo + s, hi + s, a + s, b + s
            R0, t0 = R[lo:hi].copy(), t[lo:hi].copy()
            if done > lo:                 # written already: as the previous piece read them (it started before lo)
                R0[:done - lo], t0[:done - lo] = Rin[lo - prev:done - prev], tin[lo - prev:done - prev]
            Rin, tin, prev = R0, t0, lo
            Rp, tp, s0, s1 = refine_sequence(kin, obs[lo:hi], cfg, Rin, tin, active[lo:hi],
                                             W[lo:max(hi - 2, lo)], iterations=iterations,
                                             bare=None if bare is None else bare[lo:hi])
            R[a:b], t[a:b] = Rp[a - lo:b - lo], tp[a - lo:b - lo]
            done = b
            c0, c1 = c0 + s0, c1 + s1
    return c0, c1
