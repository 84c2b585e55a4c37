"""Prepared triangle surfaces: exact, band-limited signed distance of many points to a union of closed shells.

Why a module of its own: contact labels ask, per frame, for the signed distance of thousands of points
to hands and object parts, exactly near the surface and cheaply far from it. The pieces:

* `SurfaceTopology` (articap.geometry.topology; faces only, prepared once): consistent winding, fan caps
  over boundary loops, shells, a watertight flag per shell. Outward orientation is decided per pose from
  each shell's signed volume, so faces that all point inward (or a whole inverted component) still give
  the right sign.
* `posed_surface(topology, vertices)` (per pose; a rigid part is posed once in its canonical frame and
  queried there): vertices with the cap centres, each shell's outward orientation, bounding box and half
  thickness, the faces grouped per shell into clusters of <= 16 (median splits of the first pose's face
  centroids; the grouping is kept for every pose, and a deforming model's for every later call; only the
  bounds are recomputed: spheres and boxes of faces and clusters, and of runs of 16 clusters), and for a
  rigid watertight shell its pseudo-normals.
* `signed_distance(surface, points, frames, max_distance)` and `signed_distance_blocks`: one compiled
  kernel (articap.geometry.surface_kernels) per call. Per pose it bounds every face (sphere, plane), every
  cluster (sphere and box) and every run of 16 clusters (sphere). The points come in compact groups of
  <= 16 (`point_groups`): a group outside every shell's box grown by max_distance is skipped whole (its
  points keep the defaults: +max_distance, outside), so a far group costs one box test per shell; else the
  clusters that can come within max_distance of its sphere are listed once, runs first. Each point of the
  group bounds those clusters in one vectorised pass (the larger of the sphere's and the box's bound),
  visits the lowest first and then every other whose bound can still beat its best distance; in a cluster
  it bounds all faces in one pass (a face lies in its plane within its sphere's disc: sqrt(h^2 + max(l -
  r, 0)^2) for plane distance h, in-plane distance l to the centroid, radius r) and takes the exact
  point-triangle distance (Ericson's Voronoi-region walk) first of the face with the lowest bound, then of
  every face whose bound can still beat it. Only the points of searched groups are reset, inside-tested
  and reduced per block. The sign:
  - a rigid, watertight shell posed once: the closest feature's angle-weighted pseudo-normal (Baerentzen &
    Aanaes 2005; exact on a surface that does not cross itself);
  - a posed hand (deforming) or several poses of a watertight shell: the winding number, as the signed
    count of crossings of the ray from the point along +z (exact on a closed shell, which every capped shell
    is; a face's edges are evaluated with the lower vertex id first and a point on a projected edge is
    taken as nudged by a fixed infinitesimal, so adjacent faces never both count or both miss it). A posed
    hand's skin can fold into itself at a bent joint, so that a point inside a finger is covered twice:
    there a pseudo-normal says "outside" and the winding number (2) says inside;
  - a shell that is not watertight: the generalized winding number, solid angles summed over its faces
    (slow, as the warning says), inside where > 1/2.

Union of shells: the signed distance to the union is taken as the minimum over shells of each shell's
signed distance. Outside every shell that is the exact distance to the union's surface; inside, it is
minus the depth in the shell the point is deepest in (the true depth in a union of overlapping shells
can only be larger). A point is inside when it is inside ANY shell.

Band limit: distances are exact where |d| <= max_distance and clamped to +-max_distance beyond. Far
points still get a sign: outside the shell's box grown by max_distance they are outside; otherwise
a shell no thicker than 2 max_distance along one of its principal axes has no interior point farther
than max_distance from its surface (a line through an interior point leaves the shell on both sides
within the extent), so a far point is outside; failing that, the winding number decides.

A shell that is not watertight after capping (a non-manifold edge, a loop that cannot be capped) is
flagged in `SurfaceTopology.watertight`, so the caller can say which mesh it is; the winding number
still gives a sensible inside for a small hole.

Arguments are converted and their shapes checked here (a ValueError names the argument), never in the
kernels. The kernels are compiled on first use (numba, cache=True: once per machine, kept in __pycache__).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.geometry import surface_kernels as kern
from articap.geometry.checks import checked
from articap.geometry.surface_kernels import LEAF, PSEUDO, RAY, SOLID
from articap.geometry.topology import SurfaceTopology


@dataclass(eq=False)
class PosedSurface:
    """One surface in B poses (B = 1 for a rigid part queried in its canonical frame).

    verts (B, Vt, 3) vertices with the cap centres; orient (B, S) +1 / -1 (outward when the shell's signed
    volume is positive); box (B, S, 2, 3); half_thickness (B, S): half the shell's smallest extent along its
    principal axes (no interior point is farther than this from its surface); mode (S,) PSEUDO / RAY / SOLID;
    clusters: faces grouped by shell into spatially compact clusters of <= LEAF faces (cl_faces, cl_start,
    cl_shell), fixed for all poses; normals (pseudo-normal shells only): unit face normals (B, F, 3), edge
    pseudo-normals per face edge (B, F, 3, 3), vertex pseudo-normals (B, Vt, 3), in the topology's winding.
    """

    topo: SurfaceTopology
    verts: np.ndarray
    orient: np.ndarray
    box: np.ndarray
    half_thickness: np.ndarray
    mode: np.ndarray
    cl_faces: np.ndarray
    cl_start: np.ndarray
    cl_shell: np.ndarray
    normals: tuple
    deforming: bool = False   # a posed model whose skin may fold into itself: sign by winding number


def posed_surface(topo: SurfaceTopology, vertices: np.ndarray, *, deforming: bool = False) -> PosedSurface:
    """vertices (V, 3) or (B, V, 3) metres (input vertices, caps are added here) -> PosedSurface.

    deforming : the poses of a skinned model (a hand), whose surface may cross itself: see the module docstring."""
    nv = topo.n_vertices
    v = checked(vertices, "vertices", (nv, 3), ("B", nv, 3))
    if v.ndim == 2:
        v = v[None]
    if len(v) == 0:
        raise ValueError(f"Expected `vertices` to hold at least one pose, got {v.shape}")
    # a read-only input (a model's template) is copied: the kernels see one array type, compiled once
    v = np.require(topo.with_caps(v), np.float64, ("C", "W"))
    B = len(v)
    f = topo.faces
    S = topo.n_shells
    orient, box, half = kern.pose_props(kern.Mesh(v, f), topo.shell_of_face, *_shell_vertices(topo))
    # a rigid, watertight shell posed once: the pseudo-normal; a deforming or multi-pose one: the winding
    # number by ray crossings (exact on a closed shell); an open one: the winding number by solid angles
    mode = np.where(~topo.watertight, SOLID, RAY if (deforming or B > 1) else PSEUDO).astype(np.int64)
    # a deforming model keeps the clusters of the first pose it was posed in (any grouping gives the same
    # exact distances; skinning keeps a cluster compact), so the next chunks of frames skip the splits
    clusters = topo.__dict__.get("_deforming_clusters") if deforming else None
    if clusters is None:
        clusters = _face_clusters(v[0][f].mean(axis=1), topo.shell_of_face, S)
        if deforming:
            object.__setattr__(topo, "_deforming_clusters", clusters)
    cl_faces, cl_start, cl_shell = clusters
    normals = _pseudo_normals(v, f) if (mode == PSEUDO).any() else \
        (np.zeros((B, 0, 3)), np.zeros((B, 0, 3, 3)), np.zeros((B, 0, 3)))
    return PosedSurface(topo=topo, verts=v, orient=orient, box=box, half_thickness=half, mode=mode,
                        cl_faces=cl_faces, cl_start=cl_start, cl_shell=cl_shell, normals=normals,
                        deforming=deforming)


def _shell_vertices(topo):
    """(vertex ids of every shell concatenated, starts (S + 1,)), cap centres included; cached on the topology."""
    hit = topo.__dict__.get("_shell_vertices")
    if hit is None:
        ids = [np.unique(topo.faces[topo.shell_of_face == s]) for s in range(topo.n_shells)]
        hit = (np.concatenate(ids).astype(np.int64), np.cumsum([0] + [len(i) for i in ids]).astype(np.int64))
        object.__setattr__(topo, "_shell_vertices", hit)
    return hit


def _face_clusters(centroid, shell_of_face, S):
    """Faces of each shell split at the median along the widest axis of their centroids, down to <= LEAF."""
    faces, starts, shells = [], [0], []
    for s in range(S):
        ids = np.nonzero(shell_of_face == s)[0]
        order, cuts = _median_split(centroid[ids], LEAF)
        faces.append(ids[order])
        starts.extend((starts[-1] + cuts[1:]).tolist())
        shells.extend([s] * (len(cuts) - 1))
    return (np.concatenate(faces).astype(np.int64), np.array(starts, dtype=np.int64),
            np.array(shells, dtype=np.int64))


def _median_split(points, leaf):
    """-> (order, cuts): points[order] in runs cuts[k]:cuts[k+1] of <= leaf spatially compact points."""
    order = np.arange(len(points))
    runs = [(0, len(points))]
    done = []
    while runs:
        lo, hi = runs.pop()
        if hi - lo <= leaf:
            done.append(lo)
            continue
        p = points[order[lo:hi]]
        axis = int(np.argmax(p.max(axis=0) - p.min(axis=0)))
        mid = (hi - lo) // 2
        part = np.argpartition(p[:, axis], mid)
        order[lo:hi] = order[lo:hi][part]
        runs.append((lo, lo + mid))
        runs.append((lo + mid, hi))
    return order, np.array(sorted(done) + [len(points)], dtype=np.int64)


def _pseudo_normals(v, f):
    """Angle-weighted pseudo-normals (Baerentzen & Aanaes 2005) in the faces' winding: unit face normals
    (B, F, 3), each face edge's (B, F, 3, 3) (the sum of its two faces'), each vertex's (B, Vt, 3)."""
    tri = v[:, f]  # (B, F, 3, 3)
    n = np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
    ln = np.linalg.norm(n, axis=-1, keepdims=True)
    fn = np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)
    he = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, inv = np.unique(he, axis=0, return_inverse=True)
    inv = inv.ravel()
    B, F = fn.shape[:2]
    en = np.zeros((B, inv.max() + 1, 3))
    for k in range(B):
        np.add.at(en[k], inv, np.repeat(fn[k], 3, axis=0))
    en = en[:, inv].reshape(B, F, 3, 3)
    vn = np.zeros((B, v.shape[1], 3))
    for k in range(3):
        e1 = tri[:, :, (k + 1) % 3] - tri[:, :, k]
        e2 = tri[:, :, (k + 2) % 3] - tri[:, :, k]
        cosang = np.einsum("bfi,bfi->bf", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=-1) * np.linalg.norm(e2, axis=-1), 1e-300)
        ang = np.arccos(np.clip(cosang, -1.0, 1.0))
        for j in range(B):
            np.add.at(vn[j], f[:, k], ang[j, :, None] * fn[j])
    return np.ascontiguousarray(fn), np.ascontiguousarray(en), np.ascontiguousarray(vn)


