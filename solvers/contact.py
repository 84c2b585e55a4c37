"""GRAB-style contact labels between posed hand meshes and rigid object parts (pure functions, no file I/O).

Per frame, between each hand (left, right) and each part (base, moving):

* under-shooting: a vertex outside the other mesh whose distance to its SURFACE is <= threshold_m;
* over-shooting: a vertex inside the other mesh up to penetration_cutoff_m deep; the vertices of the
  faces that intersect the other mesh (the intersection ring, from FCL's mesh-mesh collision, whose
  contacts name both triangles) within the cut-off of the other surface; and the vertices of the region that passed through: each shell's
  vertex graph without the ring vertices splits into components, the one holding the most clearly
  outside vertices (d > cut-off) is the free side, every other component passed through (a fingertip
  pushed through a thin plate comes out the other side, outside again) and counts up to the cut-off.

The cut-off default, 10 mm, is about a fingertip's radius: a fitted fingertip that sinks less than its
own radius into an object, or pokes through a thin part, is a contact the fit overshot; a hand 30 mm
deep in a box is a fitting failure, and only its ring (where the surfaces really meet) counts.
tests/test_contact.py checks both (a capsule finger through a 4 mm plate; a finger 30 mm in a block).

Signed distances are negative inside, exact where |d| <= max_distance_m and clamped to
+-max_distance_m beyond (articap.geometry.surfaces; a union of shells is the minimum over shells).
A hand vertex's distance is the minimum over the parts and its label names the part with the smaller
signed distance when it touches both; an object vertex's distance is the minimum over the valid hands
and its label is a bit mask (1 left, 2 right, 3 both). Rigid parts are queried in their canonical frame
(points moved by R^T (x - t)), so their trees are built once.

Broad phase for the ring: a hand triangle can meet the part's surface only if each of its corners is
within the triangle's longest edge of that surface, which the vertex distances already tell; FCL's BVH
is built of those triangles only. (Frames where no vertex of either mesh is inside the other still get
the test: a finger's edge can clip a box's edge, in and out again, with every vertex outside.)
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from articap.geometry.kabsch import apply_rigid, to_canonical
from articap.geometry.surfaces import PosedSurface, SurfaceTopology, posed_surface, signed_distance

HANDS = ("left", "right")
PARTS = ("base", "moving")
CHUNK_FRAMES = 256  # frames posed and queried at once


@dataclass(frozen=True)
class ContactConfig:
    threshold_m: float = 0.003  # under-shooting: outside and within this of the surface (ARCTIC's 3 mm)
    penetration_cutoff_m: float = 0.010  # over-shooting counts up to this depth / distance (see the docstring)
    max_distance_m: float = 0.02  # distances exact within this band, clamped to +-this beyond


def _warn_not_watertight(topo: SurfaceTopology, name: str):
    if not topo.watertight.all():
        bad = int((~topo.watertight).sum())
        warnings.warn(f"{name}: not watertight after closing its boundary loops ({bad} of {topo.n_shells} shells); "
                      "inside tests use the generalized winding number there (slower)", stacklevel=3)


@dataclass(frozen=True, eq=False)
class HandSurface:
    """A hand model's topology, prepared once: shells, fan caps over open boundaries (MANO's wrist)."""

    topo: SurfaceTopology

    @classmethod
    def from_faces(cls, faces, n_vertices: int, name: str = "hand") -> "HandSurface":
        topo = SurfaceTopology.from_faces(faces, n_vertices, name)
        _warn_not_watertight(topo, name)
        return cls(topo)


@dataclass(frozen=True, eq=False)
class PartSurface:
    """A rigid part, prepared once in its canonical frame: consistent winding, caps, kd-trees, FCL model."""

    topo: SurfaceTopology
    vertices: np.ndarray
    posed: PosedSurface
    name: str
    watertight: bool
    _bvh: list = field(default_factory=list, repr=False)

    @classmethod
    def from_mesh(cls, mesh, name: str) -> "PartSurface":
        v = np.asarray(mesh.vertices, dtype=np.float64)
        topo = SurfaceTopology.from_faces(np.asarray(mesh.faces), len(v), name)
        _warn_not_watertight(topo, name)
        posed = posed_surface(topo, v)
        return cls(topo=topo, vertices=v, posed=posed, name=name, watertight=bool(topo.watertight.all()))

    def bvh(self):
        if not self._bvh:
            self._bvh.append(_bvh(self.posed.verts[0], self.topo.faces))
        return self._bvh[0]


@dataclass(frozen=True, eq=False)
class HandTrack:
    vertices: np.ndarray  # (T, V, 3) m
    faces: np.ndarray  # (F, 3)
    valid: np.ndarray  # (T,) bool
    surface: HandSurface | None = None


@dataclass(frozen=True, eq=False)
class PartTrack:
    mesh: object  # trimesh.Trimesh, canonical frame
    R: np.ndarray  # (T, 3, 3)
    t: np.ndarray  # (T, 3) m; posed vertices = v @ R[t].T + t[t]
    valid: np.ndarray  # (T,) bool
    surface: PartSurface | None = None


def _bvh(vertices: np.ndarray, faces: np.ndarray):
    """An FCL BVH of the faces (F, 3) among vertices (V, 3); only the vertices the faces use go in (FCL's
    build time grows with the vertex count)."""
    import fcl

    used, index = np.unique(np.asarray(faces, dtype=np.int64), return_inverse=True)
    m = fcl.BVHModel()
    m.beginModel(len(used), len(faces))
    m.addSubModel(np.ascontiguousarray(np.asarray(vertices, dtype=np.float64)[used]), index.reshape(-1, 3))
    m.endModel()
    return m


def intersecting_faces(vertices: np.ndarray, faces: np.ndarray, part: PartSurface, R: np.ndarray, t: np.ndarray):
    """Rows of `faces` and part face ids of every intersecting triangle pair: the mesh (vertices (V, 3),
    faces (F, 3)) in world, the part posed by R, t."""
    import fcl

    o1 = fcl.CollisionObject(_bvh(vertices, faces))
    o2 = fcl.CollisionObject(part.bvh(), fcl.Transform(np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)))
    req = fcl.CollisionRequest(num_max_contacts=1_000_000, enable_contact=True)
    res = fcl.CollisionResult()
    fcl.collide(o1, o2, req, res)
    if not res.contacts:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    pairs = np.array([(c.b1, c.b2) for c in res.contacts], dtype=np.int64)
    return np.unique(pairs[:, 0]), np.unique(pairs[:, 1])


def _faces_within_reach(topo: SurfaceTopology, tri: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(n, F) bool: faces (cap faces included) each of whose input corners has |d| <= the face's longest
    edge: a triangle that meets the other surface at x has every corner within its longest edge of x."""
    e = tri - np.roll(tri, 1, axis=2)
    longest = np.sqrt((e * e).sum(-1).max(axis=2))  # (n, F)
    dd = np.zeros((len(d), topo.n_total))
    dd[:, : topo.n_vertices] = np.abs(d)   # a cap centre is no constraint
    return (dd[:, topo.faces] <= longest[..., None]).all(axis=2)


