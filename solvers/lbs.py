"""Linear blend skinning for any kinematic tree (MANO, SMPL-X, the open hand): model arrays and forward pass.

Pure functions of the model arrays, the chain walked once by parent index, skinning as one batched
product (after smplx's lbs.py, in numpy, batched over frames).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.errors import ModelError

from .rotations import axis_angle_to_matrix


@dataclass(frozen=True, eq=False)
class LBSModel:
    """A skinned mesh model.

    v_template  : (V, 3) float, metres, rest vertices
    shapedirs   : (V, 3, S) float, metres per unit shape coefficient
    posedirs    : (V, 3, P) float, P = 9 (J - 1): pose correctives driven by (R_j - I) of joints 1..J-1
    J_regressor : (J, V) float, rows sum to 1
    weights     : (V, J) float, skinning weights, rows sum to 1
    parents     : (J,) int, parents[0] == -1 and parents[j] < j
    faces       : (F, 3) int
    tip_vertices: (K,) int, vertices appended as extra joints (hands: thumb, index, middle, ring, pinky)
    pose_mean   : (3 J,) float, radians, added to every pose (MANO's hands_mean when flat_hand_mean=False)
    name, side  : e.g. "open", "right"; side is None for a body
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

    def __post_init__(self):
        V = np.shape(self.v_template)[0]
        J = np.shape(self.J_regressor)[0]
        checks = {
            "v_template": (np.shape(self.v_template), (V, 3)),
            "shapedirs": (np.shape(self.shapedirs)[:2], (V, 3)),
            "posedirs": (np.shape(self.posedirs), (V, 3, 9 * (J - 1))),
            "J_regressor": (np.shape(self.J_regressor), (J, V)),
            "weights": (np.shape(self.weights), (V, J)),
            "parents": (np.shape(self.parents), (J,)),
            "pose_mean": (np.shape(self.pose_mean), (3 * J,)),
        }
        for key, (got, want) in checks.items():
            if tuple(got) != tuple(want):
                raise ModelError(f"model {self.name}: {key} has shape {tuple(got)}, expected {want}")
        parents = np.asarray(self.parents)
        if parents[0] != -1 or np.any(parents[1:] >= np.arange(1, J)) or np.any(parents[1:] < 0):
            raise ModelError(f"model {self.name}: parents must start with -1 and list each parent before its child")

    @property
    def n_joints(self) -> int:
        return self.J_regressor.shape[0]

    @property
    def n_shape(self) -> int:
        return self.shapedirs.shape[2]

    @property
    def n_vertices(self) -> int:
        return self.v_template.shape[0]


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
            trans: np.ndarray | None = None) -> LBSOutput:
    """Pose the model.

    pose  : (T, 3 J) or (3 J,) float, axis-angle radians (global orientation first); pose_mean is added
    shape : (S,) or (T, S) float, or None for the mean shape
    trans : (T, 3) or (3,) float, metres, or None
    """
    pose = np.asarray(pose, dtype=np.float64)
    single = pose.ndim == 1
    pose = np.atleast_2d(pose)
    T, J = pose.shape[0], model.n_joints
    if pose.shape[1] != 3 * J:
        raise ModelError(f"model {model.name}: pose has {pose.shape[1]} numbers, expected {3 * J} (axis-angle per joint)")
    R = axis_angle_to_matrix((pose + model.pose_mean).reshape(T, J, 3))  # (T, J, 3, 3)
    v_shaped, rest_joints = shaped_rest(model, shape)
    pose_feature = (R[:, 1:] - np.eye(3)).reshape(T, -1)
    v_posed = v_shaped + np.einsum("vcp,tp->tvc", model.posedirs, pose_feature)

    # walk the chain once: G_j = G_parent(j) @ [R_j | J_j - J_parent(j)]
    rest_joints = np.broadcast_to(rest_joints, (T, J, 3))
    G = np.zeros((T, J, 4, 4))
    G[..., 3, 3] = 1.0
    G[:, 0, :3, :3] = R[:, 0]
    G[:, 0, :3, 3] = rest_joints[:, 0]
    for j in range(1, J):
        p = model.parents[j]
        local_t = rest_joints[:, j] - rest_joints[:, p]
        G[:, j, :3, :3] = G[:, p, :3, :3] @ R[:, j]
        G[:, j, :3, 3] = np.einsum("tab,tb->ta", G[:, p, :3, :3], local_t) + G[:, p, :3, 3]

    # skinning transforms move rest-pose points: A_j = G_j with translation G_t - G_R J_rest
    A_R = G[:, :, :3, :3]
    A_t = G[:, :, :3, 3] - np.einsum("tjab,tjb->tja", A_R, rest_joints)
    W_R = np.einsum("vj,tjab->tvab", model.weights, A_R)
    W_t = np.einsum("vj,tja->tva", model.weights, A_t)
    verts = np.einsum("tvab,tvb->tva", W_R, v_posed) + W_t
    joints = np.concatenate([G[:, :, :3, 3], verts[:, model.tip_vertices]], axis=1)
    if trans is not None:
        offset = np.broadcast_to(np.asarray(trans, dtype=np.float64).reshape(-1, 3), (T, 3))[:, None]
        verts = verts + offset
        joints = joints + offset
        G = G.copy()
        G[:, :, :3, 3] += offset
    if single:
        return LBSOutput(verts[0], joints[0], G[0])
    return LBSOutput(verts, joints, G)
