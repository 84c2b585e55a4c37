"""Batched Levenberg-Marquardt for the poses of many independent frames of one marker rig.

The solver works on many independent frames at once (a batch B): one forward pass, one analytic
Jacobian (articap.solvers.kinematics) and one batched (B, n, n) linear solve per Levenberg-Marquardt
iteration, n = 3 J + 3. Rotations are updated multiplicatively in each joint's local frame,
R_j <- R_j exp([delta_j]x).

Cost per frame (all terms squared and summed):
  data      sum_m rho(|x_m - y_m|^2) over seen markers, rho Geman-McClure of scale `robust_scale`
            (metres) or plain squares when robust_scale is None; IRLS weights inside LM
  prior     pose_prior^2 * |log R_j - mean_j|^2 for joints 1..J-1 (metres per radian)
  temporal  velocity^2 * |log(Rprev_j^T R_j)|^2 for every joint and velocity_trans^2 |t - tprev|^2
The log terms are linearised with the inverse right Jacobian of SO(3).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.geometry.rotations import axis_angle_to_matrix, log_so3, so3_right_jacobian_inv

from .kinematics import Kinematics, chain, jacobian, skin_points
from .rig_kernels import (
    apply_step_rigid,
    chain_rigid,
    damped_solve,
    data_normal,
    log_so3_rigid,
    prior_normal,
    right_jacobian_inv_rigid,
    skin_rigid,
)

#: rigs marked compiled (Kinematics.compiled, the bodies') without pose correctives take the compiled path
#: (rig_kernels): points skinned over their weighted joints, the data term's normal equations over each
#: marker's chain blocks only, the damped step by a Cholesky factorisation leaves first; False: the dense
#: numpy path for every rig (the reference the tests compare against)
SPARSE_NORMAL = True


@dataclass(frozen=True)
class FitConfig:
    """Weights of the per-frame cost (see the module docstring) and solver settings.

    pose_prior     : metres per radian of joint rotation away from the model's mean pose
    velocity       : metres per radian of joint rotation change from the previous frame
    velocity_trans : metres per metre of translation change from the previous frame
    robust_scale   : metres, Geman-McClure scale; None for plain least squares
    iterations     : LM iterations per warm-started frame
    init_iterations: LM iterations per frame initialised from scratch (split over a prior continuation)
    min_markers    : frames with fewer seen markers are invalid (NaN output)
    chunk          : frames tracked sequentially per chunk; chunks run as one batch
    overlap        : burn-in frames a chunk tracks before its own first frame (dropped afterwards)
    smooth_passes  : temporal smoothing sweeps over the whole sequence after tracking (0: none)
    sequence       : after tracking, the sequence estimate of all frames at once under an acceleration prior
                     (articap.solvers.hand_sequence; the smoothing sweeps then have nothing left to do)
    bridge         : with sequence, the longest run of frames with fewer than min_markers seen markers that the
                     estimate bridges, in frames (0: none); bridged frames stay invalid, flagged `bridged`
    predict        : warm-start from, and tie the temporal term to, a constant-velocity prediction
                     from the two previous frames (else the previous frame itself); off by default,
                     it amplified noise into overshoot on the ARCTIC-driven captures
    rescue         : a frame left with a marker farther than rescue * robust_scale is solved again
                     from a plain least-squares pass (kept where its robust cost is lower)
    """

    pose_prior: float = 0.0005
    velocity: float = 0.003
    velocity_trans: float = 0.05
    robust_scale: float | None = 0.008
    iterations: int = 4
    init_iterations: int = 40
    min_markers: int = 6
    chunk: int = 48
    overlap: int = 12
    smooth_passes: int = 0
    sequence: bool = False
    bridge: int = 0
    predict: bool = False
    bidirectional: bool = False
    rescue: float = 2.0
    tolerance: float = 1e-7


def _gm(sq: np.ndarray, scale: float | None):
    """Geman-McClure rho(s) and IRLS weight rho'(s) for squared distances s (metres^2)."""
    if scale is None:
        return sq, np.ones_like(sq)
    c = scale * scale
    return c * sq / (c + sq), (c / (c + sq)) ** 2