def ring_mask(topo: SurfaceTopology, faces: np.ndarray) -> np.ndarray:
    """(V,) bool: the input vertices of the given faces (cap centres dropped)."""
    m = np.zeros(topo.n_vertices, dtype=bool)
    v = topo.faces[faces].ravel()
    m[v[v < topo.n_vertices]] = True
    return m


def passed_through(topo: SurfaceTopology, d: np.ndarray, ring: np.ndarray, cutoff: float) -> np.ndarray:
    """(n, V) bool: vertices in a component (per shell, vertex graph minus the ring) other than the free one.

    d, ring : (n, V) signed distances and ring masks of n frames. The free component of a shell holds the
    most vertices with d > cutoff (ties: the larger component); a shell without such a vertex has none
    passed through (its inside vertices count by depth alone)."""
    n, V = d.shape
    out = np.zeros((n, V), dtype=bool)
    rows = np.nonzero(ring.any(axis=1))[0]
    if not len(rows):
        return out
    e = topo.edges
    r = ring[rows]
    keep = ~r[:, e[:, 0]] & ~r[:, e[:, 1]]  # (m, E)
    fi, ei = np.nonzero(keep)
    a, b = fi * V + e[ei, 0], fi * V + e[ei, 1]
    N = len(rows) * V
    g = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(N, N))
    _, lab = connected_components(g, directed=False)
    shell = np.tile(topo.vertex_shell, len(rows))
    frame = np.repeat(np.arange(len(rows)), V)
    node_ok = ~r.ravel() & (shell >= 0)
    clear = (d[rows].ravel() > cutoff) & node_ok
    n_lab = lab.max() + 1
    n_clear = np.bincount(lab, weights=clear, minlength=n_lab)
    size = np.bincount(lab, weights=node_ok, minlength=n_lab)
    group = np.zeros(n_lab, dtype=np.int64)
    group[lab[node_ok]] = frame[node_ok] * (topo.n_shells + 1) + shell[node_ok]
    score = n_clear * (V + 1) + size
    best = np.zeros(group.max() + 1)
    np.maximum.at(best, group, score)
    main = score == best[group]
    has_clear = np.zeros(group.max() + 1)
    np.maximum.at(has_clear, group, n_clear)
    passed_lab = ~main & (has_clear[group] > 0)
    out[rows] = (passed_lab[lab] & node_ok).reshape(len(rows), V)
    return out


