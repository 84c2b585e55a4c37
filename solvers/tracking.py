"""Stage II over sequences: per-frame poses of one marker rig, warm-started, in chunks that advance as one batch.

The frames are cut into chunks that advance together as one batch, each frame warm-started from the
previous one of its chunk; a chunk's first frame is initialised from scratch (`init_frames`: rigid
alignment of the palm, then LM relaxing a strong pose prior), and each chunk is then re-tracked from
its predecessor's last frame where that gives a clearly lower cost (a wrong scratch start does not
survive). Optional: a backward pass (the lower-cost direction wins per frame) and Jacobi smoothing
sweeps tied to both neighbours, or (cfg.sequence) the sequence estimate of all frames at once
(articap.solvers.hand_sequence), which also bridges short runs of unsolvable frames (cfg.bridge).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from articap.errors import ModelError
from articap.geometry.kabsch import fit_rigid
from articap.geometry.rotations import axis_angle_to_matrix, log_so3, matrix_to_axis_angle

from .kinematics import Kinematics, positions
from .marker_rig import MarkerRig
from .marker_solve import FitConfig, FrameProblem, orthonormalise, solve_frames

PIECE_FRAMES = 1024   # frames evaluated at once where a step covers the whole sequence (bounded memory)
# chunks that advance as one batch (256 of 48 frames: 102 s at 120 Hz); a longer sequence runs its groups one
# after the other, so the batch's arrays do not grow with it. A group's LM stops when all its frames have
# converged: beyond one group the frames are equal to one batch's within the LM's tolerance, not bit for bit
CHUNK_GROUP = 256


def init_frames(rig: MarkerRig | None, obs: np.ndarray, cfg: FitConfig, kin: Kinematics | None = None):
    """Fit frames with no previous solution: rigid alignment of the mean-pose model on the
    root-weighted (palm) markers, then LM from a strong pose prior relaxed to cfg's (continuation),
    plain least squares first and the robust loss last.

    rig : the rig (or None when its constants `kin` are given); obs : (B, M, 3) metres, NaN unseen
    returns R (B, J, 3, 3) local joint rotations, t (B, 3) metres
    """
    kin = rig.kinematics() if kin is None else kin
    B = obs.shape[0]
    R = np.tile(axis_angle_to_matrix(kin.pose_mean), (B, 1, 1, 1))
    x0 = positions(kin, R, np.zeros((B, 3)))
    seen = np.isfinite(obs).all(-1)
    palm = kin.W[:, 0] > 0.5
    w = (seen & palm).astype(float)
    few = w.sum(1) < 3  # too few palm markers seen: align on everything seen (rough, LM refines)
    w[few] = seen[few]
    Rb, tb = fit_rigid(x0, obs, w, min_spread=0.0)
    lost = np.isnan(tb).any(-1)  # fewer than 3 or collinear markers: LM starts from the mean pose at the origin
    Rb[lost], tb[lost] = np.eye(3), 0.0
    R[:, 0] = Rb @ R[:, 0]
    t = tb + np.einsum("bac,c->ba", Rb, kin.J_rest[0]) - kin.J_rest[0]
    n = max(cfg.init_iterations, 4)
    for scale, frac, robust in ((30.0, 0.25, False), (3.0, 0.25, False), (1.0, 0.3, False), (1.0, 0.2, True)):
        prob = FrameProblem(kin, obs, cfg, prior_scale=scale, robust=robust)
        R, t, _ = solve_frames(prob, R, t, max(int(n * frac), 1), lam0=1e-2)
    return R, t


@dataclass(frozen=True, eq=False)
class TrackResult:
    """Per-frame fit of one rig.

    R : (T, J, 3, 3) local joint rotations (NaN where invalid); t : (T, 3) metres
    valid : (T,) bool; n_seen : (T,) int
    fitting_err : (T,) float, metres, mean distance of seen markers to the fitted markers (NaN invalid)
    residual : (T, M, 3) fitted minus observed marker positions (NaN where unseen or invalid)
    bridged : (T,) bool or None, frames too few markers solve, estimated by the sequence (R, t, fitting_err and
              residual given there too); uncertainty_mm : (T,) their uncertainty, mm (NaN elsewhere), or None
    """

    R: np.ndarray
    t: np.ndarray
    valid: np.ndarray
    n_seen: np.ndarray
    fitting_err: np.ndarray
    residual: np.ndarray
    bridged: np.ndarray | None = None
    uncertainty_mm: np.ndarray | None = None

    @property
    def solved(self) -> np.ndarray:
        """(T,) bool: the frames with an answer, valid or bridged."""
        return self.valid if self.bridged is None else self.valid | self.bridged

    def rotvecs(self, pose_mean: np.ndarray) -> np.ndarray:
        """(T, 3 J) axis-angle minus the model's pose mean (the model's pose convention)."""
        T, J = self.R.shape[:2]
        return matrix_to_axis_angle(self.R).reshape(T, 3 * J) - pose_mean


def track_result(kin: Kinematics, obs, R, t, valid, n_seen) -> TrackResult:
    """TrackResult of solved frames: obs (T, M, 3) metres NaN unseen, R (T, J, 3, 3), t (T, 3),
    valid (T,) bool, n_seen (T,) int; invalid frames become NaN, residuals and fitting errors added."""
    T = obs.shape[0]
    R = R.copy()
    t = t.copy()
    R[~valid] = np.nan
    t[~valid] = np.nan
    res = np.full(obs.shape, np.nan)
    err = np.full(T, np.nan)
    for i in _pieces(np.flatnonzero(valid)):   # per-bone points (B, J, M, 3): a piece of frames at a time
        r = positions(kin, R[i], t[i]) - obs[i]
        res[i] = r
        d = np.linalg.norm(r, axis=-1)
        n = np.isfinite(d).sum(1)        # a bridged frame may see no marker at all: NaN, not a warning
        err[i] = np.where(n > 0, np.nansum(d, axis=1) / np.maximum(n, 1), np.nan)
    return TrackResult(R, t, valid, n_seen, err, res)


def _pieces(idx: np.ndarray) -> list[np.ndarray]:
    """idx (frame indices) in pieces of at most PIECE_FRAMES: what a whole sequence evaluates at once (the
    per-frame numbers do not depend on the piece; the memory then does not grow with the sequence)."""
    return [idx[a:a + PIECE_FRAMES] for a in range(0, len(idx), PIECE_FRAMES)]


def _cost(kin, obs, cfg, R, t, idx) -> np.ndarray:
    """FrameProblem(kin, obs[idx], cfg).cost(R[idx], t[idx]) a piece of frames at a time -> (len(idx),)."""
    return np.concatenate([FrameProblem(kin, obs[i], cfg).cost(R[i], t[i])[0] for i in _pieces(idx)]) \
        if len(idx) else np.zeros(0)


def track(rig: MarkerRig, obs: np.ndarray, cfg: FitConfig = FitConfig()) -> TrackResult:
    """Stage II over a sequence (see _track_pass); with cfg.bidirectional the sequence is also tracked
    backwards in time and each frame keeps the solution of lower data + prior cost, which escapes a
    wrong minimum that one direction carried along (then cfg.smooth_passes reconcile neighbours).

    obs : (T, M, 3) metres, NaN where unseen -> TrackResult
    """
    obs = np.asarray(obs, float)
    T, M = obs.shape[:2]
    if M != rig.n_markers:
        raise ModelError(f"model {rig.model.name}: {M} marker columns for {rig.n_markers} rig markers")
    kin = rig.kinematics()
    n_seen = np.isfinite(obs).all(-1).sum(1)
    valid = n_seen >= cfg.min_markers
    R, t = _track_pass(kin, obs, valid, cfg)
    if cfg.bidirectional and valid.any():
        Rb, tb = _track_pass(kin, obs[::-1], valid[::-1], cfg)
        Rb, tb = Rb[::-1], tb[::-1]
        idx = np.flatnonzero(valid)
        cf = _cost(kin, obs, cfg, R, t, idx)
        cb = _cost(kin, obs, cfg, Rb, tb, idx)
        back = idx[cb < cf]
        R[back], t[back] = Rb[back], tb[back]
    if cfg.smooth_passes and valid.any():
        R, t = _smooth(kin, obs, cfg, R, t, valid)
    if cfg.sequence and valid.sum() >= 3:
        from threadpoolctl import threadpool_limits

        from .banded import bridge_frames
        from .hand_sequence import hand_sequence

        bridged = bridge_frames(valid, int(cfg.bridge))
        with threadpool_limits(limits=1, user_api="blas"):   # its products are of 51 x 51 blocks
            R, t, rep = hand_sequence(kin, obs, cfg, R, t, valid, bridged=bridged, overwrite=True)
        unc = rep.uncertainty_mm if rep.uncertainty_mm is not None else np.full(T, np.nan)
        res = track_result(kin, obs, R, t, valid | bridged, n_seen)
        return replace(res, valid=valid, bridged=bridged, uncertainty_mm=unc)
    return track_result(kin, obs, R, t, valid, n_seen)


def _track_pass(kin: Kinematics, obs: np.ndarray, valid: np.ndarray, cfg: FitConfig):
    """One forward pass: per-frame pose and translation, warm-started from the previous frame.

    The sequence is cut into chunks of cfg.chunk frames; the chunks advance together (one batched LM
    per step, CHUNK_GROUP chunks a batch), each frame warm-started from, and tied by the velocity term to,
    the previous frame of its chunk. A chunk's first valid frame is initialised from scratch (init_frames), then chunks are
    re-tracked from their predecessor (_repair). returns R (T, J, 3, 3), t (T, 3) (identity / 0 where
    invalid)
    """
    T = obs.shape[0]
    J = len(kin.parents)
    R_all = np.tile(np.eye(3), (T, J, 1, 1))
    t_all = np.zeros((T, 3))
    if not valid.any():
        return R_all, t_all
    L = max(int(cfg.chunk), 1)
    starts = np.arange(0, T, L)
    ends = np.minimum(starts + L, T)
    # each chunk after the first begins cfg.overlap frames early: the burn-in gives its first own
    # frame a warm start and a velocity anchor, as in a sequential pass; burn-in results are dropped
    begin = np.maximum(starts - max(int(cfg.overlap), 0), 0)
    # first valid frame of each (extended) chunk, initialised from scratch in one batch (per group)
    first = np.array([s + np.argmax(valid[s:e]) if valid[s:e].any() else -1 for s, e in zip(begin, ends)])
    keep = first >= 0
    starts, ends, first = starts[keep], ends[keep], first[keep]
    for g in range(0, len(first), CHUNK_GROUP):   # the chunks of a group advance as one batch
        c = slice(g, g + CHUNK_GROUP)
        _advance(kin, obs, valid, cfg, starts[c], ends[c], first[c], R_all, t_all)
    own_first = np.maximum(first, starts)
    for _ in range(3):  # a chunk whose scratch start fell in a wrong minimum is re-tracked from its neighbour
        if not _repair(kin, obs, cfg, R_all, t_all, valid, own_first, ends):
            break
    return R_all, t_all


def _advance(kin, obs, valid, cfg, starts, ends, first, R_all, t_all) -> None:
    """Track a group of chunks (their own frames starts..ends, the first valid one `first`) in one batch:
    init_frames on the first frames, then a frame a step; each chunk writes only its own frames."""
    L = max(int(cfg.chunk), 1)
    R0, t0 = init_frames(None, obs[first], cfg, kin)
    own = first >= starts
    R_all[first[own]], t_all[first[own]] = R0[own], t0[own]
    R_cur, t_cur = R0, t0
    R_old, t_old = R0.copy(), t0.copy()  # the solution before R_cur, for the constant-velocity prediction
    has_old = np.zeros(len(first), bool)
    gap = np.ones(len(first))  # frames since the chunk's last valid solution
    for s in range(1, L + max(int(cfg.overlap), 0)):
        f = first + s
        live = f < ends
        if not live.any():
            break
        f = np.where(live, f, ends - 1)
        ok = live & valid[f]
        lost = live & ~valid[f]
        gap = np.where(lost, gap + 1, gap)
        has_old &= ~lost  # after a gap, predict from the last solution alone
        if ok.any():
            idx = np.flatnonzero(ok)
            Rp, tp = R_cur[idx], t_cur[idx]
            if cfg.predict:
                # constant velocity: R_pred = R_cur (R_old^T R_cur), t_pred = 2 t_cur - t_old
                h = has_old[idx]
                Rp = np.where(h[:, None, None, None], orthonormalise(Rp @ (np.swapaxes(R_old[idx], -1, -2) @ Rp)), Rp)
                tp = np.where(h[:, None], 2 * tp - t_old[idx], tp)
            wv = 1.0 / gap[idx] ** 2  # a longer gap ties the frame less to the last solution
            Rn, tn = _solve_rescued(kin, obs[f[idx]], cfg, Rp, tp, wv)
            R_old[idx], t_old[idx] = R_cur[idx], t_cur[idx]
            has_old[idx] = gap[idx] == 1.0
            R_cur[idx], t_cur[idx] = Rn, tn
            mine = f[idx] >= starts[idx]
            R_all[f[idx][mine]], t_all[f[idx][mine]] = Rn[mine], tn[mine]
            gap[idx] = 1.0


def _solve_rescued(kin, obs, cfg, R, t, wv):
    """Warm-started robust LM; frames left with a rejected marker (residual > cfg.rescue robust scales) are
    solved again from a plain least-squares pass, and that answer is kept where its robust cost is
    lower. A marker that reappears far from a drifted finger is then taken back, while a mislabelled
    one (whose plain fit costs more) stays rejected."""
    prob = FrameProblem(kin, obs, cfg, prev=(R, t, wv))
    Rn, tn, cn = solve_frames(prob, R, t, cfg.iterations)
    if cfg.robust_scale is None:
        return Rn, tn
    x = positions(kin, Rn, tn)
    d2 = np.where(prob.seen, ((x - prob.obs) ** 2).sum(-1), 0.0)
    bad = np.flatnonzero((d2 > (cfg.rescue * cfg.robust_scale) ** 2).any(-1))
    if len(bad):
        sub = FrameProblem(kin, obs[bad], cfg, prev=(R[bad], t[bad], wv[bad]))
        plain = FrameProblem(kin, obs[bad], cfg, prev=(R[bad], t[bad], wv[bad]), robust=False)
        Ra, ta, _ = solve_frames(plain, R[bad], t[bad], cfg.iterations)
        Ra, ta, ca = solve_frames(sub, Ra, ta, cfg.iterations)
        win = ca < cn[bad]
        Rn[bad[win]], tn[bad[win]] = Ra[win], ta[win]
    return Rn, tn


def _repair(kin, obs, cfg, R_all, t_all, valid, first, ends, self_accept=0.7) -> bool:
    """Re-track every chunk from the last solution before it (in place), CHUNK_GROUP chunks in one batch,
    each from that solution as it was before this pass, keeping a re-tracked frame where it has the lower
    cost; a chunk stops once both agree. returns whether any frame changed."""
    k = np.flatnonzero((first > 0) & valid[np.maximum(first - 1, 0)])
    if not len(k):
        return False
    start = first[k]
    R_from, t_from = R_all[start - 1].copy(), t_all[start - 1].copy()
    changed = False
    for g in range(0, len(k), CHUNK_GROUP):
        c = slice(g, g + CHUNK_GROUP)
        changed |= _repair_group(kin, obs, cfg, R_all, t_all, valid, start[c].copy(), ends[k[c]], R_from[c].copy(),
                                 t_from[c].copy(), self_accept)
    return changed


def _repair_group(kin, obs, cfg, R_all, t_all, valid, f, ends, R_cur, t_cur, self_accept) -> bool:
    """_repair's batch: chunks whose first own frames are f, last ends - 1, re-tracked from R_cur, t_cur."""
    live = np.ones(len(f), bool)
    changed = False
    while live.any():
        idx = np.flatnonzero(live & (f < ends))
        if not len(idx):
            break
        fi = f[idx]
        ok = valid[fi]
        use = idx[ok]
        if len(use):
            fu = f[use]
            prob = FrameProblem(kin, obs[fu], cfg, prev=(R_cur[use], t_cur[use], np.ones(len(use))))
            Rn, tn, _ = solve_frames(prob, R_cur[use], t_cur[use], cfg.iterations)
            # compare the two solutions on data and pose prior alone: clearly better or keep the old
            judge = FrameProblem(kin, obs[fu], cfg)
            cn, _ = judge.cost(Rn, tn)
            c_old, _ = judge.cost(R_all[fu], t_all[fu])
            better = cn < self_accept * c_old - 1e-12
            agree = (np.abs(log_so3(np.swapaxes(Rn, -1, -2) @ R_all[fu])).max((-1, -2)) < 0.02) & \
                    (np.abs(tn - t_all[fu]).max(-1) < 5e-4)
            if better.any():
                changed = True
                R_all[fu[better]], t_all[fu[better]] = Rn[better], tn[better]
            keep = np.where(better[:, None, None, None], Rn, R_all[fu])
            R_cur[use] = keep
            t_cur[use] = np.where(better[:, None], tn, t_all[fu])
            live[use[agree | ~better]] = False
        f[idx] += 1
        live &= f < ends
    return changed


def _smooth(kin, obs, cfg, R, t, valid):
    """Jacobi sweeps: every valid frame re-solved at once, tied to both neighbours' last solutions."""
    T = obs.shape[0]
    idx = np.flatnonzero(valid)
    prev_i = np.clip(idx - 1, 0, T - 1)
    next_i = np.clip(idx + 1, 0, T - 1)
    wp = (valid[prev_i] & (idx > 0)).astype(float)
    wn = (valid[next_i] & (idx < T - 1)).astype(float)
    for _ in range(cfg.smooth_passes):
        Rs, ts = R.copy(), t.copy()
        for k in _pieces(np.arange(len(idx))):   # each frame from the last sweep's neighbours: pieces are exact
            i, p, q = idx[k], prev_i[k], next_i[k]
            prob = FrameProblem(kin, obs[i], cfg, prev=(R[p], t[p], wp[k]), nxt=(R[q], t[q], wn[k]))
            Rs[i], ts[i], _ = solve_frames(prob, R[i], t[i], 2)
        R, t = Rs, ts
    return R, t
