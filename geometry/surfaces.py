"""Prepared triangle surfaces: exact, band-limited signed distance of many points to a union of closed shells.

Why a module of its own: contact labels ask, per frame, for the signed distance of thousands of points
to hands and object parts, exactly near the surface and cheaply far from it. The pieces:

* `SurfaceTopology` (faces only, prepared once): winding made consistent per connected component (a
  breadth-first walk over shared edges), boundary loops closed by a fan cap about the loop's centroid
  (MANO is open at the wrist; the cap vertex is the mean of the loop, so it follows any pose), shells =
  connected components, a watertight flag per shell. Outward orientation is decided per pose from each
  shell's signed volume, so faces that all point inward (or a whole inverted component) still give the
  right sign.
* `posed_surface(topology, vertices)` (per pose; a rigid part is posed once in its canonical frame and
  queried there): vertices with the cap centres, triangles, each shell's outward orientation, bounding
  box and half thickness.
* `signed_distance(surface, points, frames, max_distance)`: per pose and shell, the points inside the
  shell's box grown by max_distance go to libigl's `signed_distance` (a C++ AABB tree, exact
  point-triangle distances), bounded to +-max_distance so that the tree search stops early. The sign
  of a rigid, watertight shell is the angle-weighted pseudo-normal's (Baerentzen & Aanaes 2005). That is
  exact only on a surface that does not cross itself, and a posed hand does, where a bent finger's skin
  folds into itself at a joint (seen on ARCTIC's box_use_01 replayed on the open hand: an object vertex
  6 mm inside a finger signed as outside); a deforming surface (and a shell that is not watertight) takes
  the generalized winding number's sign instead (libigl's hierarchical evaluation, ~10 us a point on an
  8000-face part against ~1 us).
  libigl rather than python-fcl or numpy: one batched call per shell costs ~1 us a point, where FCL
  from Python costs ~20 us a point and a numpy k-nearest search with certified bounds ~10 us
  (measured on the ARCTIC box at 4000 vertices a part; ring-shaped finger shells defeat its bounds).

Union of shells: the signed distance to the union is taken as the minimum over shells of each shell's
signed distance. Outside every shell that is the exact distance to the union's surface; inside, it is
minus the depth in the shell the point is deepest in (the true depth in a union of overlapping shells
can only be larger). A point is inside when it is inside ANY shell.

Band limit: distances are exact where |d| <= max_distance and clamped to +-max_distance beyond. Far
points still get a sign: outside the shell's box grown by max_distance they are outside; otherwise
a shell no thicker than 2 max_distance along one of its principal axes has no interior point farther
than max_distance from its surface (a line through an interior point leaves the shell on both sides
within the extent), so a far point is outside; failing that, an exact query without band decides.

A shell that is not watertight after capping (a non-manifold edge, a loop that cannot be capped) is
flagged in `SurfaceTopology.watertight`, so the caller can say which mesh it is; the winding number
still gives a sensible inside for a small hole.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True, eq=False)
class SurfaceTopology:
    """faces : (F, 3) int, consistently wound per component, cap faces appended (they use cap vertices)
    n_vertices : vertices of the input mesh; cap vertex c (>= n_vertices) is the mean of cap_loops[c - n_vertices]
    shell_of_face : (F,) int; n_shells : int; watertight : (n_shells,) bool
    vertex_shell : (n_vertices,) int, shell of each input vertex (-1 if in no face)
    edges : (E, 2) int, the unique edges between input vertices (the vertex graph)
    name : str; reoriented : int, faces flipped to make the winding consistent
    """

    faces: np.ndarray
    n_vertices: int
    cap_loops: tuple
    shell_of_face: np.ndarray
    n_shells: int
    watertight: np.ndarray
    vertex_shell: np.ndarray
    edges: np.ndarray
    name: str
    reoriented: int

    @property
    def n_total(self) -> int:
        return self.n_vertices + len(self.cap_loops)

    def with_caps(self, vertices: np.ndarray) -> np.ndarray:
        """(..., V, 3) -> (..., V + caps, 3): the cap centres appended."""
        v = np.asarray(vertices, dtype=np.float64)
        if not self.cap_loops:
            return v
        caps = np.stack([v[..., loop, :].mean(axis=-2) for loop in self.cap_loops], axis=-2)
        return np.concatenate([v, caps], axis=-2)

    @classmethod
    def from_faces(cls, faces, n_vertices: int, name: str = "mesh") -> "SurfaceTopology":
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3).copy()
        faces, flipped = _consistent_winding(faces)
        loops, ok = _boundary_loops(faces)
        cap_faces = []
        for i, loop in enumerate(loops):
            c = n_vertices + i
            nxt = np.roll(loop, -1)
            cap_faces.append(np.c_[nxt, loop, np.full(len(loop), c)])  # traverses each boundary edge backwards
        all_faces = np.concatenate([faces] + cap_faces) if cap_faces else faces
        neighbour, bad_edge_face = _neighbours(all_faces)
        n_shells, shell_of_face = _face_components(all_faces, neighbour)
        watertight = np.ones(n_shells, dtype=bool)
        watertight[np.unique(shell_of_face[bad_edge_face])] = False
        if not ok:
            watertight[:] = False
        vertex_shell = np.full(n_vertices, -1, dtype=np.int64)
        orig = all_faces < n_vertices
        vertex_shell[all_faces[orig]] = np.broadcast_to(shell_of_face[:, None], all_faces.shape)[orig]
        e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        edges = np.unique(e, axis=0)
        return cls(faces=all_faces, n_vertices=int(n_vertices), cap_loops=tuple(loops), shell_of_face=shell_of_face,
                   n_shells=n_shells, watertight=watertight, vertex_shell=vertex_shell,
                   edges=edges, name=name, reoriented=flipped)


def _half_edges(faces):
    """(3F, 2) directed edges (f[k], f[k+1]) in face-major order."""
    return faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)


def _edge_groups(faces):
    he = _half_edges(faces)
    key = np.sort(he, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return he, inv.ravel(), counts


def _consistent_winding(faces):
    """Flip faces so that neighbours across manifold edges traverse the edge in opposite directions."""
    he, inv, counts = _edge_groups(faces)
    order = np.argsort(inv, kind="stable")
    starts = np.r_[0, np.cumsum(counts)]
    manifold = np.nonzero(counts == 2)[0]
    h1, h2 = order[starts[manifold]], order[starts[manifold] + 1]
    f1, f2 = h1 // 3, h2 // 3
    same = he[h1, 0] == he[h2, 0]  # both traverse it a -> b: one of them must flip
    adj = [[] for _ in range(len(faces))]
    for a, b, s in zip(f1.tolist(), f2.tolist(), same.tolist()):
        adj[a].append((b, s))
        adj[b].append((a, s))
    flip = np.full(len(faces), -1, dtype=np.int8)
    for seed in range(len(faces)):
        if flip[seed] >= 0:
            continue
        flip[seed] = 0
        queue = deque([seed])
        while queue:
            f = queue.popleft()
            for g, s in adj[f]:
                if flip[g] < 0:
                    flip[g] = flip[f] ^ int(s)
                    queue.append(g)
    out = faces.copy()
    fl = flip == 1
    out[fl] = out[fl][:, ::-1]
    return out, int(fl.sum())


def _boundary_loops(faces):
    """Boundary loops (arrays of vertex ids in the faces' direction) and whether every loop closed cleanly."""
    he, inv, counts = _edge_groups(faces)
    boundary = he[counts[inv] == 1]
    if len(boundary) == 0:
        return [], True
    nxt = {}
    ok = True
    for a, b in boundary.tolist():
        if a in nxt:
            ok = False  # a vertex where two boundary loops touch: cap what closes, flag the mesh
        nxt[a] = b
    loops, seen = [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if v == start and len(loop) >= 3:
            loops.append(np.array(loop, dtype=np.int64))
        else:
            ok = False
    return loops, ok


def _neighbours(faces):
    """(F, 3) face across each edge (-1 if none or non-manifold) and the faces touching a bad edge."""
    he, inv, counts = _edge_groups(faces)
    order = np.argsort(inv, kind="stable")
    starts = np.r_[0, np.cumsum(counts)]
    nb = np.full(3 * len(faces), -1, dtype=np.int64)
    m = np.nonzero(counts == 2)[0]
    h1, h2 = order[starts[m]], order[starts[m] + 1]
    opposite = he[h1, 0] != he[h2, 0]
    nb[h1[opposite]] = h2[opposite] // 3
    nb[h2[opposite]] = h1[opposite] // 3
    bad = nb.reshape(-1, 3) < 0
    return nb.reshape(-1, 3), np.nonzero(bad.any(axis=1))[0]


def _face_components(faces, neighbour):
    f = np.repeat(np.arange(len(faces)), 3)
    g = neighbour.ravel()
    keep = g >= 0
    # faces sharing a vertex across a non-manifold edge still belong together: join through vertices too
    n_v = faces.max() + 1
    rows = np.r_[f[keep], np.repeat(np.arange(len(faces)), 3)]
    cols = np.r_[g[keep], len(faces) + faces.ravel()]
    n = len(faces) + n_v
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    n_comp, labels = connected_components(graph, directed=False)
    face_labels = labels[: len(faces)]
    _, shell = np.unique(face_labels, return_inverse=True)
    return int(shell.max()) + 1, shell.ravel()


# -- posed geometry ---------------------------------------------------------------------------------

@dataclass(eq=False)
class PosedSurface:
    """One surface in B poses (B = 1 for a rigid part queried in its canonical frame).

    verts (B, Vt, 3) vertices with the cap centres; tri (B, F, 3, 3); orient (B, S) +1 / -1 (outward when
    the shell's signed volume is positive); box (B, S, 2, 3); half_thickness (B, S): half the shell's
    smallest extent along its principal axes (no interior point is farther than this from its surface).
    """

    topo: SurfaceTopology
    verts: np.ndarray
    tri: np.ndarray
    orient: np.ndarray
    box: np.ndarray
    half_thickness: np.ndarray
    deforming: bool = False   # a posed model whose skin may fold into itself: sign by winding number

    def shell_faces(self, b: int, s: int) -> np.ndarray:
        """(n, 3) int64 faces of shell s wound outward in pose b (the pseudo-normal sign needs it)."""
        f = self.topo.faces[self.topo.shell_of_face == s]
        return np.ascontiguousarray(f if self.orient[b, s] > 0 else f[:, ::-1], dtype=np.int64)


def posed_surface(topo: SurfaceTopology, vertices: np.ndarray, *, deforming: bool = False) -> PosedSurface:
    """vertices (V, 3) or (B, V, 3) metres (input vertices, caps are added here) -> PosedSurface.

    deforming : the poses of a skinned model (a hand), whose surface may cross itself: see the module docstring."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim == 2:
        v = v[None]
    v = np.ascontiguousarray(topo.with_caps(v))
    B = len(v)
    f = topo.faces
    tri = v[:, f]  # (B, F, 3, 3)
    S = topo.n_shells
    vol = np.einsum("bfi,bfi->bf", tri[:, :, 0], np.cross(tri[:, :, 1], tri[:, :, 2])) / 6.0
    vol_s = np.stack([np.bincount(topo.shell_of_face, weights=vol[b], minlength=S) for b in range(B)])
    orient = np.where(vol_s >= 0, 1.0, -1.0)
    box = np.empty((B, S, 2, 3))
    half = np.empty((B, S))
    for s in range(S):
        ids = np.unique(f[topo.shell_of_face == s])
        p = v[:, ids]  # (B, n, 3)
        box[:, s, 0], box[:, s, 1] = p.min(axis=1), p.max(axis=1)
        c = p - p.mean(axis=1, keepdims=True)
        _, axes = np.linalg.eigh(np.einsum("bni,bnj->bij", c, c))
        proj = np.einsum("bni,bij->bnj", c, axes)
        half[:, s] = ((proj.max(axis=1) - proj.min(axis=1)) / 2).min(axis=1)
    return PosedSurface(topo=topo, verts=v, tri=tri, orient=orient, box=box, half_thickness=half,
                        deforming=deforming)


def signed_distance(surf: PosedSurface, points: np.ndarray, frames: np.ndarray | None, max_distance: float,
                    *, detail: bool = False):
    """Signed distance (N,) of points (N, 3) to the union of the surface's shells in pose frames[i] (None: pose 0).

    Negative inside. Exact where |d| <= max_distance, +-max_distance beyond. With detail=True also
    returns the per-shell signed distances (N, S)."""
    q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    N = len(q)
    B, S = surf.orient.shape
    fr = np.zeros(N, dtype=np.int64) if frames is None else np.asarray(frames, dtype=np.int64)
    per = np.full((N, S), max_distance, dtype=np.float64)
    order = np.argsort(fr, kind="stable")
    bounds = np.searchsorted(fr[order], np.arange(B + 1))
    for b in range(B):
        ids = order[bounds[b]:bounds[b + 1]]
        if not len(ids):
            continue
        qb = q[ids]
        for s in range(S):
            lo, hi = surf.box[b, s, 0] - max_distance, surf.box[b, s, 1] + max_distance
            m = np.nonzero(((qb >= lo) & (qb <= hi)).all(axis=1))[0]
            if not len(m):
                continue
            per[ids[m], s] = _shell_signed(surf, b, s, qb[m], max_distance)
    out = per.min(axis=1)
    return (out, per) if detail else out


def _shell_signed(surf: PosedSurface, b: int, s: int, q: np.ndarray, max_d: float) -> np.ndarray:
    """Signed distance of q (n, 3) to shell s in pose b, clamped to +-max_d: libigl's AABB tree (C++),
    its sign from the generalized winding number on a deforming or open shell, else from the pseudo-normal
    (see the module docstring)."""
    import igl

    folds = surf.deforming or not surf.topo.watertight[s]
    kind = igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_WINDING_NUMBER if folds else \
        igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
    V, F = surf.verts[b], surf.shell_faces(b, s)
    q = np.ascontiguousarray(q, dtype=np.float64)
    bound = max_d if np.isfinite(max_d) else np.inf
    d = _winding_signed(q, V, F, kind, bound)
    far = np.nonzero(~np.isfinite(d))[0]   # beyond the band: libigl stops early and does not say the side
    if len(far):
        if surf.half_thickness[b, s] <= max_d:
            d[far] = max_d   # no interior point of a shell this thin is farther than max_d from its surface
        else:
            d[far] = _winding_signed(q[far], V, F, kind, np.inf)
    return np.clip(d, -max_d, max_d)


def _winding_signed(q, V, F, kind, bound):
    """libigl's winding-number signed distance returns (1 - 2 w) times the distance (w = 2 where a
    fold covers a point twice: three times too far); keep its sign, take the distance to its closest point."""
    import igl

    s, _, closest, _ = igl.signed_distance(q, V, F, sign_type=kind, lower_bound=-bound, upper_bound=bound)
    d = np.linalg.norm(q - closest, axis=1)
    return np.where(np.isfinite(s), np.where(s < 0, -d, d), np.nan)
