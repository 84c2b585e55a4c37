"""Linear blend skinning for any kinematic tree (MANO, SMPL-X, the open hand): model arrays and forward pass.

Pure functions of the model arrays, the chain walked once by parent index, skinning as one batched
product (after smplx's lbs.py, in numpy, batched over frames).

The chain walk, point skinning and their derivatives live in articap.solvers.kinematics (one copy,
the marker fitter's). `forward_with_jacobian` (chosen vertices) and `forward_points` (extra rest points
such as markers, skinned with given weights) are its axis-angle face: positions with their exact
derivatives with respect to the axis-angle pose numbers (pose_mean included), the translation and (on
request) the shape coefficients, d x / d theta_j = (d x / d delta_j) J_r(theta_j) from the local-increment
Jacobian and the right Jacobian of SO(3).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.errors import ModelError
from articap.geometry.rotations import axis_angle_to_matrix, so3_right_jacobian

from . import kinematics
from .kinematics import chain


@dataclass(frozen=True, eq=False)
class LBSModel:
    """A skinned mesh model.

    v_template  : (V, 3) float, metres, rest vertices
    shapedirs   : (V, 3, S) float, metres per unit shape coefficient
    posedirs    : (V, 3, P) float, P = 9 (J - 1): pose correctives driven by (R_j - I) of joints 1..J-1;
                  or P = 0: the model has none (the open body: a full zero array would be hundreds of MB)
    J_regressor : (J, V) float, rows sum to 1
    weights     : (V, J) float, skinning weights, rows sum to 1
    parents     : (J,) int, parents[0] == -1 and parents[j] < j
    faces       : (F, 3) int
    tip_vertices: (K,) int, vertices appended as extra joints (hands: thumb, index, middle, ring, pinky)
    pose_mean   : (3 J,) float, radians, added to every pose (MANO's hands_mean when flat_hand_mean=False)
    name, side  : e.g. "open", "right"; side is None for a body
    joint_names : (J,) str or () when the model does not name its joints
    """

    v_template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    parents: np.ndarray
    faces: np.ndarray
    tip_vertices: np.ndarray
    pose_mean: np.ndarray
    name: str = "model"
    side: str | None = None
    joint_names: tuple = ()

    def __post_init__(self):
        V = np.shape(self.v_template)[0]
        J = np.shape(self.J_regressor)[0]
        checks = {
            "v_template": (np.shape(self.v_template), (V, 3)),
            "shapedirs": (np.shape(self.shapedirs)[:2], (V, 3)),
            "posedirs": (np.shape(self.posedirs), (V, 3, 9 * (J - 1) if (np.shape(self.posedirs) or (0,))[-1] else 0)),
            "J_regressor": (np.shape(self.J_regressor), (J, V)),
            "weights": (np.shape(self.weights), (V, J)),
            "parents": (np.shape(self.parents), (J,)),
            "pose_mean": (np.shape(self.pose_mean), (3 * J,)),
        }
        for key, (got, want) in checks.items():
            if tuple(got) != tuple(want):
                raise ModelError(f"model {self.name}: {key} has shape {tuple(got)}, expected {want}")
        if self.joint_names and len(self.joint_names) != J:
            raise ModelError(f"model {self.name}: {len(self.joint_names)} joint names for {J} joints")
        parents = np.asarray(self.parents)
        if parents[0] != -1 or np.any(parents[1:] >= np.arange(1, J)) or np.any(parents[1:] < 0):
            raise ModelError(f"model {self.name}: parents must start with -1 and list each parent before its child")
        for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "pose_mean"):
            if not np.isfinite(getattr(self, key)).all():  # a damaged file: NaN would spread into every fit
                raise ModelError(f"model {self.name}: {key} holds NaN or infinite values")
        for key in ("faces", "tip_vertices"):
            ids = np.asarray(getattr(self, key))
            if ids.size and (ids.min() < 0 or ids.max() >= V):
                raise ModelError(f"model {self.name}: {key} refers to vertex {int(ids.max() if ids.max() >= V else ids.min())}, "
                                 f"the model has {V} vertices")

    @property
    def n_joints(self) -> int:
        return self.J_regressor.shape[0]

    @property
    def n_shape(self) -> int:
        return self.shapedirs.shape[2]

    @property
    def n_vertices(self) -> int:
        return self.v_template.shape[0]

    @property
    def has_posedirs(self) -> bool:
        """False when the model carries no pose correctives (posedirs with P = 0)."""
        return self.posedirs.shape[-1] > 0


@dataclass(frozen=True, eq=False)
class LBSOutput:
    """vertices : (T, V, 3) metres; joints : (T, J + K, 3) metres (tips appended);
    transforms : (T, J, 4, 4) world transforms of the joints (rotation and posed joint position)."""

    vertices: np.ndarray
    joints: np.ndarray
    transforms: np.ndarray


def shaped_rest(model: LBSModel, shape: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Rest vertices and joints for shape coefficients.

    shape : (S,) or (T, S) float (fewer than S coefficients are zero-padded), or None
    returns v_shaped (T or 1, V, 3), joints (T or 1, J, 3)
    """
    S = model.n_shape
    beta = np.zeros((1, S)) if shape is None else np.atleast_2d(np.asarray(shape, dtype=np.float64))
    if beta.shape[1] > S:
        raise ModelError(f"model {model.name}: {beta.shape[1]} shape coefficients given, the model has {S}")
    beta = np.pad(beta, ((0, 0), (0, S - beta.shape[1])))
    v_shaped = model.v_template + np.einsum("vcs,ts->tvc", model.shapedirs, beta)
    joints = np.einsum("jv,tvc->tjc", model.J_regressor, v_shaped)
    return v_shaped, joints


def forward(model: LBSModel, pose: np.ndarray, shape: np.ndarray | None = None,
            trans: np.ndarray | None = None, *, vertex_ids=None) -> LBSOutput:
    """Pose the model.

    pose  : (T, 3 J) or (3 J,) float, axis-angle radians (global orientation first); pose_mean is added
    shape : (S,) or (T, S) float, or None for the mean shape
    trans : (T, 3) or (3,) float, metres, or None
    vertex_ids : None for the whole mesh, else the vertices to pose (the output's vertices are those, in
                 that order; [] poses none): the joints of a long sequence without its meshes
    """
    pose = np.asarray(pose, dtype=np.float64)
    single = pose.ndim == 1
    pose = np.atleast_2d(pose)
    T, J = pose.shape[0], model.n_joints
    if pose.shape[1] != 3 * J:
        raise ModelError(f"model {model.name}: pose has {pose.shape[1]} numbers, expected {3 * J} (axis-angle per joint)")
    R = axis_angle_to_matrix((pose + model.pose_mean).reshape(T, J, 3))  # (T, J, 3, 3)
    v_shaped, rest_joints = shaped_rest(model, shape)
    # the asked vertices, then the fingertips that joints 16-20 are
    ids = np.arange(model.n_vertices) if vertex_ids is None else np.asarray(vertex_ids, dtype=np.int64).reshape(-1)
    n = len(ids)
    ids = np.concatenate([ids, model.tip_vertices])
    if model.has_posedirs:
        pose_feature = (R[:, 1:] - np.eye(3)).reshape(T, -1)
        # matmuls, not einsums: several times faster on a long sequence's (T, V, ...) arrays
        posedirs = model.posedirs[ids]
        v_posed = v_shaped[:, ids] + (pose_feature @ posedirs.reshape(-1, posedirs.shape[-1]).T).reshape(T, -1, 3)
    else:
        v_posed = np.broadcast_to(v_shaped[:, ids], (T, len(ids), 3))

    # walk the chain once: G_j = G_parent(j) @ [R_j | J_j - J_parent(j)]
    rest_joints = np.broadcast_to(rest_joints, (T, J, 3))
    G_R, G_t = chain(model.parents, rest_joints, R)
    G = np.zeros((T, J, 4, 4))
    G[..., 3, 3] = 1.0
    G[:, :, :3, :3] = G_R
    G[:, :, :3, 3] = G_t

    # skinning transforms move rest-pose points: A_j = G_j with translation G_t - G_R J_rest
    A_R = G_R
    A_t = G_t - np.einsum("tjab,tjb->tja", A_R, rest_joints)
    w = model.weights[ids]
    W_R = (w @ A_R.reshape(T, J, 9)).reshape(T, -1, 3, 3)
    posed = (W_R @ v_posed[..., None])[..., 0] + w @ A_t
    verts, joints = posed[:, :n], np.concatenate([G_t, posed[:, n:]], axis=1)
    if trans is not None:
        offset = np.broadcast_to(np.asarray(trans, dtype=np.float64).reshape(-1, 3), (T, 3))[:, None]
        verts = verts + offset
        joints = joints + offset
        G[:, :, :3, 3] += offset
    if single:
        return LBSOutput(verts[0], joints[0], G[0])
    return LBSOutput(verts, joints, G)


def _one_shape(model: LBSModel, shape) -> np.ndarray:
    """(S,) coefficients from (S,), (1, S) or (T, S) equal rows (fewer than S zero-padded), or None."""
    S = model.n_shape
    beta = np.zeros((1, S)) if shape is None else np.atleast_2d(np.asarray(shape, dtype=np.float64))
    if beta.shape[1] > S:
        raise ModelError(f"model {model.name}: {beta.shape[1]} shape coefficients given, the model has {S}")
    if np.any(beta != beta[:1]):
        raise ModelError(f"model {model.name}: one shape for all frames when differentiating points")
    return np.pad(beta[0], (0, S - beta.shape[1]))


def _skin(model: LBSModel, pose, shape, trans, points, weights, shapedirs, posedirs, jacobian: bool,
          shape_jacobian: bool):
    """Skin N rest points through the one kinematics (articap.solvers.kinematics); see forward_points.

    points (N, 3) metres at shape 0, weights (N, J), shapedirs (N, 3, S), posedirs (N, 3, P) or None.
    The axis-angle pose derivative is the local-increment Jacobian times the right Jacobian of SO(3):
    R_j(theta + d) = R_j exp([J_r(theta_j) d]x) to first order.
    """
    pose = np.atleast_2d(np.asarray(pose, dtype=np.float64))
    T, J = pose.shape[0], model.n_joints
    if pose.shape[1] != 3 * J:
        raise ModelError(f"model {model.name}: pose has {pose.shape[1]} numbers, expected {3 * J} (axis-angle per joint)")
    theta = (pose + model.pose_mean).reshape(T, J, 3)
    R = axis_angle_to_matrix(theta)
    kin = kinematics.make_kinematics(model, points, weights, shapedirs, posedirs, _one_shape(model, shape))
    Rg, o = chain(kin.parents, kin.J_rest, R)
    x, xk, _ = kinematics.skin_points(kin, R, Rg, o)
    if trans is not None:
        x = x + np.broadcast_to(np.asarray(trans, dtype=np.float64).reshape(-1, 3), (T, 3))[:, None]
    out = [x]
    if jacobian:
        out.append(kinematics.jacobian(kin, R, Rg, o, xk, tangent=so3_right_jacobian(theta)))
    if shape_jacobian:
        out.append(kinematics.shape_jacobian(kin, Rg))
    return tuple(out)


def forward_points(model: LBSModel, pose: np.ndarray, shape: np.ndarray | None, trans: np.ndarray | None,
                   rest_points: np.ndarray, point_weights: np.ndarray, *, point_shapedirs: np.ndarray | None = None,
                   jacobian: bool = False, shape_jacobian: bool = False):
    """Skin arbitrary rest points (e.g. markers: a rest vertex plus an offset along its normal).

    pose          : (T, 3 J) or (3 J,) float, axis-angle radians (pose_mean added as in `forward`)
    shape         : (S,) float or None (or (T, S) with equal rows: one shape for every frame); moves the
                    joints (and the points via point_shapedirs)
    trans         : (T, 3) or (3,) float, metres, or None
    rest_points   : (N, 3) float, metres, in the rest frame at shape 0 (no pose correctives applied)
    point_weights : (N, J) float, skinning weights of each point (rows should sum to 1)
    point_shapedirs : (N, 3, S) float or None, how each rest point moves per shape coefficient
    returns points (T, N, 3); with jacobian=True also d points / d [pose, trans] (T, N, 3, 3 J + 3);
    with shape_jacobian=True also d points / d shape (T, N, 3, S), in that order.

    The pose derivative is exact and taken with respect to the axis-angle numbers themselves (pose_mean
    included in theta), not a tangent-space increment.
    """
    rest_points = np.asarray(rest_points, dtype=np.float64)
    point_weights = np.asarray(point_weights, dtype=np.float64)
    N = rest_points.shape[0] if rest_points.ndim == 2 else -1
    if rest_points.ndim != 2 or rest_points.shape[1] != 3:
        raise ModelError(f"model {model.name}: rest_points has shape {rest_points.shape}, expected (N, 3)")
    if point_weights.shape != (N, model.n_joints):
        raise ModelError(f"model {model.name}: point_weights has shape {point_weights.shape}, expected {(N, model.n_joints)}")
    if point_shapedirs is not None:
        point_shapedirs = np.asarray(point_shapedirs, dtype=np.float64)
        if point_shapedirs.shape != (N, 3, model.n_shape):
            raise ModelError(f"model {model.name}: point_shapedirs has shape {point_shapedirs.shape}, "
                             f"expected {(N, 3, model.n_shape)}")
    single = np.ndim(pose) == 1
    if point_shapedirs is None:
        point_shapedirs = np.zeros((N, 3, model.n_shape))
    out = _skin(model, pose, shape, trans, rest_points, point_weights, point_shapedirs, None,
                jacobian, shape_jacobian)
    if single:
        out = tuple(o[0] for o in out)
    return out[0] if len(out) == 1 else out


def forward_with_jacobian(model: LBSModel, pose: np.ndarray, shape: np.ndarray | None, trans: np.ndarray | None,
                          vertex_ids: np.ndarray, *, shape_jacobian: bool = False):
    """Posed positions of some vertices and their exact derivatives (pose correctives included).

    pose : (T, 3 J) or (3 J,) ; shape : (S,) or None (one shape, see forward_points) ; trans : (T, 3) or (3,) or None
    vertex_ids : (N,) int
    returns points (T, N, 3) metres, d points / d [pose (3 J), trans (3)] (T, N, 3, 3 J + 3) and, with
    shape_jacobian=True, d points / d shape (T, N, 3, S). Same numbers as forward(...).vertices[:, ids].
    """
    ids = np.asarray(vertex_ids, dtype=np.int64).reshape(-1)
    if ids.size and (ids.min() < 0 or ids.max() >= model.n_vertices):
        raise ModelError(f"model {model.name}: vertex ids must lie in [0, {model.n_vertices}), got {ids.min()}..{ids.max()}")
    single = np.ndim(pose) == 1
    out = _skin(model, pose, shape, trans, model.v_template[ids], model.weights[ids], model.shapedirs[ids],
                model.posedirs[ids], True, shape_jacobian)
    if single:
        out = tuple(o[0] for o in out)
    return out


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals.

    vertices : (V, 3) or (T, V, 3) float ; faces : (F, 3) int, counter-clockwise seen from outside
    returns unit normals, the same shape as vertices
    """
    from scipy.sparse import csr_matrix

    v = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    V, F = v.shape[-2], faces.shape[0]
    tri = v[..., faces, :]  # (..., F, 3, 3)
    fn = np.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])  # (..., F, 3)
    incidence = csr_matrix((np.ones(3 * F), (faces.ravel(), np.repeat(np.arange(F), 3))), shape=(V, F))
    flat = np.moveaxis(fn, -2, 0).reshape(F, -1)
    n = np.moveaxis((incidence @ flat).reshape((V,) + fn.shape[:-2] + (3,)), 0, -2)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-20)
