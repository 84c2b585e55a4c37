"""python-fcl as an independent second opinion on contact (pure functions, no file I/O).

articap's contact labels rest on two geometric queries, both computed by its own compiled kernels
(articap.geometry.surfaces, articap.solvers.contact): the distance of every vertex to the other mesh's
surface (per closed shell), and the intersection ring (the faces of one mesh that cross a face of the
other). This module recomputes both with FCL's bounding-volume hierarchies, which share no code with
articap's: the unsigned point-to-shell distance by `fcl.distance` (a point is a sphere of radius PROBE_M,
added back), the crossing triangle pairs by `fcl.collide` with contacts (each contact names a triangle of
either mesh). Only the sign comes from articap: the inside test of the shell (the per-shell sign of
articap.geometry.surfaces.signed_distance), since FCL has no inside test for a triangle soup.

The same rules turn them into one signed distance per vertex: per shell +-distance, clamped to
+-max_distance, the minimum over shells (the union), and over parts / hands as contact_sequence takes it.
FCL is slow here (tens of microseconds a point, against a fraction of one for articap's kernels:
bench/bench_contact.py), which is why it is the check and not the engine. Needs python-fcl (`articap[fcl]`).
"""
from __future__ import annotations

import numpy as np

from articap.geometry.surfaces import posed_surface, signed_distance
from articap.geometry.topology import SurfaceTopology

PROBE_M = 1e-9   # radius of the sphere standing for a query point (fcl measures shape to mesh)
MAX_CONTACTS = 1_000_000   # collide's contacts: far more than two meshes of this size can cross in


def _fcl():
    import fcl

    return fcl


def bvh(vertices: np.ndarray, faces: np.ndarray):
    """An FCL mesh (BVHModel, OBBRSS) of vertices (V, 3) and faces (F, 3)."""
    fcl = _fcl()
    m = fcl.BVHModel()
    m.beginModel(len(vertices), len(faces))
    m.addSubModel(np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int32))
    m.endModel()
    return m


def shell_models(topo: SurfaceTopology, vertices: np.ndarray) -> list:
    """One FCL mesh per closed shell (cap faces included) of a pose: vertices (V, 3) input vertices."""
    v = topo.with_caps(np.asarray(vertices, dtype=np.float64))
    out = []
    for s in range(topo.n_shells):
        f = topo.faces[topo.shell_of_face == s]
        used = np.unique(f)
        remap = np.full(len(v), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        out.append((bvh(v[used], remap[f]), v[used].min(axis=0), v[used].max(axis=0)))
    return out


def unsigned_to_shells(models: list, points: np.ndarray, max_distance: float, R=None, t=None) -> np.ndarray:
    """(N, S) unsigned distance of points (N, 3) to each shell, clamped to max_distance; a point outside a
    shell's box grown by max_distance is farther than that and is not queried. R, t: the shells are posed
    (world = R v + t); the points are in world."""
    fcl = _fcl()
    p = np.asarray(points, dtype=np.float64)
    out = np.full((len(p), len(models)), float(max_distance))
    q = p if R is None else (p - t) @ R   # into the shells' frame for the box test only
    pose = fcl.Transform() if R is None else fcl.Transform(np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64))
    sphere = fcl.Sphere(PROBE_M)
    req = fcl.DistanceRequest()
    for s, (model, lo, hi) in enumerate(models):
        target = fcl.CollisionObject(model, pose)
        near = np.nonzero(((q >= lo - max_distance) & (q <= hi + max_distance)).all(axis=1))[0]
        for i in near:
            probe = fcl.CollisionObject(sphere, fcl.Transform(p[i]))
            d = fcl.distance(probe, target, req, fcl.DistanceResult())
            out[i, s] = min(max(d, 0.0) + PROBE_M, max_distance) if d > 0 else 0.0
    return out


def shell_signs(topo: SurfaceTopology, canonical_vertices: np.ndarray, points: np.ndarray, max_distance: float, *,
                deforming: bool, posed=None) -> np.ndarray:
    """(N, S) -1 where articap's inside test puts a point inside a shell, +1 elsewhere (the surface posed in
    the frame of `points`; `posed` reuses a prepared PosedSurface)."""
    surf = posed if posed is not None else posed_surface(topo, canonical_vertices, deforming=deforming)
    _, per = signed_distance(surf, points, None, max_distance, detail=True)
    return np.where(per < 0, -1.0, 1.0)


def union_signed(unsigned: np.ndarray, signs: np.ndarray, max_distance: float) -> np.ndarray:
    """(N,) the union's signed distance from per-shell unsigned distances and signs: min over shells of
    sign * distance, clamped to +-max_distance (articap's rule for overlapping shells)."""
    return np.clip((signs * unsigned).min(axis=1), -max_distance, max_distance)


