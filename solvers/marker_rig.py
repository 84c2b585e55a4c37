"""Markers attached to an LBS model (hands, bodies): markers as extra skinned vertices.

A marker is its rest vertex plus a latent offset (3-vector in the rest frame, MoSh++'s formulation),
skinned with that vertex's weights and pose correctives, so it moves exactly like an extra vertex.
The offset prior pulls towards the layout's distance along the rest normal; the optional pose-prior
precisions (twist_prior) penalise a bone's twist more than its bending.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.errors import ModelError

from .kinematics import Kinematics, positions, vertex_kinematics
from .lbs import LBSModel, vertex_normals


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
    compiled: the solver's compiled path for rigs without pose correctives (Kinematics.compiled); the
              hands' and the bodies' rigs set it
    """

    model: LBSModel
    labels: tuple
    vertex: np.ndarray
    offset0: np.ndarray
    offsets: np.ndarray
    shape: np.ndarray
    normal: np.ndarray
    prior_P: np.ndarray | None = None
    compiled: bool = False

    @property
    def n_markers(self) -> int:
        return len(self.labels)

    def with_fit(self, shape: np.ndarray, offsets: np.ndarray) -> "MarkerRig":
        return MarkerRig(self.model, self.labels, self.vertex, self.offset0,
                         np.asarray(offsets, float).reshape(-1, 3).copy(), np.asarray(shape, float).copy(), self.normal,
                         self.prior_P, self.compiled)

    def with_prior(self, prior_P: np.ndarray | None) -> "MarkerRig":
        return MarkerRig(self.model, self.labels, self.vertex, self.offset0, self.offsets, self.shape, self.normal,
                         None if prior_P is None else np.asarray(prior_P, float), self.compiled)

    def offsets_by_label(self) -> dict:
        """{label: (3,) rest-frame offset, metres}"""
        return {lab: self.offsets[i].copy() for i, lab in enumerate(self.labels)}

    def kinematics(self, shape: np.ndarray | None = None, offsets: np.ndarray | None = None) -> Kinematics:
        """The batched forward pass's constants for these markers, at the rig's shape (S,) and offsets
        (M, 3) metres unless others are given."""
        return vertex_kinematics(self.model, self.vertex, self.shape if shape is None else shape,
                                 self.offsets if offsets is None else offsets, self.prior_P, self.compiled)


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


def marker_positions(rig: MarkerRig, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World marker positions (B, M, 3), metres, for local joint rotations R (B, J, 3, 3), translation t (B, 3)."""
    return positions(rig.kinematics(), R, t)