class FrameProblem:
    """A batch of B independent frames of one rig: data, optional temporal anchors, priors.

    kin : the rig's Kinematics (M markers, J joints)
    obs : (B, M, 3) metres, NaN where unseen
    prev, nxt : optional temporal anchors (R (B, J, 3, 3), t (B, 3) metres, weight (B,)) the velocity
                terms tie each frame to
    prior_scale : multiplies cfg.pose_prior (a strong prior relaxed during initialisation)
    robust : Geman-McClure data term (cfg.robust_scale) when True, plain squares when False
    """

    def __init__(self, kin: Kinematics, obs: np.ndarray, cfg: FitConfig, prev=None, nxt=None,
                 prior_scale: float = 1.0, robust: bool = True):
        self.kin = kin
        self.seen = np.isfinite(obs).all(-1)
        self.obs = np.where(self.seen[..., None], obs, 0.0)
        self.cfg = cfg
        self.anchors = [a for a in (prev, nxt) if a is not None]  # each (R (B,J,3,3), t (B,3), weight (B,))
        self.wp = cfg.pose_prior * prior_scale
        self.scale = cfg.robust_scale if robust else None
        self.compiled = kin.compiled and kin.posedirs is None and SPARSE_NORMAL

    def cost(self, R, t):
        """Per-frame cost (B,) at R (B, J, 3, 3), t (B, 3), and the cache (Rg, o, x, xk, IRLS weights,
        pose-prior residual phi) that `normal` reuses."""
        if self.compiled:
            Rg, o = chain_rigid(self.kin.parents, self.kin.J_rest, R, t)
            x, xk = skin_rigid(self.kin.sparsity, Rg, o, self.kin.p_base, self.kin.J_rest)
        else:
            Rg, o = chain(self.kin.parents, self.kin.J_rest, R, t)
            x, xk, _ = skin_points(self.kin, R, Rg, o)
        sq = np.where(self.seen, ((x - self.obs) ** 2).sum(-1), 0.0)
        rho, w = _gm(sq, self.scale)
        c = rho.sum(-1)
        phi = (log_so3_rigid(R[:, 1:]) if self.compiled else log_so3(R[:, 1:])) - self.kin.pose_mean[1:]
        c = c + self.wp ** 2 * np.einsum("bjx,jxy,bjy->b", phi, self.kin.prior_P, phi)
        for Ra, ta, wa in self.anchors:
            dphi = log_so3(np.swapaxes(Ra, -1, -2) @ R)
            c = c + wa * (self.cfg.velocity ** 2 * (dphi ** 2).sum((-1, -2))
                          + self.cfg.velocity_trans ** 2 * ((t - ta) ** 2).sum(-1))
        return c, (Rg, o, x, xk, w, phi)

    def step(self, R, t, cache, lam):
        """Solve the damped normal equations; returns delta (B, n)."""
        H, g = self.normal(R, t, cache)
        if self.compiled:
            return damped_solve(H, g, lam)
        n = H.shape[1]
        d = np.einsum("bii->bi", H)
        Hd = H + (lam[:, None] * d + 1e-12)[:, :, None] * np.eye(n)
        return -np.linalg.solve(Hd, g[..., None])[..., 0]

    def normal(self, R, t, cache):
        """Gauss-Newton normal equations H (B, n, n), g (B, n) at (R, t) with IRLS weights."""
        kin, cfg = self.kin, self.cfg
        Rg, o, x, xk, w, phi = cache
        B, J = R.shape[:2]
        n = 3 * J + 3
        if self.compiled:
            # no pose correctives: each marker's Jacobian row is non-zero only on its chain to the root
            r = (x - self.obs) * self.seen[..., None]
            H, g = data_normal(kin.sparsity, Rg, o, xk, w * self.seen, r)
        else:
            A = jacobian(kin, R, Rg, o, xk).reshape(B, -1, n)
            wm = np.repeat(w * self.seen, 3, axis=1)                 # (B, 3M)
            r = ((x - self.obs) * self.seen[..., None]).reshape(B, -1)
            Aw = A * wm[..., None]
            H = np.swapaxes(Aw, 1, 2) @ A
            g = np.einsum("bkn,bk->bn", Aw, r)
        # pose prior on joints 1..J-1
        jr_inv = right_jacobian_inv_rigid if self.compiled else so3_right_jacobian_inv
        Jp = jr_inv(phi + kin.pose_mean[1:]) if np.any(kin.pose_mean) else jr_inv(phi)
        Hb = H.reshape(B, J + 1, 3, J + 1, 3)  # a view: 3x3 blocks, joints then translation
        gb = g.reshape(B, J + 1, 3)
        if self.compiled:
            prior_normal(H, g, Jp, kin.prior_P, phi, self.wp ** 2)
        else:
            PJ = kin.prior_P @ Jp  # prior precision (J-1, 3, 3), identity unless the rig sets axes
            Hp = self.wp ** 2 * np.swapaxes(Jp, -1, -2) @ PJ
            gp = self.wp ** 2 * np.einsum("bjca,bjc->bja", PJ, phi)
            ar = np.arange(1, J)
            Hb[:, ar, :, ar, :] += np.moveaxis(Hp, 1, 0)
            gb[:, 1:J] += gp
        for Ra, ta, wa in self.anchors:
            dphi = log_so3(np.swapaxes(Ra, -1, -2) @ R)
            Jv = so3_right_jacobian_inv(dphi)
            wv = (wa * cfg.velocity ** 2)[:, None, None, None]
            Hv = wv * np.swapaxes(Jv, -1, -2) @ Jv
            gv = wv[..., 0] * np.einsum("bjca,bjc->bja", Jv, dphi)
            ar = np.arange(J)
            Hb[:, ar, :, ar, :] += np.moveaxis(Hv, 1, 0)
            gb[:, :J] += gv
            wt = wa * cfg.velocity_trans ** 2
            H[:, 3 * J:, 3 * J:] += wt[:, None, None] * np.eye(3)
            g[:, 3 * J:] += wt[:, None] * (t - ta)
        return H, g