def contact_mask(d: np.ndarray, ring: np.ndarray, passed: np.ndarray, config: ContactConfig) -> np.ndarray:
    """The labelling rule: under-shooting, inside up to the cut-off, ring and passed-through vertices up to the cut-off.

    The cut-off applies to ring vertices too: on a coarse mesh a ring face's far corner can lie many
    centimetres from the other surface, and that is no contact."""
    under = (d > 0) & (d <= config.threshold_m)
    inside = (d <= 0) & (d >= -config.penetration_cutoff_m)
    return under | inside | ((ring | passed) & (np.abs(d) <= config.penetration_cutoff_m))


def prepare_inputs(hands: dict, parts: dict):
    """The inputs' common reading (shared with the brute force, so both label the same frames):
    -> (hands, parts without None entries, T, {part: PartSurface}, object valid (T,): every part valid)."""
    hands = {k: v for k, v in hands.items() if v is not None}
    parts = {k: v for k, v in parts.items() if v is not None}
    T = len(next(iter(hands.values())).valid) if hands else (len(next(iter(parts.values())).valid) if parts else 0)
    psurf = {p: (tr.surface or PartSurface.from_mesh(tr.mesh, p)) for p, tr in parts.items()}
    obj_valid = np.ones(T, dtype=bool) if parts else np.zeros(T, dtype=bool)
    for tr in parts.values():
        obj_valid &= np.asarray(tr.valid, dtype=bool)
    return hands, parts, T, psurf, obj_valid


def settings(cfg: ContactConfig) -> dict[str, np.ndarray]:
    """The settings stored beside the labels (0-d float64 arrays)."""
    return {k: np.array(getattr(cfg, k), dtype=np.float64) for k in ("threshold_m", "penetration_cutoff_m", "max_distance_m")}


