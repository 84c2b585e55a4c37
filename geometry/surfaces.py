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
  queried there): triangles, face normals, angle-weighted pseudo-normals of edges and vertices
  (Baerentzen & Aanaes 2005), one cKDTree per pose on the triangle centroids with the shells moved
  1000 m apart (one tree, never a cross-shell neighbour), bounding boxes per shell.
* `signed_distance(surface, points, frames, max_distance)`: per shell, the k nearest centroids give an
  upper bound u (exact point-triangle distances) and a certified lower bound |q - c_k| - r_max for every
  other triangle; a point whose bound does not certify u gets an exact ball query of radius u + r_max.
  The sign comes from the pseudo-normal at the closest feature (face, edge or vertex) of that shell.

Union of shells: the signed distance to the union is taken as the minimum over shells of each shell's
signed distance. Outside every shell that is the exact distance to the union's surface; inside, it is
minus the depth in the shell the point is deepest in (the true depth in a union of overlapping shells
can only be larger). A point is inside when it is inside ANY shell.

Band limit: distances are exact where |d| <= max_distance and clamped to +-max_distance beyond. Far
points still get a sign: outside the shell's box grown by max_distance they are outside; otherwise
a shell no thicker than 2 max_distance along one of its principal axes has no interior point farther
than max_distance from its surface (a line through an interior point leaves the shell on both sides
within the extent), so a far point is outside; failing that, an exact query without band decides.

A shell that is not watertight after capping (a non-manifold edge, a loop that cannot be capped) takes
its sign from the generalized winding number over that shell's triangles (slow, robust), and the
caller is told so by `SurfaceTopology.watertight`.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

SHELL_OFFSET = 1000.0  # m: shells sit this far apart along x inside one tree
_K = 6  # nearest centroids tried before the exact fallback


@dataclass(frozen=True, eq=False)
class SurfaceTopology:
    """faces : (F, 3) int, consistently wound per component, cap faces appended (they use cap vertices)
    n_vertices : vertices of the input mesh; cap vertex c (>= n_vertices) is the mean of cap_loops[c - n_vertices]
    shell_of_face : (F,) int; n_shells : int; watertight : (n_shells,) bool
    neighbour : (F, 3) int, the face across edge k = (f[k], f[k+1]), -1 on a boundary or non-manifold edge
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
    neighbour: np.ndarray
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
                   n_shells=n_shells, watertight=watertight, neighbour=neighbour, vertex_shell=vertex_shell,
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

    tri (B, F, 3, 3); face_n (B, F, 3) unit; edge_n (B, F, 3, 3) edge pseudo-normals; vert_n (B, Vt, 3);
    orient (B, S) +1 / -1 (outward when the shell's signed volume is positive); box (B, S, 2, 3);
    thin (B, S) bool: no interior point of the shell is farther than max_distance from it.
    """

    topo: SurfaceTopology
    tri: np.ndarray
    face_n: np.ndarray
    edge_n: np.ndarray
    vert_n: np.ndarray
    orient: np.ndarray
    box: np.ndarray
    half_thickness: np.ndarray
    r_max: np.ndarray
    trees: list

    def tree(self, b: int) -> cKDTree:
        if self.trees[b] is None:
            c = self.tri[b].mean(axis=1).copy()
            c[:, 0] += SHELL_OFFSET * self.topo.shell_of_face
            self.trees[b] = cKDTree(c)
        return self.trees[b]


