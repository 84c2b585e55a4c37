"""Marker fitting for any LBS model (hands, bodies): markers as extra skinned vertices, batched LM.

A marker is its rest vertex plus a latent offset (3-vector in the rest frame, MoSh++'s formulation),
skinned with that vertex's weights and pose correctives, so it moves exactly like an extra vertex.

The solver works on many independent frames at once (a batch B): one forward pass, one analytic
Jacobian and one batched (B, n, n) linear solve per Levenberg-Marquardt iteration, n = 3 J + 3.
Rotations are updated multiplicatively in each joint's local frame, R_j <- R_j exp([delta_j]x),
which gives the simple exact Jacobian d x / d delta_j = -[s_j - m_j o_j]x Rg_j, where o_j, Rg_j are
joint j's world position and rotation, m_j the point's skinning weight on j's subtree and s_j the
matching weighted sum of the per-bone transformed points. Pose correctives are included exactly.

Cost per frame (all terms squared and summed):
  data      sum_m rho(|x_m - y_m|^2) over seen markers, rho Geman-McClure of scale `robust_scale`
            (metres) or plain squares when robust_scale is None; IRLS weights inside LM
  prior     pose_prior^2 * |log R_j - mean_j|^2 for joints 1..J-1 (metres per radian)
  temporal  velocity^2 * |log(Rprev_j^T R_j)|^2 for every joint and velocity_trans^2 |t - tprev|^2

Sequences (`track`): the frames are cut into chunks that advance together as one batch, each frame
warm-started from the previous one of its chunk; a chunk's first frame is initialised from scratch
(rigid alignment of the palm, then LM relaxing a strong pose prior), and each chunk is then re-tracked
from its predecessor's last frame where that gives a clearly lower cost (a wrong scratch start does
not survive). Stage I (`fit_rig`) solves shape, offsets and a few frames' poses jointly by LM on the
Schur complement of the per-frame pose blocks.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.errors import ModelError
from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle, skew

from .lbs import LBSModel, vertex_normals

# --------------------------------------------------------------------------- small SO(3) helpers
log_so3 = matrix_to_axis_angle  # the SO(3) logarithm, named as the Lie-group maths here reads


def _right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3): d log(exp(phi) exp(delta)) / d delta at delta = 0."""
    theta = np.linalg.norm(phi, axis=-1)
    K = skew(phi)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    c = np.where(small, 1.0 / 12.0 + theta**2 / 720.0,
                 1.0 / t**2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(np.where(small, 1.0, t))))
    return np.eye(3) + 0.5 * K + c[..., None, None] * (K @ K)


# --------------------------------------------------------------------------- the marker rig
@dataclass(frozen=True, eq=False)
class MarkerRig:
    """Markers attached to an LBS model.

    model   : LBSModel
    labels  : (M,) str
    vertex  : (M,) int, the vertex each marker sits on
    offset0 : (M, 3) float, metres, rest-frame offset the prior pulls towards (layout offset * normal)
    offsets : (M, 3) float, metres, current latent offsets (== offset0 until stage I fits them)
    shape   : (S,) float, shape coefficients
    normal  : (M, 3) float, unit rest-pose normals at the vertices (the offset prior's directions)
    prior_P : (J-1, 3, 3) float or None, per-joint pose-prior precision in the joint's rest frame
              (None: isotropic); see twist_prior
    """

    model: LBSModel
    labels: tuple
    vertex: np.ndarray
    offset0: np.ndarray
    offsets: np.ndarray
    shape: np.ndarray
    normal: np.ndarray
    prior_P: np.ndarray | None = None

    @property
    def n_markers(self) -> int:
        return len(self.labels)

    def with_fit(self, shape: np.ndarray, offsets: np.ndarray) -> "MarkerRig":
        return MarkerRig(self.model, self.labels, self.vertex, self.offset0,
                         np.asarray(offsets, float).reshape(-1, 3).copy(), np.asarray(shape, float).copy(), self.normal,
                         self.prior_P)

    def with_prior(self, prior_P: np.ndarray | None) -> "MarkerRig":
        return MarkerRig(self.model, self.labels, self.vertex, self.offset0, self.offsets, self.shape, self.normal,
                         None if prior_P is None else np.asarray(prior_P, float))

    def offsets_by_label(self) -> dict:
        """{label: (3,) rest-frame offset, metres}"""
        return {lab: self.offsets[i].copy() for i, lab in enumerate(self.labels)}