def point_groups(points: np.ndarray, leaf: int = LEAF) -> tuple[np.ndarray, np.ndarray]:
    """A fixed partition of a mesh's vertices (M, 3) into spatially compact groups of <= leaf (median splits)
    -> (perm, starts): group k is points[perm[starts[k]:starts[k + 1]]]. The kernel culls a group at once
    by its bounding sphere (a far group of 16 part vertices costs one test per cluster of faces)."""
    if leaf < 1:
        raise ValueError(f"`leaf` must be >= 1, got {leaf}")
    order, cuts = _median_split(checked(points, "points", ("M", 3)), leaf)
    return order.astype(np.int64), cuts


def signed_distance(surf: PosedSurface, points: np.ndarray, frames: np.ndarray | None, max_distance: float,
                    *, detail: bool = False):
    """Signed distance (N,) of points (N, 3) to the union of the surface's shells in pose frames[i] (None: pose 0).

    Negative inside. Exact where |d| <= max_distance, +-max_distance beyond. With detail=True also
    returns the per-shell signed distances (N, S)."""
    q = checked(points, "points", ("N", 3))
    N = len(q)
    fr = _frames(surf, frames, N)
    order = np.arange(N) if N < 2 or (fr[1:] >= fr[:-1]).all() else np.argsort(fr, kind="stable")
    single = (np.zeros(1, dtype=np.int64), np.array([0, 1], dtype=np.int64))   # each point its own group
    d, per, _ = _run(surf, q[order][:, None], fr[order], max_distance, single)
    out, per_out = np.empty(N), np.empty((N, per.shape[2]))
    out[order], per_out[order] = d[:, 0], per[:, 0]
    return (out, per_out) if detail else out


