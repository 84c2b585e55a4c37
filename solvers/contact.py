"""GRAB-style contact labels between posed hand meshes and rigid object parts (pure functions, no file I/O).

Per frame, between each hand (left, right) and each part (base, moving):

* under-shooting: a vertex outside the other mesh whose distance to its SURFACE is <= threshold_m;
* over-shooting: a vertex inside the other mesh up to penetration_cutoff_m deep; the vertices of the
  faces that intersect the other mesh (the intersection ring: every pair of a hand face and a part face
  that cross, an edge of one through the other) within the cut-off of the other surface; and the vertices
  of the region that passed through: each shell's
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

Broad phase for the ring: a triangle can meet the other surface only if each of its corners is within
the triangle's longest edge of that surface, which the vertex distances already tell (per shell: the
smallest |d| over the other mesh's shells), on both sides. The test runs in the part's canonical frame,
where a grid of the part's faces (cell: the median longest edge) is built once per part: each candidate
hand face meets only the part faces listed in the cells its box overlaps, then their boxes, then both
planes (a triangle whose corners are all clearly on one side of the other's plane cannot cross it), and
last each edge of one against the other triangle by signed volumes (a compiled kernel). (Frames where no
vertex of either mesh is inside the other still get the test: a finger's edge can clip a box's edge, in
and out again, with every vertex outside.)
The passed-through region is found by union-find over each frame's vertex graph without the ring (compiled).

Frames are independent: pieces of them run on threads (articap.solvers.frame_threads; the kernels release
the GIL), each writing its own rows, with the same arrays for any number of threads.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numba import njit

from articap.capture.layout import PARTS
from articap.geometry.kabsch import apply_rigid, to_canonical
from articap.geometry.surfaces import PosedSurface, point_groups, posed_surface, signed_distance_blocks
from articap.geometry.topology import SurfaceTopology
from articap.solvers.frame_threads import run_pieces, thread_count

CHUNK_FRAMES = 256  # frames posed and queried at once, at most (bounded memory for long captures)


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
class FaceGrid:
    """A part's faces in its canonical frame for the ring's broad phase: corners (F, 3, 3), boxes (F, 6),
    planes (F, 4), and a uniform grid (cell side the median face's longest edge) listing each face in every
    cell its box overlaps: a hand face meets only the part faces of its own cells."""

    corners: np.ndarray
    boxes: np.ndarray
    planes: np.ndarray
    cell: float
    lo: np.ndarray
    counts: np.ndarray
    start: np.ndarray
    items: np.ndarray

    @classmethod
    def build(cls, vertices: np.ndarray, faces: np.ndarray, longest_edge: np.ndarray) -> "FaceGrid":
        corners, boxes, planes = _face_frames(np.ascontiguousarray(vertices, dtype=np.float64), faces)
        cell = float(max(np.median(longest_edge), 1e-6))
        extent = boxes[:, 3:].max(axis=0) - boxes[:, :3].min(axis=0)
        while np.prod(extent // cell + 1) > 8 * len(faces) + 4096:   # bounded memory for a large object
            cell *= 1.5
        lo, counts, start, items = _box_grid(boxes, cell)
        return cls(corners, boxes, planes, cell, lo, counts, start, items)


@dataclass(frozen=True, eq=False)
class PartSurface:
    """A rigid part, prepared once in its canonical frame: consistent winding, caps, the distance kernel's
    clusters and pseudo-normals, each face's longest edge and the face grid (the ring's broad phase)."""

    topo: SurfaceTopology
    vertices: np.ndarray
    posed: PosedSurface
    name: str
    watertight: bool
    longest_edge: np.ndarray
    groups: tuple
    face_grid: FaceGrid

    @classmethod
    def from_mesh(cls, mesh, name: str) -> "PartSurface":
        v = np.asarray(mesh.vertices, dtype=np.float64)
        topo = SurfaceTopology.from_faces(np.asarray(mesh.faces), len(v), name)
        _warn_not_watertight(topo, name)
        posed = posed_surface(topo, v)
        longest = _longest_edges(posed.verts[0], topo.faces)
        return cls(topo=topo, vertices=v, posed=posed, name=name, watertight=bool(topo.watertight.all()),
                   longest_edge=longest, groups=point_groups(v),
                   face_grid=FaceGrid.build(posed.verts[0], topo.faces, longest))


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


def _longest_edges(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = v[faces]
    return np.sqrt(((tri - np.roll(tri, 1, axis=1)) ** 2).sum(-1).max(axis=1))


def intersection_rings(hand_canonical, hand_faces, hand_nv, hand_reach, part: PartSurface, part_reach):
    """Ring masks of n frames: hand_canonical (n, Vt, 3) the hand with its cap centres in the part's canonical
    frame, hand_faces (F, 3), hand_nv input vertices, hand_reach (n, hand_nv) and part_reach (n, V_part): each
    vertex's smallest |signed distance| to the other mesh's shells.
    -> (ring_h (n, hand_nv), ring_p (n, V_part)) bool: the input vertices of every face that crosses a face
    of the other mesh."""
    g = part.face_grid
    return _ring_kernel(np.ascontiguousarray(hand_canonical, dtype=np.float64), np.ascontiguousarray(hand_faces),
                        int(hand_nv), np.ascontiguousarray(hand_reach, dtype=np.float64), g.corners,
                        part.topo.faces, part.topo.n_vertices, np.ascontiguousarray(part_reach, dtype=np.float64),
                        part.longest_edge, g.boxes, g.planes, g.cell, g.lo, g.counts, g.start, g.items)


@njit(cache=True, nogil=True)
def _orient3d(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """Signed volume (x6) of tetrahedron abcd: > 0 when d is below the plane of abc (counter-clockwise seen from above)."""
    ax, ay, az = ax - dx, ay - dy, az - dz
    bx, by, bz = bx - dx, by - dy, bz - dz
    cx, cy, cz = cx - dx, cy - dy, cz - dz
    return ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)


@njit(cache=True, nogil=True)
def _segment_crosses(P, i, j, T):
    """Does segment P[i]-P[j] cross triangle T (3, 3)? Signed volumes: the ends on either side of the
    triangle's plane (or one on it), and the segment's line on the same side of all three edges."""
    o0 = _orient3d(T[0, 0], T[0, 1], T[0, 2], T[1, 0], T[1, 1], T[1, 2], T[2, 0], T[2, 1], T[2, 2], P[i, 0], P[i, 1], P[i, 2])
    o1 = _orient3d(T[0, 0], T[0, 1], T[0, 2], T[1, 0], T[1, 1], T[1, 2], T[2, 0], T[2, 1], T[2, 2], P[j, 0], P[j, 1], P[j, 2])
    if (o0 > 0.0 and o1 > 0.0) or (o0 < 0.0 and o1 < 0.0) or (o0 == 0.0 and o1 == 0.0):
        return False
    pos = neg = False
    for k in range(3):
        m = (k + 1) % 3
        s = _orient3d(P[i, 0], P[i, 1], P[i, 2], P[j, 0], P[j, 1], P[j, 2], T[k, 0], T[k, 1], T[k, 2],
                      T[m, 0], T[m, 1], T[m, 2])
        pos |= s > 0.0
        neg |= s < 0.0
    return not (pos and neg) and (pos or neg)


PLANE_EPS = 1e-12  # m: a corner nearer a plane than this is left to the exact test (signed volumes)


@njit(cache=True, nogil=True)
def _triangle_frame(T, box, plane):
    """Triangle T (3, 3)'s box [lo, hi] (6,) and plane [unit normal, offset] (4,) (a zero normal if degenerate)."""
    for a in range(3):
        box[a] = min(T[0, a], T[1, a], T[2, a])
        box[3 + a] = max(T[0, a], T[1, a], T[2, a])
    ux, uy, uz = T[1, 0] - T[0, 0], T[1, 1] - T[0, 1], T[1, 2] - T[0, 2]
    wx, wy, wz = T[2, 0] - T[0, 0], T[2, 1] - T[0, 1], T[2, 2] - T[0, 2]
    nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    ln = np.sqrt(nx * nx + ny * ny + nz * nz)
    if ln > 0.0:
        nx, ny, nz = nx / ln, ny / ln, nz / ln
    plane[0], plane[1], plane[2] = nx, ny, nz
    plane[3] = nx * T[0, 0] + ny * T[0, 1] + nz * T[0, 2]