def rest_normals(model: LBSModel, vertex: np.ndarray) -> np.ndarray:
    """(M, 3) unit rest-pose normals at `vertex`; models without faces use the direction away from
    the vertex's skinning-weighted joint (a cylinder-like limb normal)."""
    vertex = np.asarray(vertex, int)
    faces = np.asarray(model.faces).reshape(-1, 3)
    n = vertex_normals(model.v_template, faces)[vertex] if len(faces) else np.zeros((len(vertex), 3))
    joints = model.J_regressor @ model.v_template
    bad = np.linalg.norm(n, axis=1) < 0.5
    if bad.any():
        d = model.v_template[vertex[bad]] - model.weights[vertex[bad]] @ joints
        n[bad] = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return n


def twist_prior(model: LBSModel, twist: float = 4.0) -> np.ndarray:
    """(J-1, 3, 3) pose-prior precisions that penalise rotation about each bone's own axis `twist` times
    more than bending (a bone's twist moves a marker sitting near that axis little, so the markers
    leave it to the prior). The axis runs from the joint to its first child, or for a leaf to the
    model's nearest tip vertex (else along the parent bone)."""
    J = model.n_joints
    joints = model.J_regressor @ model.v_template
    tips = model.v_template[model.tip_vertices] if len(model.tip_vertices) else np.zeros((0, 3))
    out = np.tile(np.eye(3), (J - 1, 1, 1))
    for j in range(1, J):
        kids = np.flatnonzero(model.parents == j)
        if len(kids):
            b = joints[kids[0]] - joints[j]
        elif len(tips):
            b = tips[np.argmin(np.linalg.norm(tips - joints[j], axis=1))] - joints[j]
        else:
            b = joints[j] - joints[model.parents[j]]
        b = b / max(np.linalg.norm(b), 1e-12)
        out[j - 1] += (twist - 1.0) * np.outer(b, b)
    return out


def make_rig(model: LBSModel, markers: dict, side: str | None = None, *, shape=None, offsets=None) -> MarkerRig:
    """Rig from a layout {label: {"side", "vertex", "offset"}} (offset: metres along the rest normal),
    keeping the labels of `side` (all when side is None) in layout order.

    offsets : optional {label: (3,)} fitted rest-frame offsets (metres) replacing the layout ones
    """
    labels = tuple(lab for lab, m in markers.items() if side is None or m.get("side") == side)
    vertex = np.array([int(markers[lab]["vertex"]) for lab in labels], dtype=np.intp)
    if len(vertex) and (vertex.min() < 0 or vertex.max() >= model.n_vertices):
        bad = next(lab for lab, v in zip(labels, vertex) if not 0 <= v < model.n_vertices)
        raise ModelError(f"model {model.name}: marker {bad} sits on vertex {markers[bad]['vertex']}, "
                         f"the model has {model.n_vertices} vertices")
    dist = np.array([float(markers[lab].get("offset", 0.0)) for lab in labels]).reshape(-1, 1)
    normal = rest_normals(model, vertex) if len(labels) else np.zeros((0, 3))
    offset0 = dist * normal
    cur = offset0.copy()
    if offsets:
        for i, lab in enumerate(labels):
            if lab in offsets:
                cur[i] = np.asarray(offsets[lab], float)
    beta = np.zeros(model.n_shape) if shape is None else np.asarray(shape, float).reshape(-1)
    if beta.shape[0] != model.n_shape:
        raise ModelError(f"model {model.name}: {beta.shape[0]} shape coefficients given, the model has {model.n_shape}")
    return MarkerRig(model, labels, vertex, offset0, cur, beta, normal)