def orthonormalise(R):
    """One Newton step of the polar decomposition: keeps long products of rotations orthonormal."""
    return 1.5 * R - 0.5 * R @ np.swapaxes(R, -1, -2) @ R


def apply_step(R, t, delta):
    """Apply an LM step: R (B, J, 3, 3) <- R exp([delta_j]x), t (B, 3) <- t + delta_t; delta (B, 3 J + 3)."""
    B, J = R.shape[:2]
    Rn = orthonormalise(R @ axis_angle_to_matrix(delta[:, :3 * J].reshape(B, J, 3)))
    return Rn, t + delta[:, 3 * J:]


def solve_frames(prob: FrameProblem, R: np.ndarray, t: np.ndarray, iterations: int, lam0: float = 1e-3):
    """Batched LM: per-frame damping, accept a step only where it lowers that frame's cost.

    R : (B, J, 3, 3), t : (B, 3) start values -> refined R, t and final cost (B,)
    """
    R, t = R.copy(), t.copy()
    lam = np.full(R.shape[0], lam0)
    c, cache = prob.cost(R, t)
    for _ in range(iterations):
        delta = prob.step(R, t, cache, lam)
        Rn, tn = apply_step_rigid(R, t, delta) if prob.compiled else apply_step(R, t, delta)
        cn, cache_n = prob.cost(Rn, tn)
        ok = cn <= c
        R[ok], t[ok], c[ok] = Rn[ok], tn[ok], cn[ok]
        if ok.all():
            cache = cache_n
        else:
            _, cache = prob.cost(R, t)
        lam = np.where(ok, np.maximum(lam / 3.0, 1e-9), lam * 4.0)
        if np.all(np.abs(delta).max(-1) < prob.cfg.tolerance):
            break
    return R, t, c
