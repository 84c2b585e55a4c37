"""The compiled kernels of articap.geometry.surfaces (numba; cache=True: compiled on first use, once per
machine, kept in __pycache__; nogil=True: the callers' threads run them in parallel).

They take arrays as they are, without checks: articap.geometry.surfaces shapes and checks its arguments
and calls them. All of them live in this one module because numba's cache checks only the source file of
the function it loads: a kernel and the helpers compiled into it must change together.

The arrays travel in a few named groups (namedtuples: numba passes one as a single argument and reads its
fields by name, with no copy):

* `Surface(mesh, clusters, shells, normals)`, a posed surface (articap.geometry.surfaces.PosedSurface):
  - `Mesh(verts, faces)`: verts (B, Vt, 3) float metres, one row per pose, cap centres included; faces
    (F, 3) int;
  - `Clusters(faces, start, shell)`: the faces grouped per shell into spatially compact clusters of
    <= LEAF, the same in every pose: faces (F,) int, the face ids in cluster order; start (K + 1,) int,
    cluster k is faces[start[k]:start[k + 1]]; shell (K,) int, each cluster's shell;
  - `Shells(box, half, orient, mode)`: box (B, S, 2, 3) float [lo, hi]; half (B, S) float, half the
    shell's smallest extent along its principal axes (no interior point is farther from its surface);
    orient (B, S) float, +1 / -1 (+1 when the faces' winding points out); mode (S,) int, PSEUDO / RAY /
    SOLID, how a point's side of the shell is decided;
  - `Normals(face, edge, vertex)` (PSEUDO shells only, else empty): unit face normals (B, F, 3), edge
    pseudo-normals per face edge (B, F, 3, 3), vertex pseudo-normals (B, Vt, 3), in the faces' winding;
* `Queries(points, pose, perm, starts)`: points (n, M, 3) float, n blocks of M points; pose (n,) int,
  the pose of each block (non-decreasing); perm (M,) and starts (G + 1,) int, the groups the points are
  culled in: group g is perm[starts[g]:starts[g + 1]] (articap.geometry.surfaces.point_groups).

Inside `signed_kernel`, per pose: `Bounds` (faces' spheres and planes, clusters' spheres and boxes, runs'
spheres, shells' boxes grown by the band); per block: `Block` (its points and outputs); per point:
`Candidates` (the clusters that can come within the band) and `Nearest` (each shell's nearest face).
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

LEAF = 16       # faces per cluster: the distance kernel's bounding spheres
SUPER = 16      # clusters per run bounded together (the kernel's first cull of a group of points)
PSEUDO, RAY, SOLID = 0, 1, 2   # how a shell's side is decided (see articap.geometry.surfaces)
# where a point's closest point lies on a triangle (_closest_on_triangle): inside the face; on edge k (from
# corner k to corner k + 1), EDGE + k; at corner k, CORNER + k
FACE, EDGE, CORNER = 0, 1, 4

Surface = namedtuple("Surface", ["mesh", "clusters", "shells", "normals"])
Mesh = namedtuple("Mesh", ["verts", "faces"])
Clusters = namedtuple("Clusters", ["faces", "start", "shell"])
Shells = namedtuple("Shells", ["box", "half", "orient", "mode"])
Normals = namedtuple("Normals", ["face", "edge", "vertex"])
Queries = namedtuple("Queries", ["points", "pose", "perm", "starts"])
# One pose's bounds (_pose_bounds, _run_bounds, _grown_boxes). face (8, F), per face position v (face
# Clusters.faces[v]): bounding sphere centre x, y, z and radius, unit normal x, y, z, plane offset;
# cluster (10, K): bounding sphere centre x, y, z and radius, box lo x, y, z, hi x, y, z; run (4, runs):
# the sphere of each run of SUPER clusters; lo, hi (S, 3): each shell's box grown by the band.
Bounds = namedtuple("Bounds", ["face", "cluster", "run", "lo", "hi"])
# One block of points and what the kernel writes for it: points (M, 3); out (M, S) signed distance per
# shell; need (M, S) bool, the winding number must decide the side; near (M,) int, the winding-signed
# shell holding the union's distance (-1: none within the band); touched (M,) int, the points searched.
Block = namedtuple("Block", ["points", "out", "need", "near", "touched"])
# Scratch of the cluster lists: group (K,) int and group_bounds (10, K), the clusters (and their rows of
# Bounds.cluster) that can come within the band of a group's sphere; lower (K,) a point's lower bound of
# each; ids (K,) int and ids_lower (K,), those within the band; face_lower (LEAF,), a cluster's faces'.
Candidates = namedtuple("Candidates", ["group", "group_bounds", "lower", "ids", "ids_lower", "face_lower"])
# Each shell's nearest face to the current point: dist (S,) (the band where none is nearer), face (S,)
# int (-1: none), region (S,) int (FACE, EDGE + k, CORNER + k), point (S, 3) its closest point.
Nearest = namedtuple("Nearest", ["dist", "face", "region", "point"])
# A shell's faces bucketed by their xy boxes for the ray crossings (_ray_grid): the grid's lower corner,
# cell side, cells along x and y, and the faces of cell (i, j) at items[start[i ny + j]:start[i ny + j + 1]].
RayGrid = namedtuple("RayGrid", ["lx", "ly", "cell", "nx", "ny", "start", "items"])


@njit(cache=True, nogil=True)
def pose_props(mesh, shell_of_face, shell_vertices, shell_start):
    """Per pose and shell: orientation (+1 when the signed volume is >= 0), box, half the extent along the
    thinnest principal axis -> (orient (B, S), box (B, S, 2, 3), half (B, S)).

    shell_of_face (F,) int; shell s's vertices (caps included) are shell_vertices[shell_start[s]:shell_start[s + 1]]."""
    v, F = mesh.verts, mesh.faces
    S = len(shell_start) - 1
    B = v.shape[0]
    orient = np.empty((B, S))
    box = np.empty((B, S, 2, 3))
    half = np.empty((B, S))
    vol = np.zeros(S)
    for b in range(B):
        vol[:] = 0.0
        for f in range(len(F)):
            a, bb, c = F[f, 0], F[f, 1], F[f, 2]
            vol[shell_of_face[f]] += (v[b, a, 0] * (v[b, bb, 1] * v[b, c, 2] - v[b, bb, 2] * v[b, c, 1])
                                      + v[b, a, 1] * (v[b, bb, 2] * v[b, c, 0] - v[b, bb, 0] * v[b, c, 2])
                                      + v[b, a, 2] * (v[b, bb, 0] * v[b, c, 1] - v[b, bb, 1] * v[b, c, 0]))
        for s in range(S):
            orient[b, s] = 1.0 if vol[s] >= 0 else -1.0
            ids = shell_vertices[shell_start[s]:shell_start[s + 1]]
            m = len(ids)
            mean = np.zeros(3)
            for a in range(3):
                box[b, s, 0, a] = np.inf
                box[b, s, 1, a] = -np.inf
            for k in ids:
                for a in range(3):
                    x = v[b, k, a]
                    mean[a] += x
                    box[b, s, 0, a] = min(box[b, s, 0, a], x)
                    box[b, s, 1, a] = max(box[b, s, 1, a], x)
            mean /= m
            cov = np.zeros((3, 3))
            for k in ids:
                for a in range(3):
                    for c in range(3):
                        cov[a, c] += (v[b, k, a] - mean[a]) * (v[b, k, c] - mean[c])
            _, axes = np.linalg.eigh(cov)
            best = np.inf
            for c in range(3):
                lo, hi = np.inf, -np.inf
                for k in ids:
                    x = ((v[b, k, 0] - mean[0]) * axes[0, c] + (v[b, k, 1] - mean[1]) * axes[1, c]
                         + (v[b, k, 2] - mean[2]) * axes[2, c])
                    lo, hi = min(lo, x), max(hi, x)
                best = min(best, (hi - lo) / 2)
            half[b, s] = best
    return orient, box, half