def posed_surface(topo: SurfaceTopology, vertices: np.ndarray) -> PosedSurface:
    """vertices (V, 3) or (B, V, 3) metres (input vertices, caps are added here) -> PosedSurface."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim == 2:
        v = v[None]
    v = topo.with_caps(v)
    B = len(v)
    f = topo.faces
    tri = v[:, f]  # (B, F, 3, 3)
    cross = np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
    norm = np.linalg.norm(cross, axis=-1, keepdims=True)
    face_n = np.divide(cross, norm, out=np.zeros_like(cross), where=norm > 0)
    nb = topo.neighbour
    other = np.where(nb[None, :, :, None] >= 0, face_n[:, np.maximum(nb, 0)], 0.0)
    edge_n = face_n[:, :, None] + other  # (B, F, 3, 3)
    # angle-weighted vertex pseudo-normals
    angles = np.empty(tri.shape[:3])
    for k in range(3):
        e1 = tri[:, :, (k + 1) % 3] - tri[:, :, k]
        e2 = tri[:, :, (k + 2) % 3] - tri[:, :, k]
        cosang = (e1 * e2).sum(-1) / np.maximum(np.linalg.norm(e1, axis=-1) * np.linalg.norm(e2, axis=-1), 1e-300)
        angles[:, :, k] = np.arccos(np.clip(cosang, -1.0, 1.0))
    Vt = v.shape[1]
    inc = coo_matrix((np.ones(f.size), (f.ravel(), np.arange(f.size))), shape=(Vt, f.size)).tocsr()
    contrib = (angles[..., None] * face_n[:, :, None, :]).reshape(B, -1, 3)  # (B, 3F, 3)
    vert_n = np.stack([inc @ contrib[b] for b in range(B)])
    S = topo.n_shells
    vol = np.einsum("bfi,bfi->bf", tri[:, :, 0], np.cross(tri[:, :, 1], tri[:, :, 2])) / 6.0
    vol_s = np.stack([np.bincount(topo.shell_of_face, weights=vol[b], minlength=S) for b in range(B)])
    orient = np.where(vol_s >= 0, 1.0, -1.0)
    box = np.empty((B, S, 2, 3))
    half = np.empty((B, S))
    vs = topo.shell_of_face
    for s in range(S):
        ids = np.unique(f[vs == s])
        p = v[:, ids]  # (B, n, 3)
        box[:, s, 0], box[:, s, 1] = p.min(axis=1), p.max(axis=1)
        c = p - p.mean(axis=1, keepdims=True)
        _, axes = np.linalg.eigh(np.einsum("bni,bnj->bij", c, c))
        proj = np.einsum("bni,bij->bnj", c, axes)
        half[:, s] = ((proj.max(axis=1) - proj.min(axis=1)) / 2).min(axis=1)
    centre = tri.mean(axis=2)
    r_max = np.linalg.norm(tri - centre[:, :, None], axis=-1).max(axis=(1, 2))
    return PosedSurface(topo=topo, tri=tri, face_n=face_n, edge_n=edge_n, vert_n=vert_n, orient=orient, box=box,
                        half_thickness=half, r_max=r_max, trees=[None] * B)


# -- exact point-triangle queries ------------------------------------------------------------------

def closest_on_triangles(p, a, b, c):
    """Closest points of triangles abc to p (all (n, 3)) -> (squared distance (n,), closest (n, 3), feature (n,)).

    feature: 0 face interior; 1, 2, 3 edges ab, bc, ca; 4, 5, 6 vertices a, b, c (Ericson's regions,
    vertices tested last so they win). Written on coordinate rows: numpy's sum(-1) over (n, 3) is slow."""
    P, A, B, C = (np.ascontiguousarray(np.asarray(x, dtype=np.float64).T) for x in (p, a, b, c))
    ab, ac, ap, bp, cp = B - A, C - A, P - A, P - B, P - C
    dot = lambda x, y: x[0] * y[0] + x[1] * y[1] + x[2] * y[2]
    d1, d2, d3, d4, d5, d6 = dot(ab, ap), dot(ac, ap), dot(ab, bp), dot(ac, bp), dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = P.shape[1]
    s = np.empty(n)  # closest = A + s ab + t ac
    t = np.empty(n)
    feature = np.zeros(n, dtype=np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        s[:] = vb / denom
        t[:] = vc / denom
        e_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        s[e_bc], t[e_bc] = 1 - w[e_bc], w[e_bc]
        feature[e_bc] = 2
        e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        w = d2 / (d2 - d6)
        s[e_ac], t[e_ac] = 0.0, w[e_ac]
        feature[e_ac] = 3
        e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        w = d1 / (d1 - d3)
        s[e_ab], t[e_ab] = w[e_ab], 0.0
        feature[e_ab] = 1
    for mask, ss, tt, code in (((d6 >= 0) & (d5 <= d6), 0.0, 1.0, 6), ((d3 >= 0) & (d4 <= d3), 1.0, 0.0, 5),
                               ((d1 <= 0) & (d2 <= 0), 0.0, 0.0, 4)):
        s[mask], t[mask] = ss, tt
        feature[mask] = code
    bad = ~np.isfinite(s) | ~np.isfinite(t)  # a degenerate triangle: fall back to its first vertex
    s[bad], t[bad] = 0.0, 0.0
    closest = A + ab * s + ac * t
    diff = P - closest
    return dot(diff, diff), closest.T, feature


def winding_number(points: np.ndarray, tri: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Generalized winding number of triangles tri (F, 3, 3) at points (N, 3) (Van Oosterom-Strackee)."""
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        a, b, c = (tri[None, :, k] - points[s:s + chunk, None] for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        num = np.einsum("nfi,nfi->nf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("nfi,nfi->nf", a, b) * lc
               + np.einsum("nfi,nfi->nf", b, c) * la + np.einsum("nfi,nfi->nf", c, a) * lb)
        out[s:s + chunk] = 2 * np.arctan2(num, den).sum(axis=1) / (4 * np.pi)
    return out


def _shell_query(surf: PosedSurface, b: int, s: int, q: np.ndarray, max_d: float):
    """Unsigned distance (clamped to max_d) of q (n, 3) to shell s in pose b, with the closest face and feature.

    -> u (n,), face (n,) int (-1 where far), feature (n,), closest (n, 3)."""
    tree = surf.tree(b)
    tri = surf.tri[b]
    n = len(q)
    qo = q.copy()
    qo[:, 0] += SHELL_OFFSET * s
    r = surf.r_max[b]
    k = min(_K, tree.n)
    ub = max_d + r + 1e-9 if np.isfinite(max_d) else np.inf
    dist, idx = tree.query(qo, k=k, distance_upper_bound=ub)
    dist, idx = dist.reshape(n, k), idx.reshape(n, k)
    found = idx < tree.n
    u2 = np.full((n, k), np.inf)
    feat = np.zeros((n, k), dtype=np.int8)
    clo = np.zeros((n, k, 3))
    pi, ki = np.nonzero(found)
    fi = idx[pi, ki]
    sq, cl, fe = closest_on_triangles(q[pi], tri[fi, 0], tri[fi, 1], tri[fi, 2])
    u2[pi, ki], feat[pi, ki], clo[pi, ki] = sq, fe, cl
    best = np.argmin(u2, axis=1)
    rows = np.arange(n)
    u = np.sqrt(u2[rows, best])
    face = np.where(found[rows, best], idx[rows, best], -1)
    feature = feat[rows, best]
    closest = clo[rows, best]
    lower = dist[:, -1] - r - 1e-12  # every triangle not among the k is at least this far
    certified = (u <= lower) | (lower >= max_d)
    todo = np.nonzero(~certified)[0]
    if len(todo):
        radius = np.minimum(u[todo], max_d) + r + 1e-9
        lists = tree.query_ball_point(qo[todo], radius)
        lens = np.array([len(x) for x in lists])
        if lens.sum():
            pts = np.repeat(np.arange(len(todo)), lens)
            fi = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists if len(x)])
            sq, cl, fe = closest_on_triangles(q[todo[pts]], tri[fi, 0], tri[fi, 1], tri[fi, 2])
            order = np.lexsort((sq, pts))
            first = order[np.r_[True, pts[order][1:] != pts[order][:-1]]]
            sel = todo[pts[first]]
            better = sq[first] < u[sel] ** 2
            sel, first = sel[better], first[better]
            u[sel] = np.sqrt(sq[first])
            face[sel], feature[sel], closest[sel] = fi[first], fe[first], cl[first]
    return np.minimum(u, max_d), np.where(u <= max_d, face, -1), feature, closest


def _pseudo_normal(surf: PosedSurface, b: int, face, feature):
    f = surf.topo.faces[face]
    n = surf.face_n[b, face].copy()
    e = (feature >= 1) & (feature <= 3)
    n[e] = surf.edge_n[b, face[e], feature[e] - 1]
    v = feature >= 4
    n[v] = surf.vert_n[b, f[v, feature[v] - 4]]
    return n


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
    u, face, feature, closest = _shell_query(surf, b, s, q, max_d)
    sign = np.ones(len(q))
    near = face >= 0
    if not surf.topo.watertight[s]:
        inside = _winding_inside(surf, b, s, q, near | ~_certainly_outside(surf, b, s, max_d, len(q)))
        return np.where(inside, -u, u)
    if near.any():
        n = _pseudo_normal(surf, b, face[near], feature[near])
        dot = ((q[near] - closest[near]) * n).sum(-1) * surf.orient[b, s]
        sign[near] = np.where(dot < 0, -1.0, 1.0)
    far = np.nonzero(~near)[0]
    if len(far) and surf.half_thickness[b, s] > max_d:
        # a thick shell: an exact query without band decides the side of the far points
        u2, face2, feature2, closest2 = _shell_query(surf, b, s, q[far], np.inf)
        n = _pseudo_normal(surf, b, face2, feature2)
        dot = ((q[far] - closest2) * n).sum(-1) * surf.orient[b, s]
        sign[far] = np.where(dot < 0, -1.0, 1.0)
    return sign * u


def _certainly_outside(surf, b, s, max_d, n):
    if surf.half_thickness[b, s] <= max_d:
        return np.ones(n, dtype=bool)
    return np.zeros(n, dtype=bool)


def _winding_inside(surf, b, s, q, ask):
    inside = np.zeros(len(q), dtype=bool)
    ids = np.nonzero(ask)[0]
    if len(ids):
        tri = surf.tri[b, surf.topo.shell_of_face == s]
        inside[ids] = np.abs(winding_number(q[ids], tri)) > 0.5
    return inside
