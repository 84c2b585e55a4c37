"""A small procedural body (an LBSModel) and a marker layout on it: what the body fit and the simulated
body captures run on until the open body (articap.solvers.open_body) is in the package.

19 joints, z up, the subject facing -y, +x to its left, in a T-pose: pelvis; spine, chest, neck, head;
per side a clavicle, shoulder, elbow and wrist (a hand segment beyond it) and a hip, knee and ankle (a
foot beyond it). Every bone is a tube of vertex rings (rigid mid-bone, blended with the parent near its
joint), two vertices at each joint that the regressor averages, ten linear shape directions (height,
limb lengths, girth and seeded random fields) and small seeded pose correctives. No faces: marker normals
point away from the bone (articap.solvers.marker_rig.rest_normals). Deterministic: no generator is taken.
"""
from __future__ import annotations

from dataclasses import fields, replace

import numpy as np

from articap.solvers.lbs import LBSModel

#: name, parent, rest position (metres), tube radius (metres)
JOINTS = (
    ("pelvis", -1, (0.0, 0.0, 1.00), 0.13),
    ("spine", 0, (0.0, 0.0, 1.12), 0.12),
    ("chest", 1, (0.0, 0.0, 1.28), 0.13),
    ("neck", 2, (0.0, 0.0, 1.47), 0.05),
    ("head", 3, (0.0, 0.0, 1.57), 0.09),
    ("left_clavicle", 2, (0.04, 0.0, 1.42), 0.05),
    ("left_shoulder", 5, (0.18, 0.0, 1.42), 0.05),
    ("left_elbow", 6, (0.46, 0.0, 1.42), 0.04),
    ("left_wrist", 7, (0.71, 0.0, 1.42), 0.03),
    ("right_clavicle", 2, (-0.04, 0.0, 1.42), 0.05),
    ("right_shoulder", 9, (-0.18, 0.0, 1.42), 0.05),
    ("right_elbow", 10, (-0.46, 0.0, 1.42), 0.04),
    ("right_wrist", 11, (-0.71, 0.0, 1.42), 0.03),
    ("left_hip", 0, (0.09, 0.0, 0.93), 0.07),
    ("left_knee", 13, (0.09, 0.0, 0.52), 0.05),
    ("left_ankle", 14, (0.09, 0.0, 0.09), 0.04),
    ("right_hip", 0, (-0.09, 0.0, 0.93), 0.07),
    ("right_knee", 16, (-0.09, 0.0, 0.52), 0.05),
    ("right_ankle", 17, (-0.09, 0.0, 0.09), 0.04),
)
#: the segment beyond a leaf joint (metres): head top, hands, feet
LEAF_EXTENT = {"head": (0.0, 0.0, 0.16), "left_wrist": (0.16, 0.0, 0.0), "right_wrist": (-0.16, 0.0, 0.0),
               "left_ankle": (0.0, -0.18, -0.05), "right_ankle": (0.0, -0.18, -0.05)}
RING_AT = (0.15, 0.5, 0.85)   # fractions along a bone
RING_N = 8                    # vertices per ring
LEG_JOINTS = ("left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle")


def _frame(b: np.ndarray):
    """Two unit vectors perpendicular to the bone b, the first horizontal where it can be."""
    u = np.cross(b, [0.0, 0.0, 1.0])
    if np.linalg.norm(u) < 1e-9:
        u = np.cross(b, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    return u, np.cross(b / np.linalg.norm(b), u)


def stand_in_body(*, n_shape: int = 10, posedirs: float = 1e-3) -> LBSModel:
    """The procedural body (module docstring) as an LBSModel named "standin", side None."""
    names = [j[0] for j in JOINTS]
    parents = np.array([j[1] for j in JOINTS])
    joints = np.array([j[2] for j in JOINTS], float)
    J = len(JOINTS)
    eye = np.eye(J)
    verts, W, reg = [], [], []
    for j in range(J):   # two regressor vertices per joint
        verts += [joints[j] + [0, 0, 0.003], joints[j] - [0, 0, 0.003]]
        W += [eye[j], eye[j]]
        reg.append(len(verts) - 2)
    for j in range(J):
        kids = np.flatnonzero(parents == j)
        ends = [joints[k] for k in kids] or [joints[j] + np.array(LEAF_EXTENT[names[j]])]
        for end in ends:
            b = end - joints[j]
            u, v = _frame(b)
            for f in RING_AT:
                for a in np.linspace(0, 2 * np.pi, RING_N, endpoint=False):
                    verts.append(joints[j] + f * b + JOINTS[j][3] * (np.cos(a) * u + np.sin(a) * v))
                    w = eye[j] if f > 0.3 or parents[j] < 0 else 0.7 * eye[j] + 0.3 * eye[parents[j]]
                    W.append(w)
    V, Wt = np.array(verts), np.array(W)
    Jreg = np.zeros((J, len(V)))
    for j, r in enumerate(reg):
        Jreg[j, r:r + 2] = 0.5
    rng = np.random.default_rng(20)   # a fixed body: its random fields and correctives are part of the model
    root = joints[0]
    seg = np.argmax(Wt, axis=1)   # the joint each vertex mostly follows
    arm = np.isin(seg, [names.index(n) for n in names if "shoulder" in n or "elbow" in n or "wrist" in n])
    leg = np.isin(seg, [names.index(n) for n in LEG_JOINTS])
    radial = V - Jreg[seg] @ V   # vertex minus its joint
    sd = np.zeros((len(V), 3, n_shape))
    sd[:, :, 0] = (V - root) * 0.06                                   # overall size
    sd[:, 2, 1] = np.where(leg, (V[:, 2] - root[2]) * 0.06, 0.0)      # leg length
    sd[:, 0, 2] = np.where(arm, (V[:, 0] - np.sign(V[:, 0]) * 0.18) * 0.06, 0.0)   # arm length
    sd[:, :, 3] = radial * 0.15                                       # girth
    for s in range(4, n_shape):
        sd[:, :, s] = (V - root) @ rng.normal(scale=0.02, size=(3, 3)).T
    pd = rng.normal(scale=posedirs, size=(len(V), 3, 9 * (J - 1))) if posedirs else np.zeros((len(V), 3, 9 * (J - 1)))
    model = LBSModel(V, sd[:, :, :n_shape], pd, Jreg, Wt, parents, np.zeros((0, 3), int), np.zeros(0, int),
                     np.zeros(3 * J), "standin", None)
    if "joint_names" in {f.name for f in fields(LBSModel)}:
        return replace(model, joint_names=tuple(names))
    object.__setattr__(model, "joint_names", tuple(names))   # until LBSModel has the field
    return model


def stand_in_layout(model: LBSModel, *, legs: bool = True, offset: float = 0.0095) -> dict:
    """Three markers per segment of the stand-in body, on the mid-bone and far rings of its first bone at
    three angles (non-collinear: the segment's twist is seen): {label: {"vertex", "offset" (metres along the
    rest normal)}}. legs=False leaves the hips, knees and ankles unmarked (an upper-body layout)."""
    names = [j[0] for j in JOINTS]
    parents = np.asarray(model.parents)
    out = {}
    v = 2 * len(names)   # the ring vertices follow the regressor pairs, bone by bone in joint order
    for j, name in enumerate(names):
        if legs or name not in LEG_JOINTS:
            for k, (ring, angle) in enumerate(((1, 0), (1, 3), (2, 6))):
                out[f"{name}_{k}"] = {"vertex": int(v + ring * RING_N + angle), "offset": offset}
        v += max(int((parents == j).sum()), 1) * len(RING_AT) * RING_N
    return out