# --------------------------------------------------------------------------- kinematics
@dataclass(frozen=True, eq=False)
class _Kin:
    """Per-rig constants for the batched forward pass."""

    parents: np.ndarray       # (J,)
    W: np.ndarray             # (M, J) skinning weights of the marker vertices
    subtree: np.ndarray       # (J, J) 1 where k is in the subtree of j (j itself included)
    p_base: np.ndarray        # (M, 3) rest marker points without pose correctives (shape applied)
    J_rest: np.ndarray        # (J, 3) rest joints (shape applied)
    posedirs: np.ndarray | None  # (M, 3, J-1, 9) or None when the markers have no correctives
    shapedirs: np.ndarray     # (M, 3, S) marker shape directions
    J_shapedirs: np.ndarray   # (J, 3, S)
    pose_mean: np.ndarray     # (J, 3)
    prior_P: np.ndarray       # (J-1, 3, 3) pose prior precision per joint (relative to FitConfig.pose_prior)


def _kin(rig: MarkerRig, shape=None, offsets=None) -> _Kin:
    m = rig.model
    J = m.n_joints
    beta = rig.shape if shape is None else shape
    off = rig.offsets if offsets is None else offsets
    sd = m.shapedirs[rig.vertex]
    Jsd = np.einsum("jv,vcs->jcs", m.J_regressor, m.shapedirs)
    p_base = m.v_template[rig.vertex] + sd @ beta + off
    J_rest = m.J_regressor @ m.v_template + Jsd @ beta
    pd = m.posedirs[rig.vertex].reshape(len(rig.vertex), 3, J - 1, 9)
    sub = np.zeros((J, J))
    for k in range(J):  # walk up from k marking every ancestor
        j = k
        while j >= 0:
            sub[j, k] = 1.0
            j = m.parents[j]
    P = np.tile(np.eye(3), (J - 1, 1, 1)) if rig.prior_P is None else rig.prior_P
    return _Kin(np.asarray(m.parents), m.weights[rig.vertex], sub, p_base, J_rest,
                pd if np.any(pd) else None, sd, Jsd, m.pose_mean.reshape(J, 3), P)


def _chain(kin: _Kin, R: np.ndarray, t: np.ndarray):
    """World rotations Rg (B, J, 3, 3) and joint positions o (B, J, 3) for local rotations R."""
    B, J = R.shape[:2]
    Rg = np.empty_like(R)
    o = np.empty((B, J, 3))
    Rg[:, 0] = R[:, 0]
    o[:, 0] = kin.J_rest[0] + t
    for j in range(1, J):
        p = kin.parents[j]
        Rg[:, j] = Rg[:, p] @ R[:, j]
        o[:, j] = o[:, p] + Rg[:, p] @ (kin.J_rest[j] - kin.J_rest[p])
    return Rg, o


def _points(kin: _Kin, R: np.ndarray, Rg: np.ndarray, o: np.ndarray):
    """Marker world points x (B, M, 3), per-bone points xk (B, J, M, 3), rest points p (B, M, 3)."""
    p = np.broadcast_to(kin.p_base, (R.shape[0],) + kin.p_base.shape)
    if kin.posedirs is not None:
        feat = (R[:, 1:] - np.eye(3)).reshape(R.shape[0], -1, 9)
        p = p + np.einsum("mcjk,bjk->bmc", kin.posedirs, feat)
    # xk[b, k, m] = Rg_k (p_m - J_k) + o_k: the point carried rigidly by bone k
    xk = np.einsum("bkac,bkmc->bkma", Rg, p[:, None] - kin.J_rest[None, :, None]) + o[:, :, None]
    x = np.einsum("mk,bkma->bma", kin.W, xk)
    return x, xk, p