@njit(cache=True, nogil=True)
def _plane_sides(plane, P, side):
    """side[k] = +1 / -1 when corner k of P is clearly above / below the plane, 0 when near it; -> True when
    all three are clearly on one side (then neither triangle has an edge through the other)."""
    for k in range(3):
        s = plane[0] * P[k, 0] + plane[1] * P[k, 1] + plane[2] * P[k, 2] - plane[3]
        side[k] = 1 if s > PLANE_EPS else (-1 if s < -PLANE_EPS else 0)
    if plane[0] == 0.0 and plane[1] == 0.0 and plane[2] == 0.0:
        return False
    return side[0] != 0 and side[0] == side[1] and side[1] == side[2]


@njit(cache=True, nogil=True)
def _triangles_cross(A, sa, B, sb):
    """Does an edge of A cross triangle B or an edge of B cross A? sa, sb: the corners' sides of the other's
    plane (_plane_sides); an edge with both ends clearly on one side cannot cross and is not tested."""
    for k in range(3):
        m = (k + 1) % 3
        if not (sa[k] != 0 and sa[k] == sa[m]) and _segment_crosses(A, k, m, B):
            return True
        if not (sb[k] != 0 and sb[k] == sb[m]) and _segment_crosses(B, k, m, A):
            return True
    return False