def signed_distance_blocks(surf: PosedSurface, points: np.ndarray, frames: np.ndarray | None, max_distance: float,
                           groups: tuple[np.ndarray, np.ndarray]):
    """points (n, M, 3): block i against pose frames[i] (None: pose 0 for every block; else non-decreasing);
    groups = point_groups of the M points (any pose of them: only the partition is used).
    -> (d (n, M), reach (n, M): the distance to the union's surface, i.e. the smallest |per-shell distance|).
    The per-shell distances are not all computed: over the winding-signed shells one bound is shared, and a
    shell's own depth is searched only where the point is inside it (the union needs nothing more)."""
    points = checked(points, "points", ("n", "M", 3))
    fr = _frames(surf, frames, len(points))
    d, _, reach = _run(surf, points, fr, max_distance, _groups(groups, points.shape[1]), union=True)
    return d, reach


def _frames(surf, frames, n):
    """The pose index of each of n points or blocks, checked: (n,) ints in [0, B)."""
    if frames is None:
        return np.zeros(n, dtype=np.int64)
    fr = checked(frames, "frames", (n,), dtype=np.int64)
    B = len(surf.verts)
    if n and (fr.min() < 0 or fr.max() >= B):
        raise ValueError(f"`frames` must be pose indices in [0, {B}), got {fr.min()}..{fr.max()}")
    return fr


