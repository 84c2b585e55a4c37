"""The kinematic chain of an LBS model and the exact derivatives of skinned points, batched over frames.

Pure functions of arrays: the chain is walked once by parent index (`chain`, also `lbs.forward`'s), a
set of rest points (marker sites, vertices) is skinned with its own weights and pose correctives
(`skin_points`), and `jacobian` / `shape_jacobian` differentiate those points.

Rotations are perturbed multiplicatively in each joint's local frame, R_j <- R_j exp([delta_j]x), which
gives the simple exact Jacobian d x / d delta_j = -[s_j - m_j o_j]x Rg_j, where o_j, Rg_j are joint j's
world position and rotation, m_j the point's skinning weight on j's subtree and s_j the matching
weighted sum of the per-bone transformed points. Pose correctives are included exactly:
d p / d delta_{j,i} = posedirs_j : vec(R_j [e_i]x), carried to the world by the blended rotation.
Derivatives with respect to axis-angle numbers theta_j (R_j = exp(theta_j)) follow as
d x / d theta_j = d x / d delta_j J_r(theta_j), J_r the right Jacobian of SO(3).
For a fixed pose the skinned points are affine in the rest geometry, so d x / d shape is exact too.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from articap.geometry.rotations import skew


@dataclass(frozen=True, eq=False)
class Kinematics:
    """Per-rig constants for the batched forward pass of M points on a J-joint tree with S shape numbers.

    parents     : (J,) int, parents[0] == -1, parents[j] < j
    W           : (M, J) float, skinning weights of the points (a row summing to s != 1 scales its point by s:
                  articap.solvers.body_fit's weighted hand targets)
    subtree     : (J, J) float, 1 where k is in the subtree of j (j itself included)
    p_base      : (M, 3) float, metres, rest points without pose correctives (shape and offsets applied)
    J_rest      : (J, 3) float, metres, rest joints (shape applied)
    posedirs    : (M, 3, J-1, 9) float or None when the points have no pose correctives
    shapedirs   : (M, 3, S) float, metres per unit shape coefficient, of the points
    J_shapedirs : (J, 3, S) float, metres per unit shape coefficient, of the joints
    pose_mean   : (J, 3) float, radians, the model's mean pose (axis-angle)
    prior_P     : (J-1, 3, 3) float, pose-prior precision per joint (relative to the solver's weight)
    compiled    : the marker solver takes its compiled path (articap.solvers.rig_kernels) when the points have
                  no pose correctives (the bodies' rigs; the hands keep the numpy path, bit for bit)
    """

    parents: np.ndarray
    W: np.ndarray
    subtree: np.ndarray
    p_base: np.ndarray
    J_rest: np.ndarray
    posedirs: np.ndarray | None
    shapedirs: np.ndarray
    J_shapedirs: np.ndarray
    pose_mean: np.ndarray
    prior_P: np.ndarray
    compiled: bool = False

    @property
    def n_joints(self) -> int:
        return len(self.parents)

    @property
    def n_points(self) -> int:
        return self.W.shape[0]

    @cached_property
    def sparsity(self):
        """The Jacobian's non-zero blocks per point (articap.solvers.rig_kernels.Sparsity), built once."""
        from .rig_kernels import sparsity

        return sparsity(self.W, self.subtree)


def subtree_matrix(parents: np.ndarray) -> np.ndarray:
    """(J,) int parents -> (J, J) float: D[j, k] = 1 when joint k is j or one of its descendants."""
    J = len(parents)
    D = np.eye(J)
    for k in range(1, J):  # parents[k] < k: the parent's column already marks its ancestors
        D[:, k] = np.maximum(D[:, k], D[:, parents[k]])
    return D


def make_kinematics(model, points: np.ndarray, weights: np.ndarray, shapedirs: np.ndarray,
                    posedirs: np.ndarray | None = None, shape: np.ndarray | None = None,
                    offsets: np.ndarray | None = None, prior_P: np.ndarray | None = None,
                    compiled: bool = False) -> Kinematics:
    """Constants for skinning M rest points of an LBS model (see lbs.LBSModel).

    points    : (M, 3) float, metres, rest points at shape 0
    weights   : (M, J) float, their skinning weights
    shapedirs : (M, 3, S) float, how each point moves per shape coefficient
    posedirs  : (M, 3, 9 (J-1)) float or None, the points' pose correctives (all-zero ones, and a model's
                (M, 3, 0) "none", are dropped)
    shape     : (S,) float or None (mean shape)
    offsets   : (M, 3) float, metres, rest-frame offsets added after the shape (marker offsets), or None
    prior_P   : (J-1, 3, 3) float or None (isotropic), per-joint pose-prior precisions
    compiled  : see Kinematics.compiled
    """
    J = model.n_joints
    M = len(points)
    beta = np.zeros(model.n_shape) if shape is None else shape
    Jsd = np.einsum("jv,vcs->jcs", model.J_regressor, model.shapedirs)
    p_base = points + shapedirs @ beta
    if offsets is not None:
        p_base = p_base + offsets
    J_rest = model.J_regressor @ model.v_template + Jsd @ beta
    pd = None if posedirs is None or posedirs.shape[-1] == 0 else posedirs.reshape(M, 3, J - 1, 9)
    P = np.tile(np.eye(3), (J - 1, 1, 1)) if prior_P is None else prior_P
    return Kinematics(np.asarray(model.parents), weights, subtree_matrix(model.parents), p_base, J_rest,
                      pd if pd is not None and np.any(pd) else None, shapedirs, Jsd,
                      model.pose_mean.reshape(J, 3), P, bool(compiled))


def vertex_kinematics(model, vertex: np.ndarray, shape: np.ndarray | None = None,
                      offsets: np.ndarray | None = None, prior_P: np.ndarray | None = None,
                    compiled: bool = False) -> Kinematics:
    """Constants for skinning the model's vertices `vertex` (M,) int, each moved by a rest-frame offset
    (M, 3) metres (None: the vertices themselves), with their own weights, shape directions and correctives."""
    return make_kinematics(model, model.v_template[vertex], model.weights[vertex], model.shapedirs[vertex],
                           model.posedirs[vertex], shape, offsets, prior_P, compiled)


def chain(parents: np.ndarray, J_rest: np.ndarray, R: np.ndarray, t: np.ndarray | None = None):
    """Walk the tree once: world rotations and joint positions for local joint rotations.

    parents : (J,) int ; J_rest : (J, 3) or (B, J, 3) rest joints, metres
    R : (B, J, 3, 3) local rotations ; t : (B, 3) root translation, metres, or None
    returns Rg (B, J, 3, 3), o (B, J, 3): Rg_j = Rg_parent R_j, o_j = o_parent + Rg_parent (J_j - J_parent)
    """
    B, J = R.shape[:2]
    Rg = np.empty_like(R)
    o = np.empty((B, J, 3))
    Rg[:, 0] = R[:, 0]
    o[:, 0] = J_rest[..., 0, :] if t is None else J_rest[..., 0, :] + t
    for j in range(1, J):
        p = parents[j]
        Rg[:, j] = Rg[:, p] @ R[:, j]
        bone = J_rest[..., j, :] - J_rest[..., p, :]
        o[:, j] = o[:, p] + (Rg[:, p] @ bone if bone.ndim == 1 else (Rg[:, p] @ bone[..., None])[..., 0])
    return Rg, o


def skin_points(kin: Kinematics, R: np.ndarray, Rg: np.ndarray, o: np.ndarray):
    """Skinned points for local rotations R (B, J, 3, 3) and their chain Rg, o (see `chain`).

    returns world points x (B, M, 3), per-bone points xk (B, J, M, 3) (the point carried rigidly by
    bone k), rest points with pose correctives p (B, M, 3); metres
    """
    B = R.shape[0]
    p = np.broadcast_to(kin.p_base, (B,) + kin.p_base.shape)
    if kin.posedirs is not None:   # matmul, not einsum: 3-7x faster on these small batched shapes
        feat = (R[:, 1:] - np.eye(3)).reshape(B, -1)
        p = p + (feat @ kin.posedirs.reshape(-1, feat.shape[1]).T).reshape(p.shape)
    # xk[b, k, m] = Rg_k (p_m - J_k) + o_k
    xk = (p[:, None] - kin.J_rest[None, :, None]) @ np.swapaxes(Rg, -1, -2) + o[:, :, None]
    x = np.einsum("mk,bkma->bma", kin.W, xk, optimize=True)
    return x, xk, p


def positions(kin: Kinematics, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World points (B, M, 3), metres, for local joint rotations R (B, J, 3, 3), translation t (B, 3)."""
    Rg, o = chain(kin.parents, kin.J_rest, R, t)
    return skin_points(kin, R, Rg, o)[0]


def jacobian(kin: Kinematics, R: np.ndarray, Rg: np.ndarray, o: np.ndarray, xk: np.ndarray,
             tangent: np.ndarray | None = None) -> np.ndarray:
    """d x / d [delta_0..delta_{J-1}, t] as (B, M, 3, 3 J + 3): local rotation increments
    R_j <- R_j exp([delta_j]x) (radians) and the root translation (metres), at R, its chain Rg, o and
    the per-bone points xk of `skin_points`.

    tangent : (B, J, 3, 3) or None; with it the columns are those of other coordinates d_j whose
        increments are delta_j = tangent_j d_j (tangent = J_r(theta) gives d x / d theta for R_j = exp(theta_j)),
        the product taken on the 3 x 3 blocks before the per-point expansion
    """
    B, J = R.shape[:2]
    M = kin.W.shape[0]
    wx = kin.W.T[None, :, :, None] * xk                       # (B, J, M, 3)
    s = (kin.subtree @ wx.reshape(B, J, -1)).reshape(wx.shape)  # subtree sums (matmul: ~5x an einsum)
    msum = kin.subtree @ kin.W.T                              # (J, M)
    lever = s - msum[None, :, :, None] * o[:, :, None]        # (B, J, M, 3)
    Rt = Rg if tangent is None else Rg @ tangent
    # -[lever]x Rt, column d = Rt[:, d] x lever, component by component straight into the (B, M, 3, J, 3)
    # layout of the result (~1.8x np.cross plus its transpose copy; same numbers)
    Jrot = np.empty((B, M, 3, J, 3))
    ax, ay, az = (Rt[:, :, k, None, :] for k in range(3))      # (B, J, 1, 3 d)
    lx, ly, lz = (lever[..., k, None] for k in range(3))       # (B, J, M, 1)
    Jrot[:, :, 0] = (ay * lz - az * ly).transpose(0, 2, 1, 3)
    Jrot[:, :, 1] = (az * lx - ax * lz).transpose(0, 2, 1, 3)
    Jrot[:, :, 2] = (ax * ly - ay * lx).transpose(0, 2, 1, 3)
    if kin.posedirs is not None:
        # d p / d delta_{j,i} = posedirs_j : vec(R_j [e_i]x), carried to the world by the blended rotation
        E = skew(np.eye(3))                                  # (3 i, 3, 3)
        if tangent is None:
            dfeat = np.einsum("bjae,iec->bjiac", R[:, 1:], E).reshape(B, J - 1, 3, 9)
        else:  # column d: R_j sum_i [e_i]x tangent_j[i, d]
            Et = np.einsum("iec,bjid->bjdec", E, tangent[:, 1:])
            dfeat = np.einsum("bjae,bjiec->bjiac", R[:, 1:], Et).reshape(B, J - 1, 3, 9)
        # dp[b, m, c, j, i] = sum_k posedirs[m, c, j, k] dfeat[b, j, i, k], by one matmul per joint (~10x
        # faster than an einsum), then carried by the blended rotation W R_g
        P = kin.posedirs.transpose(2, 0, 1, 3).reshape(J - 1, M * 3, 9)
        D = dfeat.transpose(1, 3, 0, 2).reshape(J - 1, 9, B * 3)
        dp = (P @ D).reshape(J - 1, M, 3, B, 3).transpose(3, 1, 2, 0, 4).reshape(B, M, 3, 3 * (J - 1))
        WR = (kin.W @ Rg.reshape(B, J, 9)).reshape(B, M, 3, 3)
        Jrot[:, :, :, 1:] += (WR @ dp).reshape(B, M, 3, J - 1, 3)
    out = np.empty((B, M, 3, 3 * J + 3))
    out[..., :3 * J] = Jrot.reshape(B, M, 3, 3 * J)
    out[..., 3 * J:] = kin.W.sum(1)[:, None, None] * np.eye(3)   # 1 for a skinned point; a scaled one's weight
    return out


def shape_jacobian(kin: Kinematics, Rg: np.ndarray) -> np.ndarray:
    """d x / d beta (B, M, 3, S), metres per unit shape coefficient, at fixed world rotations Rg
    (B, J, 3, 3): the skinned point is affine in the rest geometry (points and joints)."""
    B, J = Rg.shape[:2]
    do = np.empty((B, J, 3, kin.J_shapedirs.shape[2]))
    do[:, 0] = kin.J_shapedirs[0]
    for j in range(1, J):
        p = kin.parents[j]
        do[:, j] = do[:, p] + Rg[:, p] @ (kin.J_shapedirs[j] - kin.J_shapedirs[p])
    per = np.einsum("bkac,mcs->bkmas", Rg, kin.shapedirs) - np.einsum("bkac,kcs->bkas", Rg, kin.J_shapedirs)[:, :, None]
    return np.einsum("mk,bkmas->bmas", kin.W, per + do[:, :, None])