@njit(cache=True, nogil=True)
def _cell(x, lo, cell, n):
    """The grid cell of coordinate x along one axis, clipped to the grid (boxes outside it meet nothing)."""
    return min(max(int((x - lo) / cell), 0), n - 1)


@njit(cache=True, nogil=True)
def _cell_range(box, lo, cell, nc, r):
    """The cells [r[0]..r[1]] x [r[2]..r[3]] x [r[4]..r[5]] that box (6,) overlaps."""
    for a in range(3):
        r[2 * a] = _cell(box[a], lo[a], cell, nc[a])
        r[2 * a + 1] = _cell(box[3 + a], lo[a], cell, nc[a])


@njit(cache=True, nogil=True)
def _box_grid(boxes, cell):
    """A uniform grid of side `cell` over boxes (n, 6) [lo, hi], each box listed in every cell it overlaps
    -> (lo (3,), counts (3,), CSR starts, box ids)."""
    n = len(boxes)
    lo = np.empty(3)
    nc = np.empty(3, dtype=np.int64)
    for a in range(3):
        lo[a] = boxes[:, a].min()
        nc[a] = int((boxes[:, 3 + a].max() - lo[a]) / cell) + 1
    r = np.empty(6, dtype=np.int64)
    count = np.zeros(nc[0] * nc[1] * nc[2] + 1, dtype=np.int64)
    for u in range(n):
        _cell_range(boxes[u], lo, cell, nc, r)
        for cx in range(r[0], r[1] + 1):
            for cy in range(r[2], r[3] + 1):
                for cz in range(r[4], r[5] + 1):
                    count[(cx * nc[1] + cy) * nc[2] + cz + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    items = np.empty(start[-1], dtype=np.int64)
    for u in range(n):
        _cell_range(boxes[u], lo, cell, nc, r)
        for cx in range(r[0], r[1] + 1):
            for cy in range(r[2], r[3] + 1):
                for cz in range(r[4], r[5] + 1):
                    c = (cx * nc[1] + cy) * nc[2] + cz
                    items[fill[c]] = u
                    fill[c] += 1
    return lo, nc, start, items


@njit(cache=True, nogil=True)
def _face_frames(V, F):
    """Every face's corners (F, 3, 3), box (F, 6) and plane (F, 4) (_triangle_frame)."""
    T = np.empty((len(F), 3, 3))
    box = np.empty((len(F), 6))
    plane = np.empty((len(F), 4))
    for f in range(len(F)):
        for k in range(3):
            T[f, k] = V[F[f, k]]
        _triangle_frame(T[f], box[f], plane[f])
    return T, box, plane


@njit(cache=True, nogil=True)
def _ring_kernel(HV, HF, hn, dh, PT, PF, pn, dp, plong, pbox, pplane, cell, lo, nc, cell_start, cell_items):
    """HV (n, Vt, 3): the hand in the part's canonical frame, where the part's faces PT (corners), boxes,
    planes and grid are fixed."""
    n = len(HV)
    ring_h = np.zeros((n, hn), dtype=np.bool_)
    ring_p = np.zeros((n, dp.shape[1]), dtype=np.bool_)
    A = np.empty((3, 3))
    abox = np.empty(6)
    aplane = np.empty(4)
    sa = np.empty(3, dtype=np.int64)
    sb = np.empty(3, dtype=np.int64)
    r = np.empty(6, dtype=np.int64)
    seen = np.full(len(PF), -1, dtype=np.int64)
    reach = np.zeros(len(PF), dtype=np.int8)   # per frame: 0 not yet known, 1 reachable, 2 not
    for i in range(n):
        reach[:] = 0
        for f in range(len(HF)):
            # the hand face's corners all within its longest edge of the part (else it cannot meet it)
            m = 0.0
            for k in range(3):
                a, b = HF[f, k], HF[f, (k + 1) % 3]
                e = (HV[i, a, 0] - HV[i, b, 0]) ** 2 + (HV[i, a, 1] - HV[i, b, 1]) ** 2 + (HV[i, a, 2] - HV[i, b, 2]) ** 2
                m = max(m, e)
            m = np.sqrt(m)
            ok = True
            for k in range(3):
                if HF[f, k] < hn and dh[i, HF[f, k]] > m:
                    ok = False
            if not ok:
                continue
            for k in range(3):
                for a in range(3):
                    A[k, a] = HV[i, HF[f, k], a]
            _triangle_frame(A, abox, aplane)
            _cell_range(abox, lo, cell, nc, r)
            key = i * len(HF) + f
            hit = False
            for cx in range(r[0], r[1] + 1):
                for cy in range(r[2], r[3] + 1):
                    for cz in range(r[4], r[5] + 1):
                        c = (cx * nc[1] + cy) * nc[2] + cz
                        for w in range(cell_start[c], cell_start[c + 1]):
                            u = cell_items[w]
                            if (pbox[u, 0] > abox[3] or pbox[u, 3] < abox[0] or pbox[u, 1] > abox[4]
                                    or pbox[u, 4] < abox[1] or pbox[u, 2] > abox[5] or pbox[u, 5] < abox[2]):
                                continue   # the boxes first: most candidates of a cell miss
                            if seen[u] == key:
                                continue
                            seen[u] = key
                            if reach[u] == 0:   # the same rule for the part face, once a frame
                                reach[u] = 1
                                for k in range(3):
                                    if PF[u, k] < pn and dp[i, PF[u, k]] > plong[u]:
                                        reach[u] = 2
                            if reach[u] == 2:
                                continue
                            if _plane_sides(pplane[u], A, sa) or _plane_sides(aplane, PT[u], sb):
                                continue
                            if _triangles_cross(A, sa, PT[u], sb):
                                hit = True
                                for k in range(3):
                                    if PF[u, k] < pn:
                                        ring_p[i, PF[u, k]] = True
            if hit:
                for k in range(3):
                    if HF[f, k] < hn:
                        ring_h[i, HF[f, k]] = True
    return ring_h, ring_p


def passed_through(topo: SurfaceTopology, d: np.ndarray, ring: np.ndarray, cutoff: float) -> np.ndarray:
    """(n, V) bool: vertices in a component (per shell, vertex graph minus the ring) other than the free one.

    d, ring : (n, V) signed distances and ring masks of n frames. The free component of a shell holds the
    most vertices with d > cutoff (ties: the larger component, then the one with the lowest vertex id); a
    shell without such a vertex has none passed through (its inside vertices count by depth alone)."""
    return _passed_kernel(topo.edges, topo.vertex_shell, topo.n_shells, np.ascontiguousarray(d, dtype=np.float64),
                          np.ascontiguousarray(ring), float(cutoff))


@njit(cache=True, nogil=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True, nogil=True)
def _passed_kernel(edges, vertex_shell, n_shells, d, ring, cutoff):
    n, V = d.shape
    out = np.zeros((n, V), dtype=np.bool_)
    parent = np.empty(V, dtype=np.int64)
    clear = np.zeros(V, dtype=np.int64)
    size = np.zeros(V, dtype=np.int64)
    best = np.empty(n_shells, dtype=np.int64)
    for i in range(n):
        if not ring[i].any():
            continue
        for v in range(V):
            parent[v] = v
        for e in range(len(edges)):
            a, b = edges[e, 0], edges[e, 1]
            if ring[i, a] or ring[i, b]:
                continue
            ra, rb = _find(parent, a), _find(parent, b)
            if ra != rb:
                if ra < rb:
                    parent[rb] = ra
                else:
                    parent[ra] = rb
        clear[:] = 0
        size[:] = 0
        for v in range(V):   # roots are each component's lowest vertex id (unions keep the lower root)
            if ring[i, v] or vertex_shell[v] < 0:
                continue
            r = _find(parent, v)
            size[r] += 1
            if d[i, v] > cutoff:
                clear[r] += 1
        best[:] = -1
        for r in range(V):
            if size[r] == 0 or parent[r] != r:
                continue
            s = vertex_shell[r]
            b = best[s]
            if b < 0 or clear[r] > clear[b] or (clear[r] == clear[b] and size[r] > size[b]):
                best[s] = r
        for v in range(V):
            if ring[i, v] or vertex_shell[v] < 0:
                continue
            s = vertex_shell[v]
            r = _find(parent, v)
            out[i, v] = r != best[s] and clear[best[s]] > 0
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


def contact_sequence(hands: dict, parts: dict, config: ContactConfig = ContactConfig(), *,
                     progress=None, threads: int | None = None) -> dict[str, np.ndarray]:
    """hands: {"left"|"right": HandTrack}, parts: {"base"|"moving": PartTrack}; either dict may lack entries.
    progress : None or a callable given the number of hand-frames done after each chunk (a progress bar's
    update; 2 T in all with both hands), so a long capture shows it is moving.
    threads : frames split across this many threads (None: $ARTICAP_THREADS, else every core this process
    may use; articap.solvers.frame_threads); the arrays are the same for any number.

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
    names = [p for p in PARTS if p in parts]
    offs = np.cumsum([0] + [len(psurf[p].vertices) for p in names])
    obj_groups = (np.concatenate([psurf[p].groups[0] + o for p, o in zip(names, offs)]) if names else np.zeros(0, np.int64),
                  np.concatenate([psurf[p].groups[1][:-1] + o for p, o in zip(names, offs)] + [offs[-1:]]))
    sides = [(code, side) for code, side in ((1, "left"), (2, "right")) if side in hands]
    verts = {side: np.asarray(hands[side].vertices, dtype=np.float64) for _, side in sides}
    hsurf = {side: hands[side].surface or HandSurface.from_faces(hands[side].faces, verts[side].shape[1], f"{side} hand")
             for _, side in sides}
    valid = {side: np.asarray(hands[side].valid, dtype=bool) & obj_valid for _, side in sides}
    for _, side in sides:
        out[f"{side}_distance"] = np.full(verts[side].shape[:2], np.nan, dtype=np.float32)
        out[f"{side}_part"] = np.zeros(verts[side].shape[:2], dtype=np.int8)
    rows_any = np.nonzero(np.logical_or.reduce([valid[side] for _, side in sides]))[0] if sides and parts else []
    for _, side in sides:   # the hand's face clusters (kept on its topology) from its first labelled pose,
        first = np.flatnonzero(valid[side])   # whichever thread would pose it first
        if len(first) and parts:
            posed_surface(hsurf[side].topo, verts[side][first[0]], deforming=True)

    def label_rows(piece):
        rows = rows_any[piece]
        poses = {p: (np.asarray(parts[p].R, dtype=np.float64)[rows], np.asarray(parts[p].t, dtype=np.float64)[rows])
                 for p in names}
        # every part's vertices in world, once for both hands (n, Vo, 3)
        ov_rows = np.concatenate([apply_rigid(*poses[p], psurf[p].vertices) for p in names], axis=1)
        for code, side in sides:
            keep = valid[side][rows]
            if not keep.any():
                continue
            every = keep.all()
            fr = rows[keep]
            n = len(fr)
            if fr[-1] - fr[0] + 1 == n:   # a run of frames (the usual case): views, not copies, below
                fr = slice(int(fr[0]), int(fr[-1]) + 1)
            V = verts[side].shape[1]
            hv = verts[side][fr]
            hposed = posed_surface(hsurf[side].topo, hv, deforming=True)
            ov = ov_rows if every else ov_rows[keep]
            # every part's vertices against this hand in one call (the hand's per-pose bounds are built once)
            d_o, reach_o = signed_distance_blocks(hposed, ov, np.arange(n), max_d, obj_groups)
            hgroups = point_groups(hv[0])
            best_d = np.full((n, V), np.inf)
            label = out[f"{side}_part"]
            off = 0
            for pcode, p in ((1, "base"), (2, "moving")):
                if p not in parts:
                    continue
                ps = psurf[p]
                R, t = poses[p] if every else (poses[p][0][keep], poses[p][1][keep])
                nvp = len(ps.vertices)
                d_p, reach_p = d_o[:, off:off + nvp], reach_o[:, off:off + nvp]
                off += nvp
                q = to_canonical(R, t, hv)  # the part's canonical frame: its surface is posed once
                d_h, reach_h = signed_distance_blocks(ps.posed, q, None, max_d, hgroups)
                topo = hsurf[side].topo
                ring_h, ring_p = intersection_rings(topo.with_caps(q), topo.faces, V, reach_h, ps, reach_p)
                c_h = contact_mask(d_h, ring_h, passed_through(topo, d_h, ring_h, cfg.penetration_cutoff_m), cfg)
                c_p = contact_mask(d_p, ring_p, passed_through(ps.topo, d_p, ring_p, cfg.penetration_cutoff_m), cfg)
                nearer = d_h < best_d
                label[fr] = np.where(c_h & (nearer | (label[fr] == 0)), pcode, label[fr])
                best_d = np.minimum(best_d, d_h)
                cur = part_d[p][fr]
                part_d[p][fr] = np.minimum(cur, d_p)
                part_c[p][fr] |= np.where(c_p, code, 0).astype(np.int8)
                part_seen[p][fr] = True
            out[f"{side}_distance"][fr] = best_d

    # pieces of frames on threads (articap.solvers.frame_threads): each writes only its own rows
    report = None if progress is None else \
        (lambda piece: progress(sum(int(valid[side][rows_any[piece]].sum()) for _, side in sides)))
    run_pieces(label_rows, len(rows_any), thread_count(threads), CHUNK_FRAMES, report)
    for p in psurf:
        d = part_d[p].astype(np.float32)
        d[~part_seen[p]] = np.nan
        out[f"{p}_distance"] = d
        out[f"{p}_hand"] = part_c[p]
    out.update(settings(cfg))
    return out
