"""Stage I: a subject's shape and every marker's rest-frame offset, from a few well-seen frames.

`fit_rig` solves shape, offsets and the chosen frames' poses jointly by LM on the Schur complement of
the per-frame pose blocks: one dense problem over [shape (S), offsets (3 M), per-frame [delta (3 J),
t (3)]] whose frames couple only through shape and offsets. The per-frame blocks are stage II's
(articap.solvers.marker_solve); offsets have an anisotropic prior, firm along the rest normal (the
distance from the skin is known), loose in the tangent plane (the placement is not).

Given the capture's rate, the chosen frames' markers are first denoised by a local quadratic over
`ShapeConfig.smooth_seconds` (`denoise`): stage I fits a few frames, so their noise goes straight into
the shape and offsets (on held-out ARCTIC hands at 0.3 mm noise a noise-free stage I was worth 0.2 mm of
MPJPE); the quadratic follows the motion at the window's centre (its odd error terms cancel).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import correlate1d

from .kinematics import jacobian, shape_jacobian
from .marker_rig import MarkerRig
from .marker_solve import FitConfig, FrameProblem, apply_step
from .tracking import init_frames, track_result


@dataclass(frozen=True)
class ShapeConfig:
    """Stage I settings.

    n_frames      : well-seen frames, spread over the captures, fitted jointly
    min_frames    : with fewer usable frames than this the fit is weak (the hands stage says so)
    shape_prior   : metres per unit shape coefficient (Tikhonov towards the mean shape; a unit is one standard
                    deviation of the shape space: 4.5e-4 measured best on held-out ARCTIC hands, 1e-4 to 1e-3)
    offset_normal : metres per metre of offset change along the rest normal (distance from skin is known)
    offset_tangent: metres per metre of offset change in the tangent plane (placement is not)
    iterations    : LM iterations of the joint problem
    cover         : frames are added until every marker the captures see is seen in this many chosen frames
                    (its latent offset is then fitted from data, not from the prior alone)
    smooth_seconds: the denoising window (seconds) when the rate is known; 0: the raw samples
    """

    n_frames: int = 24
    min_frames: int = 12
    shape_prior: float = 4.5e-4
    offset_normal: float = 1.0
    offset_tangent: float = 1.0
    iterations: int = 40
    tolerance: float = 1e-9
    cover: int = 0
    smooth_seconds: float = 0.175


def denoise(obs: np.ndarray, window: int) -> np.ndarray:
    """Each seen sample replaced by a least-squares quadratic in time through the seen samples of its window
    (`window` frames, odd; Savitzky-Golay that tolerates gaps). A sample whose window sees fewer than three
    quarters of its frames, or either half fewer than a third (the fit would extrapolate), is left out (NaN):
    stage I wants a few clean frames, not every sample (kept raw they cost the ARCTIC hands 0.1-0.2 mm).
    A capture shorter than the window is returned as it is.

    obs : (T, M, 3) metres, NaN unseen -> (T, M, 3)
    """
    obs = np.asarray(obs, float)
    h = window // 2
    if h < 2 or len(obs) < window:
        return obs.copy()
    seen = np.isfinite(obs).all(-1)
    w = seen.astype(float)
    x = np.where(seen[..., None], obs, 0.0)
    k = np.arange(-h, h + 1, dtype=float)
    # moments over the window centred on each frame: S_p = sum w k^p, b_p = sum w x k^p
    S = [correlate1d(w, k ** p, axis=0, mode="constant") for p in range(5)]
    b = [correlate1d(x, k ** p, axis=0, mode="constant") for p in range(3)]
    A = np.stack([np.stack(S[i:i + 3], -1) for i in range(3)], -2)            # (T, M, 3, 3)
    side = correlate1d(w, (k < 0).astype(float), axis=0, mode="constant")    # seen samples before
    after = correlate1d(w, (k > 0).astype(float), axis=0, mode="constant")
    ok = seen & (S[0] >= 0.75 * window) & (np.minimum(side, after) >= h / 3)
    out = np.full_like(obs, np.nan)
    if ok.any():
        B = np.stack(b, -1)[ok]                                                # (n, 3 coords, 3 powers)
        coef = np.linalg.solve(A[ok][:, None], B[..., None])[..., 0]
        out[ok] = coef[..., 0]
    return out


def select_frames(obs: np.ndarray, n: int, min_markers: int, *, cover: int = 0) -> np.ndarray:
    """Indices of n well-seen frames spread over the sequence: the valid frames (seeing min_markers or more)
    are cut into n runs of equal count and the frame seeing most markers (the earliest on ties) is taken
    from each. With cover > 0, a marker seen in fewer than `cover` chosen frames adds the valid frames
    seeing it (most markers first) until it is in `cover` of them or none is left: a marker that the best
    frames miss (a shoulder marker hidden while the arm is raised) still gets its offset from data.

    obs : (T, M, 3) NaN unseen -> (<= n + M cover,) int, sorted
    """
    seen_m = np.isfinite(obs).all(-1)
    seen = seen_m.sum(1)
    ok = np.flatnonzero(seen >= min_markers)
    if len(ok) == 0:
        return ok
    groups = np.array_split(ok, min(n, len(ok)))
    idx = [int(g[np.argmax(seen[g])]) for g in groups]
    if cover > 0:
        for m in range(obs.shape[1]):
            cand = ok[seen_m[ok, m]]
            short = cover - int(seen_m[idx, m].sum())
            if short <= 0 or not len(cand):
                continue
            cand = cand[~np.isin(cand, idx)]
            idx += [int(f) for f in cand[np.argsort(-seen[cand], kind="stable")[:short]]]
    return np.array(sorted(idx), dtype=np.intp)


def fit_rig(rig: MarkerRig, obs: np.ndarray, cfg: FitConfig = FitConfig(), shape_cfg: ShapeConfig = ShapeConfig()):
    """Stage I: shape, every marker's rest-frame offset and the poses of a few frames, jointly.

    obs : (F, M, 3) metres, NaN unseen: the chosen frames (see select_frames)
    returns (fitted rig, info {"R" (F, J, 3, 3), "t" (F, 3), "rms" metres, "iterations"})

    One dense LM problem over [shape (S), offsets (3 M), per-frame [delta (3 J), t (3)]], the normal
    equations assembled from per-frame blocks (the frames couple only through shape and offsets).
    Offsets have an anisotropic prior: firm along the rest normal, loose in the tangent plane.
    """
    obs = np.asarray(obs, float)
    F, M = obs.shape[:2]
    S, J = rig.model.n_shape, rig.model.n_joints
    n = 3 * J + 3
    R, t = init_frames(rig, obs, cfg)
    beta, off = rig.shape.copy(), rig.offsets.copy()
    nn = np.einsum("ma,mb->mab", rig.normal, rig.normal)
    P = (shape_cfg.offset_normal * nn + shape_cfg.offset_tangent * (np.eye(3) - nn))  # (M, 3, 3)
    PtP = np.swapaxes(P, 1, 2) @ P
    ng = S + 3 * M

    def total(beta, off, R, t):
        kin = rig.kinematics(beta, off)
        prob = FrameProblem(kin, obs, cfg)
        c, cache = prob.cost(R, t)
        dd = off - rig.offset0
        prior = shape_cfg.shape_prior ** 2 * beta @ beta + np.einsum("ma,mab,mb->", dd, PtP, dd)
        return c.sum() + prior, kin, prob, cache

    c, kin, prob, cache = total(beta, off, R, t)
    lam = 1e-3
    it = 0
    for it in range(1, shape_cfg.iterations + 1):
        Rg, o, x, xk, w, phi = cache
        A = jacobian(kin, R, Rg, o, xk).reshape(F, 3 * M, n)
        Gs = shape_jacobian(kin, Rg).reshape(F, 3 * M, S)
        WR = np.einsum("mk,bkac->bmac", kin.W, Rg)
        Go = np.zeros((F, M, 3, M, 3))
        Go[:, np.arange(M), :, np.arange(M), :] = np.moveaxis(WR, 1, 0)
        G = np.concatenate([Gs, Go.reshape(F, 3 * M, 3 * M)], axis=2)  # (F, 3M, ng)
        wm = np.repeat(w * prob.seen, 3, axis=1)[..., None]
        r = ((x - prob.obs) * prob.seen[..., None]).reshape(F, 3 * M)
        # per-frame pose blocks (data + pose prior) from the stage II machinery
        Hpp, gp = prob.normal(R, t, cache)
        Gw = G * wm
        Hgg = np.einsum("fkg,fkh->gh", Gw, G)
        gg = np.einsum("fkg,fk->g", Gw, r)
        Hgp = np.einsum("fkg,fkn->fgn", Gw, A)
        Hgg[:S, :S] += shape_cfg.shape_prior ** 2 * np.eye(S)
        gg[:S] += shape_cfg.shape_prior ** 2 * beta
        dd = off - rig.offset0
        for m in range(M):
            sl = slice(S + 3 * m, S + 3 * m + 3)
            Hgg[sl, sl] += PtP[m]
            gg[sl] += PtP[m] @ dd[m]
        improved = False
        for _ in range(8):  # raise the damping until the step lowers the cost
            # Schur complement: eliminate the per-frame pose blocks, solve the small global system
            Hppd = Hpp + (lam * np.einsum("fii->fi", Hpp) + 1e-15)[:, :, None] * np.eye(n)
            Hggd = Hgg + (lam * np.diag(Hgg) + 1e-15) * np.eye(ng)
            X = np.linalg.solve(Hppd, np.concatenate([np.swapaxes(Hgp, 1, 2), gp[..., None]], axis=2))
            Sred = Hggd - np.einsum("fgn,fnh->gh", Hgp, X[..., :ng])
            rhs = gg - np.einsum("fgn,fn->g", Hgp, X[..., ng])
            dg = -np.linalg.solve(Sred, rhs)
            dp = -(X[..., ng] + X[..., :ng] @ dg)
            delta = np.concatenate([dg, dp.ravel()])
            nb = beta + dg[:S]
            no = off + dg[S:].reshape(M, 3)
            Rn, tn = apply_step(R, t, dp)
            cn, kin_n, prob_n, cache_n = total(nb, no, Rn, tn)
            if cn <= c:
                beta, off, R, t, c, kin, prob, cache = nb, no, Rn, tn, cn, kin_n, prob_n, cache_n
                lam = max(lam / 3.0, 1e-9)
                improved = True
                break
            lam *= 4.0
        if not improved or np.abs(delta).max() < shape_cfg.tolerance:
            break
    fitted = rig.with_fit(beta, off)
    res = track_result(fitted.kinematics(), obs, R, t, np.ones(F, bool), np.isfinite(obs).all(-1).sum(1))
    d = np.linalg.norm(res.residual, axis=-1)
    rms = float(np.sqrt(np.nanmean(d ** 2)))
    return fitted, {"R": R, "t": t, "rms": rms, "iterations": it}