def marker_positions(rig: MarkerRig, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World marker positions (B, M, 3) for local joint rotations R (B, J, 3, 3), translation t (B, 3)."""
    kin = _kin(rig)
    Rg, o = _chain(kin, R, t)
    return _points(kin, R, Rg, o)[0]


def _jacobian(kin: _Kin, R, Rg, o, xk):
    """d x / d [delta_0..delta_{J-1}, t] as (B, M, 3, 3 J + 3)."""
    B, J = R.shape[:2]
    M = kin.W.shape[0]
    wx = kin.W.T[None, :, :, None] * xk                       # (B, J, M, 3)
    s = np.einsum("jk,bkmc->bjmc", kin.subtree, wx)           # subtree sums
    msum = kin.subtree @ kin.W.T                              # (J, M)
    lever = s - msum[None, :, :, None] * o[:, :, None]        # (B, J, M, 3)
    Jrot = -np.einsum("bjmac,bjcd->bmajd", skew(lever), Rg)  # (B, M, 3, J, 3)
    if kin.posedirs is not None:
        # d p / d delta_{j,i} = posedirs_j : vec(R_j [e_i]x), carried to the world by the blended rotation
        E = skew(np.eye(3))                                  # (3 i, 3, 3)
        dfeat = np.einsum("bjae,iec->bjiac", R[:, 1:], E).reshape(B, J - 1, 3, 9)
        dp = np.einsum("mcjk,bjik->bmcji", kin.posedirs, dfeat)
        WR = np.einsum("mk,bkac->bmac", kin.W, Rg)
        Jrot[:, :, :, 1:] += np.einsum("bmac,bmcji->bmaji", WR, dp)
    out = np.empty((B, M, 3, 3 * J + 3))
    out[..., :3 * J] = Jrot.reshape(B, M, 3, 3 * J)
    out[..., 3 * J:] = np.eye(3)
    return out


# --------------------------------------------------------------------------- the batched solver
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


class _Problem:
    """A batch of B frames of one rig: data, optional temporal anchors, priors."""

    def __init__(self, kin: _Kin, obs: np.ndarray, cfg: FitConfig, prev=None, nxt=None,
                 prior_scale: float = 1.0, robust: bool = True):
        self.kin = kin
        self.seen = np.isfinite(obs).all(-1)
        self.obs = np.where(self.seen[..., None], obs, 0.0)
        self.cfg = cfg
        self.anchors = [a for a in (prev, nxt) if a is not None]  # each (R (B,J,3,3), t (B,3), weight (B,))
        self.wp = cfg.pose_prior * prior_scale
        self.scale = cfg.robust_scale if robust else None

    def cost(self, R, t):
        Rg, o = _chain(self.kin, R, t)
        x, xk, _ = _points(self.kin, R, Rg, o)
        sq = np.where(self.seen, ((x - self.obs) ** 2).sum(-1), 0.0)
        rho, w = _gm(sq, self.scale)
        c = rho.sum(-1)
        phi = log_so3(R[:, 1:]) - self.kin.pose_mean[1:]
        c = c + self.wp ** 2 * np.einsum("bjx,jxy,bjy->b", phi, self.kin.prior_P, phi)
        for Ra, ta, wa in self.anchors:
            dphi = log_so3(np.swapaxes(Ra, -1, -2) @ R)
            c = c + wa * (self.cfg.velocity ** 2 * (dphi ** 2).sum((-1, -2))
                          + self.cfg.velocity_trans ** 2 * ((t - ta) ** 2).sum(-1))
        return c, (Rg, o, x, xk, w, phi)

    def step(self, R, t, cache, lam):
        """Solve the damped normal equations; returns delta (B, n)."""
        H, g = self.normal(R, t, cache)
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
        A = _jacobian(kin, R, Rg, o, xk).reshape(B, -1, n)
        wm = np.repeat(w * self.seen, 3, axis=1)                 # (B, 3M)
        r = ((x - self.obs) * self.seen[..., None]).reshape(B, -1)
        Aw = A * wm[..., None]
        H = np.swapaxes(Aw, 1, 2) @ A
        g = np.einsum("bkn,bk->bn", Aw, r)
        # pose prior on joints 1..J-1
        Jp = _right_jacobian_inv(phi + kin.pose_mean[1:]) if np.any(kin.pose_mean) else _right_jacobian_inv(phi)
        PJ = kin.prior_P @ Jp  # prior precision (J-1, 3, 3), identity unless the rig sets axes
        Hp = self.wp ** 2 * np.swapaxes(Jp, -1, -2) @ PJ
        gp = self.wp ** 2 * np.einsum("bjca,bjc->bja", PJ, phi)
        Hb = H.reshape(B, J + 1, 3, J + 1, 3)  # a view: 3x3 blocks, joints then translation
        gb = g.reshape(B, J + 1, 3)
        ar = np.arange(1, J)
        Hb[:, ar, :, ar, :] += np.moveaxis(Hp, 1, 0)
        gb[:, 1:J] += gp
        for Ra, ta, wa in self.anchors:
            dphi = log_so3(np.swapaxes(Ra, -1, -2) @ R)
            Jv = _right_jacobian_inv(dphi)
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


def _orthonormalise(R):
    """One Newton step of the polar decomposition: keeps long products of rotations orthonormal."""
    return 1.5 * R - 0.5 * R @ np.swapaxes(R, -1, -2) @ R


def _apply(R, t, delta):
    B, J = R.shape[:2]
    Rn = _orthonormalise(R @ axis_angle_to_matrix(delta[:, :3 * J].reshape(B, J, 3)))
    return Rn, t + delta[:, 3 * J:]


def solve_frames(prob: _Problem, R: np.ndarray, t: np.ndarray, iterations: int, lam0: float = 1e-3):
    """Batched LM: per-frame damping, accept a step only where it lowers that frame's cost.

    R : (B, J, 3, 3), t : (B, 3) start values -> refined R, t and final cost (B,)
    """
    R, t = R.copy(), t.copy()
    lam = np.full(R.shape[0], lam0)
    c, cache = prob.cost(R, t)
    for _ in range(iterations):
        delta = prob.step(R, t, cache, lam)
        Rn, tn = _apply(R, t, delta)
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


# --------------------------------------------------------------------------- initialisation from scratch
def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray):
    """Batched weighted rigid fit: dst ~ src @ R.T + t. src, dst (B, M, 3), w (B, M) -> R (B,3,3), t (B,3)."""
    ws = np.maximum(w.sum(1, keepdims=True), 1e-12)
    cs = (w[..., None] * src).sum(1) / ws
    cd = (w[..., None] * dst).sum(1) / ws
    Hm = np.einsum("bm,bma,bmc->bac", w, src - cs[:, None], dst - cd[:, None])
    U, _, Vt = np.linalg.svd(Hm)
    D = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    S = np.tile(np.eye(3), (len(D), 1, 1))
    S[:, 2, 2] = D
    Rb = np.swapaxes(Vt, 1, 2) @ S @ np.swapaxes(U, 1, 2)
    return Rb, cd - np.einsum("bac,bc->ba", Rb, cs)


def init_frames(rig: MarkerRig | None, obs: np.ndarray, cfg: FitConfig, kin: _Kin | None = None):
    """Fit frames with no previous solution: rigid alignment of the mean-pose model on the
    root-weighted (palm) markers, then LM from a strong pose prior relaxed to cfg's (continuation),
    plain least squares first and the robust loss last.

    rig : the rig (or None when its constants `kin` are given); obs : (B, M, 3) metres, NaN unseen
    returns R (B, J, 3, 3) local joint rotations, t (B, 3) metres
    """
    kin = _kin(rig) if kin is None else kin
    B = obs.shape[0]
    R = np.tile(axis_angle_to_matrix(kin.pose_mean), (B, 1, 1, 1))
    Rg, o = _chain(kin, R, np.zeros((B, 3)))
    x0 = _points(kin, R, Rg, o)[0]
    seen = np.isfinite(obs).all(-1)
    palm = kin.W[:, 0] > 0.5
    w = (seen & palm).astype(float)
    few = w.sum(1) < 3  # too few palm markers seen: align on everything seen (rough, LM refines)
    w[few] = seen[few]
    Rb, tb = _kabsch(x0, np.where(seen[..., None], obs, 0.0), w)
    R[:, 0] = Rb @ R[:, 0]
    t = tb + np.einsum("bac,c->ba", Rb, kin.J_rest[0]) - kin.J_rest[0]
    n = max(cfg.init_iterations, 4)
    for scale, frac, robust in ((30.0, 0.25, False), (3.0, 0.25, False), (1.0, 0.3, False), (1.0, 0.2, True)):
        prob = _Problem(kin, obs, cfg, prior_scale=scale, robust=robust)
        R, t, _ = solve_frames(prob, R, t, max(int(n * frac), 1), lam0=1e-2)
    return R, t


# --------------------------------------------------------------------------- sequences
@dataclass(frozen=True, eq=False)
class TrackResult:
    """Per-frame fit of one rig.

    R : (T, J, 3, 3) local joint rotations (NaN where invalid); t : (T, 3) metres
    valid : (T,) bool; n_seen : (T,) int
    fitting_err : (T,) float, metres, mean distance of seen markers to the fitted markers (NaN invalid)
    residual : (T, M, 3) fitted minus observed marker positions (NaN where unseen or invalid)
    """

    R: np.ndarray
    t: np.ndarray
    valid: np.ndarray
    n_seen: np.ndarray
    fitting_err: np.ndarray
    residual: np.ndarray

    def rotvecs(self, pose_mean: np.ndarray) -> np.ndarray:
        """(T, 3 J) axis-angle minus the model's pose mean (the model's pose convention)."""
        T, J = self.R.shape[:2]
        return matrix_to_axis_angle(self.R).reshape(T, 3 * J) - pose_mean


def _finish(kin: _Kin, obs, R, t, valid, n_seen) -> TrackResult:
    T = obs.shape[0]
    R = R.copy()
    t = t.copy()
    R[~valid] = np.nan
    t[~valid] = np.nan
    res = np.full(obs.shape, np.nan)
    err = np.full(T, np.nan)
    if valid.any():
        Rg, o = _chain(kin, R[valid], t[valid])
        x = _points(kin, R[valid], Rg, o)[0]
        r = x - obs[valid]
        res[valid] = r
        d = np.linalg.norm(r, axis=-1)
        err[valid] = np.nanmean(d, axis=1)
    return TrackResult(R, t, valid, n_seen, err, res)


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
    kin = _kin(rig)
    n_seen = np.isfinite(obs).all(-1).sum(1)
    valid = n_seen >= cfg.min_markers
    R, t = _track_pass(kin, obs, valid, cfg)
    if cfg.bidirectional and valid.any():
        Rb, tb = _track_pass(kin, obs[::-1], valid[::-1], cfg)
        Rb, tb = Rb[::-1], tb[::-1]
        idx = np.flatnonzero(valid)
        judge = _Problem(kin, obs[idx], cfg)
        cf, _ = judge.cost(R[idx], t[idx])
        cb, _ = judge.cost(Rb[idx], tb[idx])
        back = idx[cb < cf]
        R[back], t[back] = Rb[back], tb[back]
    if cfg.smooth_passes and valid.any():
        R, t = _smooth(kin, obs, cfg, R, t, valid)
    return _finish(kin, obs, R, t, valid, n_seen)


def _track_pass(kin: _Kin, obs: np.ndarray, valid: np.ndarray, cfg: FitConfig):
    """One forward pass: per-frame pose and translation, warm-started from the previous frame.

    The sequence is cut into chunks of cfg.chunk frames; all chunks advance together (one batched LM
    per step), each frame warm-started from, and tied by the velocity term to, the previous frame of
    its chunk. A chunk's first valid frame is initialised from scratch (init_frames), then chunks are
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
    # first valid frame of each (extended) chunk, initialised from scratch in one batch
    first = np.array([s + np.argmax(valid[s:e]) if valid[s:e].any() else -1 for s, e in zip(begin, ends)])
    keep = first >= 0
    starts, ends, first = starts[keep], ends[keep], first[keep]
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
                Rp = np.where(h[:, None, None, None], _orthonormalise(Rp @ (np.swapaxes(R_old[idx], -1, -2) @ Rp)), Rp)
                tp = np.where(h[:, None], 2 * tp - t_old[idx], tp)
            wv = 1.0 / gap[idx] ** 2  # a longer gap ties the frame less to the last solution
            Rn, tn = _solve_rescued(kin, obs[f[idx]], cfg, Rp, tp, wv)
            R_old[idx], t_old[idx] = R_cur[idx], t_cur[idx]
            has_old[idx] = gap[idx] == 1.0
            R_cur[idx], t_cur[idx] = Rn, tn
            mine = f[idx] >= starts[idx]
            R_all[f[idx][mine]], t_all[f[idx][mine]] = Rn[mine], tn[mine]
            gap[idx] = 1.0
    own_first = np.maximum(first, starts)
    for _ in range(3):  # a chunk whose scratch start fell in a wrong minimum is re-tracked from its neighbour
        if not _repair(kin, obs, cfg, R_all, t_all, valid, own_first, ends):
            break
    return R_all, t_all