def _groups(groups, M):
    """point_groups of M points, checked: perm (M,) a permutation's range, starts rising from 0 to M."""
    perm, starts = groups
    perm = checked(perm, "groups[0]", (M,), dtype=np.int64)
    starts = checked(starts, "groups[1]", ("G",), dtype=np.int64)
    if M and (perm.min() < 0 or perm.max() >= M):
        raise ValueError(f"`groups[0]` must index the {M} points, got {perm.min()}..{perm.max()}")
    if len(starts) == 0 or starts[0] != 0 or starts[-1] != M or (np.diff(starts) < 0).any():
        raise ValueError(f"`groups[1]` must rise from 0 to {M}, got {starts}")
    return perm, starts


def _run(surf, q, pose, max_distance, groups, union=False):
    max_distance = float(max_distance)
    if not max_distance > 0:
        raise ValueError(f"`max_distance` must be > 0, got {max_distance}")
    perm, starts = groups
    surface = kern.Surface(kern.Mesh(surf.verts, surf.topo.faces),
                           kern.Clusters(surf.cl_faces, surf.cl_start, surf.cl_shell),
                           kern.Shells(surf.box, surf.half_thickness, surf.orient, surf.mode), kern.Normals(*surf.normals))
    queries = kern.Queries(np.ascontiguousarray(q, dtype=np.float64), np.ascontiguousarray(pose, dtype=np.int64),
                           np.ascontiguousarray(perm, dtype=np.int64), np.ascontiguousarray(starts, dtype=np.int64))
    return kern.signed_kernel(surface, queries, float(max_distance), union)