def crossing_pairs(hand_vertices: np.ndarray, hand_faces: np.ndarray, part_model, R, t):
    """(hand faces, part faces) (K,) each: the triangle pairs FCL's collide reports crossing, hand_vertices
    (with the cap centres) in world, the part's FCL mesh posed by R, t."""
    fcl = _fcl()
    h = fcl.CollisionObject(bvh(hand_vertices, hand_faces), fcl.Transform())
    p = fcl.CollisionObject(part_model, fcl.Transform(np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)))
    req = fcl.CollisionRequest(num_max_contacts=MAX_CONTACTS, enable_contact=True)
    res = fcl.CollisionResult()
    fcl.collide(h, p, req, res)
    if not res.contacts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pairs = np.unique(np.array([(c.b1, c.b2) for c in res.contacts], dtype=np.int64), axis=0)
    return pairs[:, 0], pairs[:, 1]


def ring_masks(hand_faces, hand_nv, part_faces, part_nv, fh, fp):
    """Vertex masks (hand_nv,), (part_nv,) of the faces fh, fp (input vertices only, as articap's rings)."""
    ring_h = np.zeros(hand_nv, dtype=bool)
    vh = np.asarray(hand_faces)[fh].ravel()
    ring_h[vh[vh < hand_nv]] = True
    ring_p = np.zeros(part_nv, dtype=bool)
    vp = np.asarray(part_faces)[fp].ravel()
    ring_p[vp[vp < part_nv]] = True
    return ring_h, ring_p


class PreparedPart:
    """A rigid part's FCL meshes in its canonical frame, built once: one per shell (distances) and the whole
    capped surface (collide)."""

    def __init__(self, surface):
        self.surface = surface
        self.shells = shell_models(surface.topo, surface.vertices)
        self.whole = bvh(surface.posed.verts[0], surface.topo.faces)


def fcl_frame(hands: dict, parts: dict, config) -> dict:
    """One frame's contact arrays by FCL, as contact_sequence computes them (rows of its keys, 1-D here).

    hands {side: (vertices (V, 3) world, HandSurface)} for the valid hands; parts {part: (PreparedPart, R, t)}
    (world = R v + t). -> {<side>_distance, <side>_part, <part>_distance, <part>_hand} with FCL's distances
    and rings (signs and the labelling rule articap's), and "rings": {(side, part): (fcl's (hand_mask,
    part_mask, pairs), articap's (hand_mask, part_mask))} for the ring agreement."""
    from articap.geometry.surfaces import point_groups, signed_distance_blocks
    from articap.solvers.contact import contact_mask, intersection_rings, passed_through

    cut = config.penetration_cutoff_m
    max_d = config.max_distance_m
    out, rings = {}, {}
    part_d = {p: np.full(len(pp.surface.vertices), np.inf) for p, (pp, _, _) in parts.items()}
    part_c = {p: np.zeros(len(pp.surface.vertices), dtype=np.int8) for p, (pp, _, _) in parts.items()}
    for code, side in ((1, "left"), (2, "right")):
        if side not in hands:
            continue
        hv, hsurf = hands[side]
        topo = hsurf.topo
        V = len(hv)
        hposed = posed_surface(topo, hv[None], deforming=True)
        hmodels = shell_models(topo, hv)
        best = np.full(V, np.inf)
        label = np.zeros(V, dtype=np.int8)
        for pcode, p in ((1, "base"), (2, "moving")):
            if p not in parts:
                continue
            pp, R, t = parts[p]
            ps = pp.surface
            q = (hv - t) @ R                           # the hand in the part's canonical frame
            pw = ps.vertices @ R.T + t                  # the part in world
            d_h = union_signed(unsigned_to_shells(pp.shells, q, max_d),
                               shell_signs(ps.topo, None, q, max_d, deforming=False, posed=ps.posed), max_d)
            d_p = union_signed(unsigned_to_shells(hmodels, pw, max_d),
                               shell_signs(topo, None, pw, max_d, deforming=True, posed=hposed), max_d)
            fh, fp = crossing_pairs(topo.with_caps(hv), topo.faces, pp.whole, R, t)
            ring_h, ring_p = ring_masks(topo.faces, V, ps.topo.faces, len(ps.vertices), fh, fp)
            # articap's own rings on the same frame, for the ring agreement
            a_h, reach_h = signed_distance_blocks(ps.posed, q[None], None, max_d, point_groups(hv))
            a_p, reach_p = signed_distance_blocks(hposed, pw[None], np.zeros(1, np.int64), max_d, ps.groups)
            art_h, art_p = intersection_rings(topo.with_caps(q)[None], topo.faces, V, reach_h, ps, reach_p)
            rings[(side, p)] = ((ring_h, ring_p, len(fh)), (art_h[0], art_p[0]))
            c_h = contact_mask(d_h, ring_h, passed_through(topo, d_h[None], ring_h[None], cut)[0], config)
            c_p = contact_mask(d_p, ring_p, passed_through(ps.topo, d_p[None], ring_p[None], cut)[0], config)
            label = np.where(c_h & ((d_h < best) | (label == 0)), pcode, label).astype(np.int8)
            best = np.minimum(best, d_h)
            part_d[p] = np.minimum(part_d[p], d_p)
            part_c[p] |= np.where(c_p, code, 0).astype(np.int8)
        out[f"{side}_distance"] = best
        out[f"{side}_part"] = label
    for p in parts:
        out[f"{p}_distance"] = np.where(np.isinf(part_d[p]), np.nan, part_d[p])
        out[f"{p}_hand"] = part_c[p]
    out["rings"] = rings
    return out