def _solve_rescued(kin, obs, cfg, R, t, wv):
    """Warm-started robust LM; frames left with a rejected marker (residual > cfg.rescue robust scales) are
    solved again from a plain least-squares pass, and that answer is kept where its robust cost is
    lower. A marker that reappears far from a drifted finger is then taken back, while a mislabelled
    one (whose plain fit costs more) stays rejected."""
    prob = _Problem(kin, obs, cfg, prev=(R, t, wv))
    Rn, tn, cn = solve_frames(prob, R, t, cfg.iterations)
    if cfg.robust_scale is None:
        return Rn, tn
    x = marker_positions_kin(kin, Rn, tn)
    d2 = np.where(prob.seen, ((x - prob.obs) ** 2).sum(-1), 0.0)
    bad = np.flatnonzero((d2 > (cfg.rescue * cfg.robust_scale) ** 2).any(-1))
    if len(bad):
        sub = _Problem(kin, obs[bad], cfg, prev=(R[bad], t[bad], wv[bad]))
        plain = _Problem(kin, obs[bad], cfg, prev=(R[bad], t[bad], wv[bad]), robust=False)
        Ra, ta, _ = solve_frames(plain, R[bad], t[bad], cfg.iterations)
        Ra, ta, ca = solve_frames(sub, Ra, ta, cfg.iterations)
        win = ca < cn[bad]
        Rn[bad[win]], tn[bad[win]] = Ra[win], ta[win]
    return Rn, tn


