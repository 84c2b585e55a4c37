"""Brute-force contact truth for tests and simulated sequences: slow, obvious and independent of the fast path.

Per frame and per pair: trimesh's nearest-point machinery (nearby_faces and triangles.closest_point, the
minimum taken here; unsigned distance to each closed shell) and the generalized winding number (the
inside test, articap.geometry.meshes.points_inside: solid angles summed over every face) on every vertex; the intersection ring by an all-pairs triangle-triangle
test in numpy (bounding-box prefilter, then each triangle's edges against the other triangle); the
passed-through region by connected components of each shell's vertex graph, one frame at a time. Only
the shells and caps (articap.solvers.contact's topology) and the labelling rule's wording are shared
with the fast path. Needs rtree (trimesh's spatial index; in articap's dev extra).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from articap.geometry.meshes import points_inside
from articap.solvers.contact import ContactConfig, HandSurface, prepare_inputs, settings


def _shell_meshes(topo, vertices):
    """One closed, outward trimesh per shell (caps included), from posed input vertices (V, 3)."""
    import trimesh

    v = topo.with_caps(vertices)
    out = []
    for s in range(topo.n_shells):
        m = trimesh.Trimesh(v, topo.faces[topo.shell_of_face == s], process=False)
        trimesh.repair.fix_normals(m)
        out.append(m)
    return out


def brute_signed_distance(shells, points, max_d):
    """min over shells of (inside ? -1 : 1) * distance to the shell, clamped to +-max_d."""
    best = np.full(len(points), np.inf)
    for m in shells:
        # outside the shell's box grown by max_d a point is farther than max_d and outside: clamped anyway
        near = np.nonzero(((points >= m.bounds[0] - max_d) & (points <= m.bounds[1] + max_d)).all(axis=1))[0]
        if len(near):
            best[near] = np.minimum(best[near], _shell_signed(m, points[near]))
    return np.clip(best, -max_d, max_d)


def _shell_signed(m, points):
    """Exact signed distance to one closed trimesh: distance from all of nearby_faces' candidates, sign from
    the winding number.

    trimesh's closest_point breaks near-ties between two faces with a tolerance on SQUARED distances
    (wrong by up to ~2e-5 m within 0.1 mm of the surface), so the minimum over its candidates is taken here."""
    import trimesh

    cand = trimesh.proximity.nearby_faces(m, points)
    n = np.array([len(c) for c in cand])
    faces = np.concatenate(cand).astype(np.int64)
    rep = np.repeat(np.arange(len(points)), n)
    close = trimesh.triangles.closest_point(m.triangles[faces], points[rep])
    sq = ((close - points[rep]) ** 2).sum(-1)
    dist = np.full(len(points), np.inf)
    np.minimum.at(dist, rep, sq)
    # inside = winding number > 1/2 (solid angles summed over every face): ray parity (trimesh's contains)
    # calls a point outside where a posed finger's folded skin covers it twice
    # outside its bounding box a point is outside a closed shell (winding number 0): only those within it are summed
    inside = np.zeros(len(points), dtype=bool)
    box = np.flatnonzero(((points >= m.bounds[0]) & (points <= m.bounds[1])).all(axis=1))
    if len(box):
        inside[box] = points_inside(points[box], m)
    return np.where(inside, -np.sqrt(dist), np.sqrt(dist))


def _segments_hit_triangles(p0, p1, a, b, c, eps=1e-15):
    """Segments p0-p1 against triangles abc (all (n, 3)): (n,) bool, Moller-Trumbore with t in [0, 1]."""
    d = p1 - p0
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = (e1 * h).sum(-1)
    ok = np.abs(det) > eps
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0 - a
    u = inv * (s * h).sum(-1)
    qv = np.cross(s, e1)
    v = inv * (d * qv).sum(-1)
    t = inv * (e2 * qv).sum(-1)
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)


def triangle_pairs_intersecting(tri1: np.ndarray, tri2: np.ndarray, chunk: int = 200):
    """All intersecting pairs of triangles tri1 (F1, 3, 3) x tri2 (F2, 3, 3) -> (faces of 1, faces of 2) unique."""
    if not len(tri1) or not len(tri2):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    lo1, hi1 = tri1.min(axis=1), tri1.max(axis=1)
    lo2, hi2 = tri2.min(axis=1), tri2.max(axis=1)
    # a triangle whose box misses the other mesh's whole box meets none of its triangles: only the rest are paired
    near1 = np.flatnonzero(((lo1 <= hi2.max(axis=0)) & (hi1 >= lo2.min(axis=0))).all(axis=1))
    near2 = np.flatnonzero(((lo2 <= hi1.max(axis=0)) & (hi2 >= lo1.min(axis=0))).all(axis=1))
    hit1, hit2 = [], []
    for s in range(0, len(near1), chunk):
        rows = near1[s:s + chunk]
        over = ((lo1[rows, None] <= hi2[None, near2]) & (hi1[rows, None] >= lo2[None, near2])).all(axis=-1)
        i, j = np.nonzero(over)
        if not len(i):
            continue
        i, j = rows[i], near2[j]
        A, B = tri1[i], tri2[j]
        hit = np.zeros(len(i), dtype=bool)
        for k in range(3):
            hit |= _segments_hit_triangles(A[:, k], A[:, (k + 1) % 3], B[:, 0], B[:, 1], B[:, 2])
            hit |= _segments_hit_triangles(B[:, k], B[:, (k + 1) % 3], A[:, 0], A[:, 1], A[:, 2])
        hit1.append(i[hit])
        hit2.append(j[hit])
    if not hit1:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.unique(np.concatenate(hit1)), np.unique(np.concatenate(hit2))


def _passed(topo, d, ring, cutoff):
    """One frame: vertices outside the free component of their shell (vertex graph minus the ring)."""
    V = topo.n_vertices
    e = topo.edges
    keep = ~ring[e[:, 0]] & ~ring[e[:, 1]]
    g = coo_matrix((np.ones(keep.sum()), (e[keep, 0], e[keep, 1])), shape=(V, V))
    _, lab = connected_components(g, directed=False)
    out = np.zeros(V, dtype=bool)
    for s in range(topo.n_shells):
        members = np.nonzero((topo.vertex_shell == s) & ~ring)[0]
        comps = np.unique(lab[members])
        if len(comps) < 2:
            continue
        clear = [int(((lab[members] == c) & (d[members] > cutoff)).sum()) for c in comps]
        if max(clear) == 0:
            continue
        size = [int((lab[members] == c).sum()) for c in comps]
        free = max(range(len(comps)), key=lambda k: (clear[k], size[k]))
        for k, c in enumerate(comps):
            if k != free:
                out[members[lab[members] == c]] = True
    return out


def _label(d, ring, passed, cfg):
    cut = cfg.penetration_cutoff_m
    return (((d > 0) & (d <= cfg.threshold_m)) | ((d <= 0) & (d >= -cut)) | ((ring | passed) & (np.abs(d) <= cut)))


def brute_force_contact(hands: dict, parts: dict, config: ContactConfig = ContactConfig()) -> dict[str, np.ndarray]:
    """The same arrays as articap.solvers.contact.contact_sequence, one frame and one pair at a time."""
    cfg = config
    max_d = cfg.max_distance_m
    hands, parts, T, psurf, obj_valid = prepare_inputs(hands, parts)
    out = {}
    pd = {p: np.full((T, len(s.vertices)), np.nan) for p, s in psurf.items()}
    pc = {p: np.zeros((T, len(s.vertices)), dtype=np.int8) for p, s in psurf.items()}
    for code, side in ((1, "left"), (2, "right")):
        if side not in hands:
            continue
        tr = hands[side]
        verts = np.asarray(tr.vertices, dtype=np.float64)
        V = verts.shape[1]
        hsurf = tr.surface or HandSurface.from_faces(tr.faces, V, f"{side} hand")
        dist = np.full((T, V), np.nan)
        label = np.zeros((T, V), dtype=np.int8)
        for f in np.nonzero(np.asarray(tr.valid, dtype=bool) & obj_valid)[0]:
            hshells = _shell_meshes(hsurf.topo, verts[f])
            htri = hsurf.topo.with_caps(verts[f])[hsurf.topo.faces]
            best = np.full(V, np.inf)
            for pcode, p in ((1, "base"), (2, "moving")):
                if p not in parts:
                    continue
                ps, ptr = psurf[p], parts[p]
                R, t = np.asarray(ptr.R[f], dtype=np.float64), np.asarray(ptr.t[f], dtype=np.float64)
                pv = ps.vertices @ R.T + t
                pshells = _shell_meshes(ps.topo, pv)
                d_h = brute_signed_distance(pshells, verts[f], max_d)
                d_p = brute_signed_distance(hshells, pv, max_d)
                ptri = ps.topo.with_caps(pv)[ps.topo.faces]
                fh, fp = triangle_pairs_intersecting(htri, ptri)
                ring_h = np.zeros(V, dtype=bool)
                vh = hsurf.topo.faces[fh].ravel()
                ring_h[vh[vh < V]] = True
                ring_p = np.zeros(len(pv), dtype=bool)
                vp = ps.topo.faces[fp].ravel()
                ring_p[vp[vp < len(pv)]] = True
                c_h = _label(d_h, ring_h, _passed(hsurf.topo, d_h, ring_h, cfg.penetration_cutoff_m), cfg)
                c_p = _label(d_p, ring_p, _passed(ps.topo, d_p, ring_p, cfg.penetration_cutoff_m), cfg)
                take = c_h & ((label[f] == 0) | (d_h < best))
                label[f][take] = pcode
                best = np.minimum(best, d_h)
                pd[p][f] = np.fmin(pd[p][f], d_p)
                pc[p][f][c_p] |= code
            dist[f] = best
        out[f"{side}_distance"] = dist.astype(np.float32)
        out[f"{side}_part"] = label
    for p in psurf:
        out[f"{p}_distance"] = pd[p].astype(np.float32)
        out[f"{p}_hand"] = pc[p]
    out.update(settings(cfg))
    return out