# -- the signed distance kernel --------------------------------------------------------------------------
# Where the helpers are cut: numba counts a reference to every array a call is handed (for a group, to
# every array in it) and drops the counting only where the optimiser sees it is not needed, which it often
# does not across a helper's branches. So what runs per point stays in one loop, _search_block (compiled
# into signed_kernel: inline="always"), calling only small helpers of a few arrays (_in_box compares
# without branching for that reason); per pose, per block or per shell, a helper may take whole groups.

@njit(cache=True, nogil=True)
def signed_kernel(surface, queries, max_d, union):
    """Signed distances of the blocks of points to each shell of the surface, clamped to +-max_d (see
    articap.geometry.surfaces). Block i is in pose queries.pose[i]; its points are culled group by group.

    union : only the union's distance is wanted: over the winding-signed shells one bound is shared, and a
        shell's own depth is searched only where the point is inside it; else every shell's own distance.
    -> (d (n, M): the minimum over shells, per shell (n, M, S) (a scratch (1, M, S) when union),
        reach (n, M): the smallest |per-shell distance|)."""
    Q = queries.points
    n, M = Q.shape[0], Q.shape[1]
    S = surface.shells.orient.shape[1]
    K = len(surface.clusters.start) - 1
    out = np.full((1 if union else n, M, S), max_d)   # per shell: only when asked (n x M x S is large)
    dmin = np.empty((n, M))
    dabs = np.empty((n, M))
    need = np.zeros((M, S), dtype=np.bool_)
    near = np.full(M, -1, dtype=np.int64)
    touched = np.empty(M, dtype=np.int64)
    nt = 0   # how many points of the current block were searched (touched[:nt])
    bounds = Bounds(np.empty((8, len(surface.mesh.faces))), np.empty((10, K)),
                    np.empty((4, (K + SUPER - 1) // SUPER)), np.empty((S, 3)), np.empty((S, 3)))
    cand = Candidates(np.empty(K, dtype=np.int64), np.empty((10, K)), np.empty(K), np.empty(K, dtype=np.int64),
                      np.empty(K), np.empty(LEAF))
    nearest = Nearest(np.empty(S), np.empty(S, dtype=np.int64), np.empty(S, dtype=np.int64), np.empty((S, 3)))
    shell_faces, shell_start = _shell_faces(surface.clusters, S)
    # each shell's ray grid, kept while the pose stays (a rigid part: every block in pose 0)
    grids = [_ray_grid(surface.mesh, queries.pose[0] if n else 0, shell_faces[shell_start[s]:shell_start[s] + 1])
             for s in range(S)]
    grid_pose = np.full(S, -1, dtype=np.int64)
    last = -1
    for i in range(n):
        b = queries.pose[i]
        block = Block(Q[i], out[0 if union else i], need, near, touched)
        _reset(block, nt, max_d)   # only the points the last block touched differ from the defaults
        if b != last:
            _pose_bounds(surface.mesh, b, surface.clusters, bounds)
            _run_bounds(bounds)
            _grown_boxes(surface.shells, b, max_d, bounds)
            last = b
        nt = _search_block(surface, bounds, cand, nearest, block, b, queries.perm, queries.starts, max_d, union)
        # the side where the pseudo-normal cannot tell: winding numbers
        for s in range(S):
            if not _any_need(block, nt, s):
                continue
            faces = shell_faces[shell_start[s]:shell_start[s + 1]]
            if surface.shells.mode[s] != SOLID and grid_pose[s] != b:
                grids[s] = _ray_grid(surface.mesh, b, faces)
                grid_pose[s] = b
            _mark_inside(surface, bounds, cand.face_lower, block, nt, b, s, faces, grids[s], max_d, union)
        _reduce(block, nt, max_d, dmin[i], dabs[i])
    return dmin, out, dabs


@njit(cache=True, nogil=True, inline="always")   # compiled as part of signed_kernel
def _search_block(surface, bounds, cand, nearest, block, b, perm, starts, max_d, union):
    """The block's groups of points perm[starts[g]:starts[g + 1]], each culled as a whole, then its points
    searched one by one: their distances into block.out, block.need set where a winding number must
    decide, block.near, and block.touched listing them -> how many.

    The search of a point stays in this loop, not in helpers of its own: per point, counting the references
    to the arrays handed to them would take a large part of the search's time (see the note above)."""
    V, F = surface.mesh.verts, surface.mesh.faces
    cl_faces, cl_start, cl_shell = surface.clusters.faces, surface.clusters.start, surface.clusters.shell
    box, half, orient, mode = surface.shells.box, surface.shells.half, surface.shells.orient, surface.shells.mode
    fn, en, vn = surface.normals
    fb, cb, sb, lo, hi = bounds
    gcand, gc, glb, cand_ids, cand_lb, flb = cand
    best, bface, breg, bcp = nearest
    q, o, need, near, touched = block
    S = o.shape[1]
    nt = 0
    for g in range(len(starts) - 1):
        if starts[g + 1] == starts[g]:
            continue
        # the group's box against each shell's box grown by max_d (most groups far from a hand miss all)
        near_box, far_need = _group_meets_shells(lo, hi, half, b, max_d, _point_box(q, perm, starts[g], starts[g + 1]))
        if not near_box:
            continue   # every point farther than max_d from every shell, and outside: the defaults hold
        # the group's bounding sphere, and the clusters that can come within max_d of it
        gx, gy, gz, rho = _point_sphere(q, perm, starts[g], starts[g + 1])
        ng = _group_clusters(sb, cb, gcand, gc, gx, gy, gz, rho, max_d)
        if ng == 0 and not far_need:
            continue   # every point farther than max_d from every shell, and outside: the defaults hold
        for uu in range(starts[g], starts[g + 1]):
            p = perm[uu]
            touched[nt] = p
            nt += 1
            px, py, pz = q[p, 0], q[p, 1], q[p, 2]
            # 1. the candidate clusters: the group's, bounded for this point (the larger of the bounds of a
            # cluster's sphere and its box; vectorised), those within max_d kept, the lowest first
            for u in range(ng):
                d = np.sqrt((px - gc[0, u]) ** 2 + (py - gc[1, u]) ** 2 + (pz - gc[2, u]) ** 2)
                e0 = max(gc[4, u] - px, 0.0, px - gc[7, u])
                e1 = max(gc[5, u] - py, 0.0, py - gc[8, u])
                e2 = max(gc[6, u] - pz, 0.0, pz - gc[9, u])
                glb[u] = max(d - gc[3, u], np.sqrt(e0 * e0 + e1 * e1 + e2 * e2))
            nc = 0
            kfirst = 0   # the cluster with the lowest bound first: it sets a tight bound for the rest
            for u in range(ng):
                if glb[u] <= max_d:
                    cand_ids[nc] = gcand[u]
                    cand_lb[nc] = glb[u]
                    if cand_lb[nc] < cand_lb[kfirst]:
                        kfirst = nc
                    nc += 1
            # 2. each shell's nearest face within max_d; with union, the winding-signed shells share one
            # bound, ball (the nearest of them, shell sball, is exact)
            for s in range(S):
                best[s] = max_d
                bface[s] = -1
            ball = max_d
            sball = -1
            for vv in range(nc):
                u = _lowest_first(vv, kfirst)
                k = cand_ids[u]
                s = cl_shell[k]
                shared = union and mode[s] != PSEUDO
                if cand_lb[u] > (ball if shared else best[s]):
                    continue
                # the cluster's faces bounded in one pass; the exact distance first of the face with the
                # lowest bound (usually the nearest: it sets a tight bound), then of every face whose bound
                # can still beat the best
                a0 = cl_start[k]
                nf = cl_start[k + 1] - a0
                _face_bounds(fb, a0, cl_start[k + 1], px, py, pz, flb)
                first = 0
                for j in range(1, nf):
                    if flb[j] < flb[first]:
                        first = j
                for jj in range(nf):
                    j = _lowest_first(jj, first)
                    bs = ball if shared else best[s]
                    if flb[j] > bs:
                        continue
                    f = cl_faces[a0 + j]
                    d2, cx, cy, cz, reg = _closest_on_triangle(V, b, F[f, 0], F[f, 1], F[f, 2], px, py, pz)
                    d = np.sqrt(d2)
                    if d < bs or (d == bs and bface[s] < 0):
                        best[s] = d
                        bface[s] = f
                        breg[s] = reg
                        bcp[s, 0], bcp[s, 1], bcp[s, 2] = cx, cy, cz
                        if shared:
                            ball = d
                            sball = s
            near[p] = sball
            # 3. the distance to each shell, signed where the pseudo-normal tells; need where a winding
            # number must decide
            for s in range(S):
                if union and mode[s] != PSEUDO:
                    # the nearest winding-signed shell holds the union's distance; a shell whose box holds
                    # the point is tested for inside (its own depth is searched only then), unless the
                    # point is farther from every shell than this one's interior reaches (half its thickness)
                    o[p, s] = ball if s == sball else max_d
                    need[p, s] = ball <= half[b, s] and _in_box(box, b, s, px, py, pz)
                elif bface[s] >= 0:
                    if mode[s] == PSEUDO:   # the pseudo-normal of the nearest feature: face, edge or corner
                        f = bface[s]
                        r = breg[s]
                        if r == FACE:
                            nx_, ny_, nz_ = fn[b, f, 0], fn[b, f, 1], fn[b, f, 2]
                        elif r < CORNER:
                            nx_, ny_, nz_ = en[b, f, r - EDGE, 0], en[b, f, r - EDGE, 1], en[b, f, r - EDGE, 2]
                        else:
                            w = F[f, r - CORNER]
                            nx_, ny_, nz_ = vn[b, w, 0], vn[b, w, 1], vn[b, w, 2]
                        dot = (px - bcp[s, 0]) * nx_ + (py - bcp[s, 1]) * ny_ + (pz - bcp[s, 2]) * nz_
                        o[p, s] = -best[s] if dot * orient[b, s] < 0.0 else best[s]
                    else:
                        o[p, s] = best[s]
                        need[p, s] = True
                elif half[b, s] > max_d and _in_box(box, b, s, px, py, pz):
                    need[p, s] = True   # farther than max_d inside the box of a shell too thick to tell
    return nt


@njit(cache=True, nogil=True)
def _shell_faces(clusters, S):
    """The faces of each shell, contiguous (the winding numbers' input) -> (faces (F,), start (S + 1,))."""
    cl_faces, cl_start, cl_shell = clusters
    K = len(cl_start) - 1
    count = np.zeros(S + 1, dtype=np.int64)
    for k in range(K):
        count[cl_shell[k] + 1] += cl_start[k + 1] - cl_start[k]
    start = np.cumsum(count)
    faces = np.empty(len(cl_faces), dtype=np.int64)
    fill = start[:-1].copy()
    for k in range(K):
        s = cl_shell[k]
        for t in range(cl_start[k], cl_start[k + 1]):
            faces[fill[s]] = cl_faces[t]
            fill[s] += 1
    return faces, start


@njit(cache=True, nogil=True)
def _reset(block, nt, max_d):
    """The defaults (max_d, no winding number needed) back on the first nt touched points."""
    o, need, touched = block.out, block.need, block.touched
    for j in range(nt):
        p = touched[j]
        for s in range(o.shape[1]):
            o[p, s] = max_d
            need[p, s] = False


@njit(cache=True, nogil=True)
def _grown_boxes(shells, b, max_d, bounds):
    """Each shell's box in pose b grown by max_d, into bounds.lo and bounds.hi."""
    box, lo, hi = shells.box, bounds.lo, bounds.hi
    for s in range(lo.shape[0]):
        for a in range(3):
            lo[s, a] = box[b, s, 0, a] - max_d
            hi[s, a] = box[b, s, 1, a] + max_d


@njit(cache=True, nogil=True)
def _group_meets_shells(lo, hi, half, b, max_d, box):
    """Does the group's box (x0, x1, y0, y1, z0, z1) meet a shell's grown box (lo, hi (S, 3)), and is one of
    the shells it meets too thick (half >= max_d) for a point farther than max_d to be outside it?
    -> (meets, thick)."""
    x0, x1, y0, y1, z0, z1 = box
    near_box = False
    far_need = False   # a point farther than max_d may still need an inside test (a thick shell)
    for s in range(lo.shape[0]):
        if (x1 >= lo[s, 0] and x0 <= hi[s, 0] and y1 >= lo[s, 1] and y0 <= hi[s, 1]
                and z1 >= lo[s, 2] and z0 <= hi[s, 2]):
            near_box = True
            far_need = far_need or half[b, s] >= max_d
    return near_box, far_need


@njit(cache=True, nogil=True)
def _group_clusters(sb, cb, ids, rows, gx, gy, gz, rho, max_d):
    """The clusters that can come within max_d of the group's sphere (centre g, radius rho), runs first
    (sb, cb: Bounds.run, Bounds.cluster), into ids and their rows of cb into rows -> their count."""
    K = cb.shape[1]
    ng = 0
    for h in range(sb.shape[1]):
        dx, dy, dz = gx - sb[0, h], gy - sb[1, h], gz - sb[2, h]
        reach = sb[3, h] + rho + max_d
        if dx * dx + dy * dy + dz * dz > reach * reach:
            continue   # the whole run of SUPER clusters is too far
        for k in range(h * SUPER, min(K, (h + 1) * SUPER)):
            dx, dy, dz = gx - cb[0, k], gy - cb[1, k], gz - cb[2, k]
            reach = cb[3, k] + rho + max_d
            if dx * dx + dy * dy + dz * dz <= reach * reach:
                ids[ng] = k
                for a in range(10):
                    rows[a, ng] = cb[a, k]
                ng += 1
    return ng


@njit(cache=True, nogil=True)
def _in_box(box, b, s, px, py, pz):
    """Is p in shell s's box in pose b? (Without branches: inlined, it costs its caller no reference counts.)"""
    return ((px >= box[b, s, 0, 0]) & (px <= box[b, s, 1, 0]) & (py >= box[b, s, 0, 1]) & (py <= box[b, s, 1, 1])
            & (pz >= box[b, s, 0, 2]) & (pz <= box[b, s, 1, 2]))


@njit(cache=True, nogil=True)
def _any_need(block, nt, s):
    need, touched = block.need, block.touched
    for j in range(nt):
        if need[touched[j], s]:
            return True
    return False


@njit(cache=True, nogil=True)
def _mark_inside(surface, bounds, flb, block, nt, b, s, faces, grid, max_d, union):
    """The touched points that need it and lie inside shell s (faces: its faces; grid: its RayGrid in pose
    b, for a closed shell) get a negative distance to it: minus their depth, searched here when the
    union's shared bound went to another shell, else minus the unsigned distance already found.
    Inside: for an open shell (SOLID) the generalized winding number is > 1/2, for a closed one the ray
    crossings are > 0."""
    mesh, clusters = surface.mesh, surface.clusters
    V, F = mesh.verts, mesh.faces
    q, o, need, near, touched = block
    solid = surface.shells.mode[s] == SOLID
    orient = surface.shells.orient[b, s]
    for j in range(nt):
        p = touched[j]
        if not need[p, s]:
            continue
        if solid:
            inside = _solid_winding(V, F, b, faces, q[p, 0], q[p, 1], q[p, 2]) * orient > 0.5
        else:
            inside = _ray_winding(V, F, b, grid, q[p, 0], q[p, 1], q[p, 2]) * orient > 0
        if inside:
            o[p, s] = -_depth(mesh, clusters, bounds, flb, b, s, q[p, 0], q[p, 1], q[p, 2], max_d) \
                if union and near[p] != s else -o[p, s]


@njit(cache=True, nogil=True)
def _reduce(block, nt, max_d, dmin, dabs):
    """A block's minimum over shells and smallest |distance| per point, into dmin (M,) and dabs (M,)."""
    o, touched = block.out, block.touched
    dmin[:] = max_d   # untouched points: farther than max_d from every shell, outside
    dabs[:] = max_d
    for j in range(nt):
        p = touched[j]
        lo_v = o[p, 0]
        ab = abs(lo_v)
        for s in range(1, o.shape[1]):
            lo_v = min(lo_v, o[p, s])
            ab = min(ab, abs(o[p, s]))
        dmin[p] = lo_v
        dabs[p] = ab


@njit(cache=True, nogil=True)
def _depth(mesh, clusters, bounds, flb, b, s, px, py, pz, max_d):
    """Distance from p to shell s alone, clamped to max_d (every cluster of the shell, sphere-culled)."""
    V, F = mesh.verts, mesh.faces
    cl_faces, cl_start, cl_shell = clusters.faces, clusters.start, clusters.shell
    fb, cb = bounds.face, bounds.cluster
    best = max_d
    for k in range(len(cl_start) - 1):
        if cl_shell[k] != s:
            continue
        dx, dy, dz = px - cb[0, k], py - cb[1, k], pz - cb[2, k]
        lim = best + cb[3, k]
        if dx * dx + dy * dy + dz * dz > lim * lim:
            continue
        _face_bounds(fb, cl_start[k], cl_start[k + 1], px, py, pz, flb)
        for v in range(cl_start[k], cl_start[k + 1]):
            if flb[v - cl_start[k]] > best:
                continue
            f = cl_faces[v]
            d2 = _closest_on_triangle(V, b, F[f, 0], F[f, 1], F[f, 2], px, py, pz)[0]
            best = min(best, np.sqrt(d2))
    return best


# -- bounds ----------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _pose_bounds(mesh, b, clusters, bounds):
    """Pose b's bounds of faces and clusters (see Bounds), in cluster order so a cluster's faces are scanned
    contiguously (vectorised). A face's plane distance is a lower bound of its distance; a cluster's sphere
    and box both bound a point's distance to it from below (the box is the tighter one on a flat patch)."""
    V, F = mesh.verts, mesh.faces
    cl_faces, cl_start = clusters.faces, clusters.start
    fb, cb = bounds.face, bounds.cluster
    for v in range(len(cl_faces)):
        f = cl_faces[v]
        a, bb, c = F[f, 0], F[f, 1], F[f, 2]
        x = (V[b, a, 0] + V[b, bb, 0] + V[b, c, 0]) / 3.0
        y = (V[b, a, 1] + V[b, bb, 1] + V[b, c, 1]) / 3.0
        z = (V[b, a, 2] + V[b, bb, 2] + V[b, c, 2]) / 3.0
        r = 0.0
        for k in range(3):
            dx, dy, dz = V[b, F[f, k], 0] - x, V[b, F[f, k], 1] - y, V[b, F[f, k], 2] - z
            r = max(r, dx * dx + dy * dy + dz * dz)
        fb[0, v], fb[1, v], fb[2, v] = x, y, z
        fb[3, v] = np.sqrt(r) * (1 + 1e-12) + 1e-15
        ux, uy, uz = V[b, bb, 0] - V[b, a, 0], V[b, bb, 1] - V[b, a, 1], V[b, bb, 2] - V[b, a, 2]
        wx, wy, wz = V[b, c, 0] - V[b, a, 0], V[b, c, 1] - V[b, a, 1], V[b, c, 2] - V[b, a, 2]
        nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        ln = np.sqrt(nx * nx + ny * ny + nz * nz)
        if ln > 0.0:
            nx, ny, nz = nx / ln, ny / ln, nz / ln
        else:
            nx = ny = nz = 0.0
        fb[4, v], fb[5, v], fb[6, v] = nx, ny, nz
        fb[7, v] = nx * x + ny * y + nz * z
    for k in range(len(cl_start) - 1):
        cb[0, k], cb[1, k], cb[2, k], cb[3, k] = _ball_of_balls(fb, cl_start[k], cl_start[k + 1])
        for a in range(3):
            cb[4 + a, k] = np.inf
            cb[7 + a, k] = -np.inf
        for v in range(cl_start[k], cl_start[k + 1]):
            f = cl_faces[v]
            for c in range(3):
                for a in range(3):
                    cb[4 + a, k] = min(cb[4 + a, k], V[b, F[f, c], a])
                    cb[7 + a, k] = max(cb[7 + a, k], V[b, F[f, c], a])


@njit(cache=True, nogil=True)
def _run_bounds(bounds):
    """The spheres of runs of SUPER consecutive clusters (siblings of the median splits, so spatially
    compact), into bounds.run: a group of points far from a run skips its clusters at once."""
    cb, sb = bounds.cluster, bounds.run
    K = cb.shape[1]
    for h in range(sb.shape[1]):
        sb[0, h], sb[1, h], sb[2, h], sb[3, h] = _ball_of_balls(cb, h * SUPER, min(K, (h + 1) * SUPER))


@njit(cache=True, nogil=True)
def _ball_of_balls(X, a, b):
    """A sphere (centre: the mean, radius) holding the balls a..b-1 of X (rows centre x, y, z, radius)."""
    x = y = z = 0.0
    for v in range(a, b):
        x += X[0, v]
        y += X[1, v]
        z += X[2, v]
    m = max(b - a, 1)
    x, y, z = x / m, y / m, z / m
    r = 0.0
    for v in range(a, b):
        dx, dy, dz = X[0, v] - x, X[1, v] - y, X[2, v] - z
        r = max(r, np.sqrt(dx * dx + dy * dy + dz * dz) + X[3, v])
    return x, y, z, r * (1 + 1e-12) + 1e-15


@njit(cache=True, nogil=True)
def _face_bounds(fb, a, b, px, py, pz, out):
    """Lower bounds of the distance from p to the faces at positions a..b-1 (rows of Bounds.face), into
    out[0 : b - a]: one vectorised pass before the exact tests. A face lies in its plane within the disc of
    its bounding sphere (radius r about its centroid c), so with h = p's distance to the plane and l = the
    distance from p's projection to c, no point of the face is nearer than sqrt(h^2 + max(l - r, 0)^2) (a
    degenerate face, normal 0: h = 0, the sphere's bound)."""
    for v in range(a, b):
        h = abs(px * fb[4, v] + py * fb[5, v] + pz * fb[6, v] - fb[7, v])
        dx, dy, dz = px - fb[0, v], py - fb[1, v], pz - fb[2, v]
        l = np.sqrt(max(dx * dx + dy * dy + dz * dz - h * h, 0.0))
        e = max(l - fb[3, v], 0.0)
        out[v - a] = np.sqrt(h * h + e * e) * (1.0 - 1e-12)   # a hair low: rounding never skips the nearest


@njit(cache=True, nogil=True)
def _lowest_first(j, first):
    """The j-th position to visit when position `first` goes first and the others keep their order."""
    return first if j == 0 else (j - 1 if j <= first else j)


@njit(cache=True, nogil=True)
def _point_box(X, idx, a, b):
    """Box (x0, x1, y0, y1, z0, z1) of the points X[idx[a:b]] (b > a)."""
    k = idx[a]
    x0 = x1 = X[k, 0]
    y0 = y1 = X[k, 1]
    z0 = z1 = X[k, 2]
    for u in range(a + 1, b):
        k = idx[u]
        x0, x1 = min(x0, X[k, 0]), max(x1, X[k, 0])
        y0, y1 = min(y0, X[k, 1]), max(y1, X[k, 1])
        z0, z1 = min(z0, X[k, 2]), max(z1, X[k, 2])
    return x0, x1, y0, y1, z0, z1


@njit(cache=True, nogil=True)
def _point_sphere(X, idx, a, b):
    """Centre (the mean) and radius of the points X[idx[a:b]] (one square root: the largest squared distance)."""
    x = y = z = 0.0
    for u in range(a, b):
        k = idx[u]
        x += X[k, 0]
        y += X[k, 1]
        z += X[k, 2]
    n = max(b - a, 1)
    x, y, z = x / n, y / n, z / n
    r2 = 0.0
    for u in range(a, b):
        k = idx[u]
        r2 = max(r2, (X[k, 0] - x) ** 2 + (X[k, 1] - y) ** 2 + (X[k, 2] - z) ** 2)
    return x, y, z, np.sqrt(r2) * (1 + 1e-12) + 1e-15


# -- point to triangle, and the winding numbers ----------------------------------------------------------

@njit(cache=True, nogil=True)
def _closest_on_triangle(V, b, i0, i1, i2, px, py, pz):
    """Closest point to p on the triangle of vertices i0, i1, i2 (its corners 0, 1, 2) in pose b of V
    (B, Vt, 3) (Ericson's Voronoi-region walk) -> (squared distance, cx, cy, cz, region: FACE, EDGE + k
    (corner k to k + 1) or CORNER + k)."""
    ax, ay, az = V[b, i0, 0], V[b, i0, 1], V[b, i0, 2]
    abx, aby, abz = V[b, i1, 0] - ax, V[b, i1, 1] - ay, V[b, i1, 2] - az
    acx, acy, acz = V[b, i2, 0] - ax, V[b, i2, 1] - ay, V[b, i2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        cx, cy, cz, reg = ax, ay, az, CORNER
    else:
        bpx, bpy, bpz = px - V[b, i1, 0], py - V[b, i1, 1], pz - V[b, i1, 2]
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        vc = d1 * d4 - d3 * d2
        cpx, cpy, cpz = px - V[b, i2, 0], py - V[b, i2, 1], pz - V[b, i2, 2]
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            cx, cy, cz, reg = V[b, i1, 0], V[b, i1, 1], V[b, i1, 2], CORNER + 1
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            t = d1 / (d1 - d3)
            cx, cy, cz, reg = ax + t * abx, ay + t * aby, az + t * abz, EDGE
        elif d6 >= 0.0 and d5 <= d6:
            cx, cy, cz, reg = V[b, i2, 0], V[b, i2, 1], V[b, i2, 2], CORNER + 2
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            t = d2 / (d2 - d6)
            cx, cy, cz, reg = ax + t * acx, ay + t * acy, az + t * acz, EDGE + 2
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            bx, by, bz = V[b, i1, 0], V[b, i1, 1], V[b, i1, 2]
            cx, cy, cz, reg = (bx + t * (V[b, i2, 0] - bx), by + t * (V[b, i2, 1] - by), bz + t * (V[b, i2, 2] - bz),
                               EDGE + 1)
        else:
            den = va + vb + vc
            if den == 0.0:  # a degenerate triangle: its longest side decides (the corners caught the rest)
                cx, cy, cz, reg = ax, ay, az, CORNER
            else:
                v = vb / den
                w = vc / den
                cx, cy, cz, reg = ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w, FACE
    dx, dy, dz = px - cx, py - cy, pz - cz
    return dx * dx + dy * dy + dz * dz, cx, cy, cz, reg


@njit(cache=True, nogil=True)
def _edge_fn(V, b, i, j, px, py):
    """The 2-D side of p from the directed edge i -> j, computed with the lower vertex id first so that the
    faces on either side of an edge get exactly opposite values; on the line, p is taken as nudged by
    (1, epsilon) (the same for every face), so no point is counted twice or missed."""
    lo, hi, sgn = (i, j, 1.0) if i < j else (j, i, -1.0)
    ax, ay = V[b, lo, 0], V[b, lo, 1]
    dx, dy = V[b, hi, 0] - ax, V[b, hi, 1] - ay
    e = dx * (py - ay) - dy * (px - ax)
    if e == 0.0:
        g = -dy if dy != 0.0 else dx
        e = 0.0 if g == 0.0 else (1e-300 if g > 0.0 else -1e-300)
    return sgn * e


@njit(cache=True, nogil=True)
def _ray_grid(mesh, b, faces):
    """A 2-D grid over the xy boxes of the given faces in pose b -> RayGrid."""
    V, F = mesh.verts, mesh.faces
    n = len(faces)
    fx0 = np.empty(n)
    fx1 = np.empty(n)
    fy0 = np.empty(n)
    fy1 = np.empty(n)
    for k in range(n):
        f = faces[k]
        x0 = min(V[b, F[f, 0], 0], V[b, F[f, 1], 0], V[b, F[f, 2], 0])
        x1 = max(V[b, F[f, 0], 0], V[b, F[f, 1], 0], V[b, F[f, 2], 0])
        y0 = min(V[b, F[f, 0], 1], V[b, F[f, 1], 1], V[b, F[f, 2], 1])
        y1 = max(V[b, F[f, 0], 1], V[b, F[f, 1], 1], V[b, F[f, 2], 1])
        fx0[k], fx1[k], fy0[k], fy1[k] = x0, x1, y0, y1
    lx, ly = fx0.min(), fy0.min()
    ext = max(fx1.max() - lx, fy1.max() - ly, 1e-12)
    m = max(1, int(np.sqrt(n / 2.0)))
    cell = ext / m * (1.0 + 1e-9)
    nx = min(m, int((fx1.max() - lx) / cell) + 1)
    ny = min(m, int((fy1.max() - ly) / cell) + 1)
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    for k in range(n):
        i0, i1 = min(int((fx0[k] - lx) / cell), nx - 1), min(int((fx1[k] - lx) / cell), nx - 1)
        j0, j1 = min(int((fy0[k] - ly) / cell), ny - 1), min(int((fy1[k] - ly) / cell), ny - 1)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                count[i * ny + j + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    items = np.empty(start[-1], dtype=np.int64)
    for k in range(n):
        i0, i1 = min(int((fx0[k] - lx) / cell), nx - 1), min(int((fx1[k] - lx) / cell), nx - 1)
        j0, j1 = min(int((fy0[k] - ly) / cell), ny - 1), min(int((fy1[k] - ly) / cell), ny - 1)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                items[fill[i * ny + j]] = faces[k]
                fill[i * ny + j] += 1
    return RayGrid(lx, ly, cell, nx, ny, start, items)


@njit(cache=True, nogil=True)
def _ray_winding(V, F, b, grid, px, py, pz):
    """Winding number of the closed surface about p: the signed crossings of the ray from p along +z
    (+1 where it leaves through a face whose normal points up)."""
    i = int(np.floor((px - grid.lx) / grid.cell))
    j = int(np.floor((py - grid.ly) / grid.cell))
    if i < 0 or j < 0 or i >= grid.nx or j >= grid.ny:
        return 0
    w = 0
    c = i * grid.ny + j
    for t in range(grid.start[c], grid.start[c + 1]):
        f = grid.items[t]
        a, bb, cc = F[f, 0], F[f, 1], F[f, 2]
        ea = _edge_fn(V, b, bb, cc, px, py)
        eb = _edge_fn(V, b, cc, a, px, py)
        ec = _edge_fn(V, b, a, bb, px, py)
        if ea > 0.0 and eb > 0.0 and ec > 0.0:
            s = 1
        elif ea < 0.0 and eb < 0.0 and ec < 0.0:
            s = -1
        else:
            continue
        z = (ea * V[b, a, 2] + eb * V[b, bb, 2] + ec * V[b, cc, 2]) / (ea + eb + ec)
        if z > pz:
            w += s
    return w


@njit(cache=True, nogil=True)
def _solid_winding(V, F, b, faces, px, py, pz):
    """Generalized winding number about p: solid angles summed over the faces (Van Oosterom-Strackee)."""
    w = 0.0
    for f in faces:
        ax, ay, az = V[b, F[f, 0], 0] - px, V[b, F[f, 0], 1] - py, V[b, F[f, 0], 2] - pz
        bx, by, bz = V[b, F[f, 1], 0] - px, V[b, F[f, 1], 1] - py, V[b, F[f, 1], 2] - pz
        cx, cy, cz = V[b, F[f, 2], 0] - px, V[b, F[f, 2], 1] - py, V[b, F[f, 2], 2] - pz
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lc = np.sqrt(cx * cx + cy * cy + cz * cz)
        num = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la \
            + (cx * ax + cy * ay + cz * az) * lb
        w += 2.0 * np.arctan2(num, den)
    return w / (4.0 * np.pi)

