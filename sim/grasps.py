"""Procedural grasps: a hand laid palm-first on the broad face of a part mesh, its fingers flexed until
they touch it.

Why this shape of grasp: it needs no grasp database and works on any part whose broad face is larger
than a few fingertips (the procedural box, laptop and ARCTIC's parts), and the finger solve sets each
digit's closest approach to a chosen signed distance, so a simulated grasp has both small gaps
(under-shooting) and small penetrations (over-shooting) of a few millimetres, as fitted hands do.

Frames: the hand's rest frame is MANO's (right hand: fingers along -x, palm facing -y; the left is
mirrored, fingers along +x); a grasp maps it rigidly into the part's canonical frame (for the moving
part: the frame that turns with the articulation). Metres and radians throughout.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.errors import ArticapError
from articap.geometry.rotations import matrix_to_axis_angle

__all__ = ["FINGERS", "Grasp", "finger_pose", "signed_distance", "plan_grasp", "grasp_hand_pose"]

# MANO joint ids per digit (proximal, middle, distal) and the share of a unit flexion each joint takes:
# c = 1 is a full curl (radians about the joint's z axis, the flexion axis of the open hand and MANO)
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
_JOINTS = {"thumb": (13, 14, 15), "index": (1, 2, 3), "middle": (4, 5, 6), "ring": (10, 11, 12),
           "pinky": (7, 8, 9)}
_CURL = {"thumb": (0.6, 0.8, 1.0), "index": (1.2, 1.5, 1.0), "middle": (1.2, 1.5, 1.0),
         "ring": (1.2, 1.5, 1.0), "pinky": (1.2, 1.5, 1.0)}
OPEN_FLEX = 0.05  # slightly relaxed fingers on approach and release


@dataclass(frozen=True, eq=False)
class Grasp:
    """A hand rigidly placed on one part.

    side : "right" | "left" ; part : "base" | "moving"
    R (3, 3), t (3,) : hand rest frame -> part canonical frame (x_part = R x_hand + t)
    normal : (3,) unit outward normal of the grasped face, part frame (the approach direction)
    flex : (5,) finger flexion at the grasp (FINGERS order, 0 flat .. 1 full curl)
    distance : (5,) m, the closest signed distance each digit reaches at `flex` (negative inside)
    target : (5,) m, the signed distance asked of each digit
    touching : (5,) bool, the digit reached its target (False: the face is not under it)
    """

    side: str
    part: str
    R: np.ndarray
    t: np.ndarray
    normal: np.ndarray
    flex: np.ndarray
    distance: np.ndarray
    target: np.ndarray
    touching: np.ndarray


def finger_pose(side: str, flex) -> np.ndarray:
    """Absolute joint rotations of the 15 finger joints for flexion scalars.

    flex : (..., 5) in FINGERS order -> (..., 45) axis-angle radians (joints 1..15, MANO order).
    Flexion is a positive z rotation on the right hand and a negative one on the left (mirrored)."""
    flex = np.asarray(flex, dtype=np.float64)
    sign = 1.0 if side == "right" else -1.0
    out = np.zeros(flex.shape[:-1] + (15, 3))
    for k, name in enumerate(FINGERS):
        for j, share in zip(_JOINTS[name], _CURL[name]):
            out[..., j - 1, 2] = sign * share * flex[..., k]
    return out.reshape(flex.shape[:-1] + (45,))


def signed_distance(points: np.ndarray, mesh, reach: float = None) -> np.ndarray:
    """(N, 3) points -> (N,) metres to the mesh surface, negative inside; exact within `reach` (default
    REACH) of the surface, clamped to +-reach beyond (articap.geometry.surfaces, prepared once per mesh)."""
    from articap.geometry.surfaces import signed_distance as surface_distance

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return surface_distance(_surface(mesh), pts, None, REACH if reach is None else reach)


REACH = 0.05  # m: farther than this, a digit is simply far from the part
_SURFACES: dict = {}


def _surface(mesh):
    """The posed surface of a rigid mesh, built once per mesh object (kept beside it: ids are reused)."""
    from articap.geometry.surfaces import posed_surface
    from articap.geometry.topology import SurfaceTopology

    hit = _SURFACES.get(id(mesh))
    if hit is None or hit[0] is not mesh:
        if len(_SURFACES) >= 32:   # a long run simulating many objects keeps only the recent ones
            _SURFACES.clear()
        topo = SurfaceTopology.from_faces(np.asarray(mesh.faces), len(mesh.vertices), "part")
        hit = _SURFACES[id(mesh)] = (mesh, posed_surface(topo, np.asarray(mesh.vertices, dtype=np.float64)))
    return hit[1]


def _digit_vertices(model) -> list[np.ndarray]:
    """Vertex ids of each digit (FINGERS order): vertices whose main skinning joint is on that digit."""
    main = np.argmax(model.weights, axis=1)
    return [np.flatnonzero(np.isin(main, _JOINTS[name])) for name in FINGERS]


def _posed(model, shape, side, flex):
    """Rest-frame vertices (G, V, 3) for flexions (G, 5), global orientation identity, no translation."""
    from articap.solvers.lbs import forward

    flex = np.atleast_2d(flex)
    absolute = np.concatenate([np.zeros((len(flex), 3)), finger_pose(side, flex)], axis=1)
    return forward(model, absolute - model.pose_mean, shape).vertices


def _hand_frame(side: str) -> np.ndarray:
    """Columns: finger direction, palm-facing direction, their cross product (hand rest frame)."""
    f = np.array([-1.0, 0.0, 0.0]) if side == "right" else np.array([1.0, 0.0, 0.0])
    p = np.array([0.0, -1.0, 0.0])
    return np.column_stack([f, p, np.cross(f, p)])


def plan_grasp(model, shape, side: str, mesh, part: str, rng: np.random.Generator, *, other=None,
               clearance: float = 0.006, target=(-0.0025, 0.002), grid: int = 33) -> Grasp:
    """Place a hand palm-first on the broad face of `mesh` and flex each digit to a signed distance.

    model : LBSModel of that side (its pose_mean is honoured) ; shape : (S,) or None
    mesh : trimesh.Trimesh, the part in its canonical frame ; other : the other part's mesh or None:
        the grasped face is the broad face looking away from it (a hand under the base, on top of the lid)
    clearance : m between the open hand and the face's plane before the fingers close
    target : (lo, hi) m, each digit's closest signed distance is drawn uniformly from it (negative = into
        the part): both contact modes appear
    Placement: fingers along the part's longest extent (random sign), the hand centred on the face when
    it fits, else its fingertips 1 cm inside the far edge; small random shifts.
    """
    if side not in ("right", "left"):
        raise ArticapError(f"grasp: side must be 'right' or 'left', got {side!r}")
    obb = mesh.bounding_box_oriented.primitive
    axes = np.asarray(obb.transform)[:3, :3]
    order = np.argsort(-np.asarray(obb.extents))
    a_long, a_thin = axes[:, order[0]], axes[:, order[2]]
    centre = np.asarray(mesh.vertices).mean(axis=0)
    away = 1.0
    if other is not None:
        s = np.dot(centre - np.asarray(other.vertices).mean(axis=0), a_thin)
        away = 1.0 if s >= 0 else -1.0
    n = away * a_thin
    u = a_long * (1.0 if rng.random() < 0.5 else -1.0)
    w = np.cross(u, -n)
    R = np.column_stack([u, -n, w]) @ _hand_frame(side).T

    open_flex = np.full(5, OPEN_FLEX)
    V0 = _posed(model, shape, side, open_flex)[0] @ R.T
    mv = np.asarray(mesh.vertices)
    t = (mv @ n).max() + clearance - (V0 @ n).min()
    along_h, along_f = V0 @ u, mv @ u
    slack = np.ptp(along_f) - np.ptp(along_h)
    if slack >= 0:
        shift_u = (along_f.min() + along_f.max()) / 2 - (along_h.min() + along_h.max()) / 2 \
            + rng.uniform(-0.25, 0.25) * slack
    else:
        shift_u = along_f.max() - 0.01 - along_h.max()
    from articap.solvers.open_hand import PALM_VERTICES

    palm_w = (V0[PALM_VERTICES] @ w).mean()
    across_f = mv @ w
    shift_w = (across_f.min() + across_f.max()) / 2 - palm_w + rng.uniform(-0.005, 0.005)
    trans = t * n + shift_u * u + shift_w * w

    digits = _digit_vertices(model)
    goal = rng.uniform(*target, size=5)
    lo, hi = np.full(5, OPEN_FLEX), np.ones(5)
    flex, dist, touching = np.full(5, 0.6), np.full(5, np.nan), np.zeros(5, dtype=bool)
    for _ in range(2):  # a coarse grid, then a fine one inside the bracketing step
        c = np.linspace(lo, hi, grid)  # (G, 5)
        V = _posed(model, shape, side, c) @ R.T + trans
        d = np.stack([signed_distance(V[:, ids].reshape(-1, 3), mesh).reshape(grid, -1).min(axis=1)
                      for ids in digits], axis=1)  # (G, 5)
        for k in range(5):
            below = np.flatnonzero(d[:, k] <= goal[k])
            if below.size == 0 or below[0] == 0:
                continue
            i = below[0]
            lo[k], hi[k] = c[i - 1, k], c[i, k]
            touching[k] = True
    for k in range(5):
        if touching[k]:
            flex[k] = hi[k]  # fine-grid step: ~0.03 % of a full curl, well under 0.1 mm at the tip
    V = _posed(model, shape, side, flex)[0] @ R.T + trans
    dist = np.array([signed_distance(V[ids], mesh).min() for ids in digits])
    return Grasp(side=side, part=part, R=R, t=trans, normal=n, flex=flex, distance=dist, target=goal,
                 touching=touching)


def grasp_hand_pose(model, shape, grasp: Grasp, part_R, part_t, flex, offset) -> tuple[np.ndarray, np.ndarray]:
    """The hand attached to its part: MANO-style pose parameters for every frame.

    part_R (T, 3, 3), part_t (T, 3) : the grasped part's canonical -> world pose per frame
    flex (T, 5) : finger flexion ; offset (T,) m : the hand backed off along the face normal (approach)
    -> pose (T, 48) axis-angle relative to model.pose_mean (what lbs.forward takes), trans (T, 3) m.
    The hand's rest frame maps to the world by part_R @ (grasp.R x + grasp.t + offset n) + part_t, so
    LBS's root (which turns about rest joint 0) needs trans = t_w + R_w J0 - J0.
    """
    from articap.solvers.lbs import shaped_rest

    part_R = np.asarray(part_R, dtype=np.float64)
    part_t = np.asarray(part_t, dtype=np.float64)
    Rw = part_R @ grasp.R
    tw = np.einsum("tij,tj->ti", part_R, grasp.t + np.asarray(offset, float)[:, None] * grasp.normal) + part_t
    J0 = shaped_rest(model, shape)[1][0, 0]
    T = len(part_R)
    absolute = np.zeros((T, 48))
    absolute[:, :3] = matrix_to_axis_angle(Rw)
    absolute[:, 3:] = finger_pose(grasp.side, flex)
    pose = absolute - model.pose_mean
    if np.any(model.pose_mean[:3] != 0):  # the root's mean would not add to an axis-angle: refuse
        raise ArticapError(f"model {model.name}: a non-zero mean global orientation is not supported")
    trans = tw + Rw @ J0 - J0
    return pose, trans