def contact_sequence(hands: dict, parts: dict, config: ContactConfig = ContactConfig()) -> dict[str, np.ndarray]:
    """hands: {"left"|"right": HandTrack}, parts: {"base"|"moving": PartTrack}; either dict may lack entries.

    Returns the contact.npz arrays for the entries given: <side>_distance (T, V_hand) float32 m and
    <side>_part int8 (0 none, 1 base, 2 moving) per hand given; <part>_distance (T, V_part) float32 and
    <part>_hand int8 (0 none, 1 left, 2 right, 3 both) per part given; threshold_m, penetration_cutoff_m,
    max_distance_m (0-d float64). NaN distances and 0 labels where a side is invalid (a hand: its own
    valid and the object's, i.e. every part's; a part: the object's and at least one valid hand). With
    no parts, the hands are invalid everywhere, and the other way round."""
    cfg = config
    max_d = cfg.max_distance_m
    hands, parts, T, psurf, obj_valid = prepare_inputs(hands, parts)
    out: dict[str, np.ndarray] = {}
    part_d = {p: np.full((T, len(s.vertices)), np.inf, dtype=np.float32) for p, s in psurf.items()}
    part_c = {p: np.zeros((T, len(s.vertices)), dtype=np.int8) for p, s in psurf.items()}
    part_seen = {p: np.zeros(T, dtype=bool) for p in psurf}
    for code, side in ((1, "left"), (2, "right")):
        if side not in hands:
            continue
        tr = hands[side]
        verts = np.asarray(tr.vertices, dtype=np.float64)
        V = verts.shape[1]
        hsurf = tr.surface or HandSurface.from_faces(tr.faces, V, f"{side} hand")
        valid_rows = np.nonzero(np.asarray(tr.valid, dtype=bool) & obj_valid)[0] if parts else np.zeros(0, int)
        dist = np.full((T, V), np.nan, dtype=np.float32)
        label = np.zeros((T, V), dtype=np.int8)
        for start in range(0, len(valid_rows), CHUNK_FRAMES):   # bounded memory for long captures
            fr = valid_rows[start:start + CHUNK_FRAMES]
            hv = verts[fr]
            hposed = posed_surface(hsurf.topo, hv, deforming=True)
            best_d = np.full((len(fr), V), np.inf)
            for pcode, p in ((1, "base"), (2, "moving")):
                if p not in parts:
                    continue
                ps, ptr = psurf[p], parts[p]
                R, t = np.asarray(ptr.R, dtype=np.float64)[fr], np.asarray(ptr.t, dtype=np.float64)[fr]
                q = to_canonical(R, t, hv)  # the part's canonical frame: its surface is posed once
                d_h = signed_distance(ps.posed, q.reshape(-1, 3), None, max_d).reshape(len(fr), V)
                ov = apply_rigid(R, t, ps.vertices)  # (n, Vp, 3) world
                frames = np.repeat(np.arange(len(fr)), len(ps.vertices))
                d_p = signed_distance(hposed, ov.reshape(-1, 3), frames, max_d).reshape(len(fr), -1)
                ring_h = np.zeros((len(fr), V), dtype=bool)
                ring_p = np.zeros(d_p.shape, dtype=bool)
                # a hand face meets the part only if every corner is within the face's longest edge of it
                near = _faces_within_reach(hsurf.topo, hposed.tri, d_h)  # (n, F)
                for i in np.nonzero(near.any(axis=1))[0]:
                    near_faces = np.nonzero(near[i])[0]
                    fh, fp = intersecting_faces(hposed.verts[i], hsurf.topo.faces[near_faces], ps, R[i], t[i])
                    fh = near_faces[fh]
                    if len(fh):
                        ring_h[i] = ring_mask(hsurf.topo, fh)
                        ring_p[i] = ring_mask(ps.topo, fp)
                c_h = contact_mask(d_h, ring_h, passed_through(hsurf.topo, d_h, ring_h, cfg.penetration_cutoff_m), cfg)
                c_p = contact_mask(d_p, ring_p, passed_through(ps.topo, d_p, ring_p, cfg.penetration_cutoff_m), cfg)
                nearer = d_h < best_d
                label[fr] = np.where(c_h & (nearer | (label[fr] == 0)), pcode, label[fr])
                best_d = np.minimum(best_d, d_h)
                cur = part_d[p][fr]
                part_d[p][fr] = np.minimum(cur, d_p)
                part_c[p][fr] |= np.where(c_p, code, 0).astype(np.int8)
                part_seen[p][fr] = True
            dist[fr] = best_d
        out[f"{side}_distance"] = dist
        out[f"{side}_part"] = label
    for p in psurf:
        d = part_d[p].astype(np.float32)
        d[~part_seen[p]] = np.nan
        out[f"{p}_distance"] = d
        out[f"{p}_hand"] = part_c[p]
    out.update(settings(cfg))
    return out