def marker_positions_kin(kin: _Kin, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    Rg, o = _chain(kin, R, t)
    return _points(kin, R, Rg, o)[0]


def _repair(kin, obs, cfg, R_all, t_all, valid, first, ends, self_accept=0.7) -> bool:
    """Re-track every chunk from the last solution before it (in place), all chunks in one batch,
    keeping a re-tracked frame where it has the lower cost; a chunk stops once both agree.
    returns whether any frame changed."""
    k = np.flatnonzero((first > 0) & valid[np.maximum(first - 1, 0)])
    if not len(k):
        return False
    f = first[k]
    R_cur, t_cur = R_all[f - 1].copy(), t_all[f - 1].copy()
    live = np.ones(len(k), bool)
    changed = False
    while live.any():
        idx = np.flatnonzero(live & (f < ends[k]))
        if not len(idx):
            break
        fi = f[idx]
        ok = valid[fi]
        use = idx[ok]
        if len(use):
            fu = f[use]
            prob = _Problem(kin, obs[fu], cfg, prev=(R_cur[use], t_cur[use], np.ones(len(use))))
            Rn, tn, _ = solve_frames(prob, R_cur[use], t_cur[use], cfg.iterations)
            # compare the two solutions on data and pose prior alone: clearly better or keep the old
            judge = _Problem(kin, obs[fu], cfg)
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
        live &= f < ends[k]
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
        prob = _Problem(kin, obs[idx], cfg, prev=(R[prev_i], t[prev_i], wp), nxt=(R[next_i], t[next_i], wn))
        Rn, tn, _ = solve_frames(prob, R[idx], t[idx], 2)
        R, t = R.copy(), t.copy()
        R[idx], t[idx] = Rn, tn
    return R, t


# --------------------------------------------------------------------------- stage I: shape and offsets
@dataclass(frozen=True)
class ShapeConfig:
    """Stage I settings.

    n_frames      : well-seen frames, spread over the captures, fitted jointly
    shape_prior   : metres per unit shape coefficient (Tikhonov towards the mean shape)
    offset_normal : metres per metre of offset change along the rest normal (distance from skin is known)
    offset_tangent: metres per metre of offset change in the tangent plane (placement is not)
    iterations    : LM iterations of the joint problem
    """

    n_frames: int = 12
    shape_prior: float = 1e-4
    offset_normal: float = 1.0
    offset_tangent: float = 1.0
    iterations: int = 40
    tolerance: float = 1e-9


def select_frames(obs: np.ndarray, n: int, min_markers: int) -> np.ndarray:
    """Indices of n well-seen frames spread over the sequence: the valid frames are cut into n runs of
    equal count and the frame seeing most markers (the earliest on ties) is taken from each.

    obs : (T, M, 3) NaN unseen -> (<= n,) int, sorted
    """
    seen = np.isfinite(obs).all(-1).sum(1)
    ok = np.flatnonzero(seen >= min_markers)
    if len(ok) == 0:
        return ok
    groups = np.array_split(ok, min(n, len(ok)))
    return np.array([g[np.argmax(seen[g])] for g in groups], dtype=np.intp)


def _shape_jacobian(kin: _Kin, Rg: np.ndarray) -> np.ndarray:
    """d x / d beta (B, M, 3, S) at fixed rotations: the skinned point is affine in the rest geometry."""
    B, J = Rg.shape[:2]
    do = np.empty((B, J, 3, kin.J_shapedirs.shape[2]))
    do[:, 0] = kin.J_shapedirs[0]
    for j in range(1, J):
        p = kin.parents[j]
        do[:, j] = do[:, p] + Rg[:, p] @ (kin.J_shapedirs[j] - kin.J_shapedirs[p])
    per = np.einsum("bkac,mcs->bkmas", Rg, kin.shapedirs) - np.einsum("bkac,kcs->bkas", Rg, kin.J_shapedirs)[:, :, None]
    return np.einsum("mk,bkmas->bmas", kin.W, per + do[:, :, None])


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
        kin = _kin(rig, beta, off)
        prob = _Problem(kin, obs, cfg)
        c, cache = prob.cost(R, t)
        dd = off - rig.offset0
        prior = shape_cfg.shape_prior ** 2 * beta @ beta + np.einsum("ma,mab,mb->", dd, PtP, dd)
        return c.sum() + prior, kin, prob, cache

    c, kin, prob, cache = total(beta, off, R, t)
    lam = 1e-3
    it = 0
    for it in range(1, shape_cfg.iterations + 1):
        Rg, o, x, xk, w, phi = cache
        A = _jacobian(kin, R, Rg, o, xk).reshape(F, 3 * M, n)
        Gs = _shape_jacobian(kin, Rg).reshape(F, 3 * M, S)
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
            Rn, tn = _apply(R, t, dp)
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
    res = _finish(_kin(fitted), obs, R, t, np.ones(F, bool), np.isfinite(obs).all(-1).sum(1))
    d = np.linalg.norm(res.residual, axis=-1)
    rms = float(np.sqrt(np.nanmean(d ** 2)))
    return fitted, {"R": R, "t": t, "rms": rms, "iterations": it}
