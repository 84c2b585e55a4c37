"""Contact labels and interaction fields for two open hands grasping a two-part object of ~4000 vertices per
part (ARCTIC's box meshes from ../shared/data subdivided, else the procedural box), per frame. The left hand
is open at the wrist, as MANO is (its palm's wrist pole and fan removed: articap caps the loop itself).

articap's contact_sequence against trimesh.proximity.closest_point + contains on the same queries (every
hand vertex against each part, every part vertex against each hand shell; same process, same frames).
Prints frames/s of each and the ratio; targets: >= 200 frames/s and >= 20x; interaction fields >= 1000
frames/s. articap runs on every core (as `articap contact` does; ARTICAP_THREADS=1 for one), and on one
thread in the same run; trimesh on one.

Then the peers, side by side on the same signed-distance queries (hand vertices to each part, part
vertices to each hand's union of shells), one thread each, on the first frames of the same scene: articap's
kernel (articap.geometry.surfaces, the labels' own calls), libigl (AABB + pseudonormal, and AABB + fast
winding number; the part's tree built once, the hand's per frame), Open3D's RaycastingScene (optional:
`pip install open3d-cpu`; a part's scene built once, one scene per hand shell per frame), python-fcl (per
point, and mesh-mesh collide with contacts against articap's intersection rings) and trimesh (the baseline
above). Per peer: time per frame and its ratio to articap's, and its agreement with articap within the
distance band (|d| < 20 mm): the largest difference, the values differing by more than 1 um, and the sign
disagreements. Each line says what the peer computes and what it does not."""
import os
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "IGL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):   # the peers on one thread
    os.environ.setdefault(_var, "1")

import numpy as np
import trimesh
from _timing import best_of, target
from scipy.spatial.transform import Rotation

from articap.geometry.kabsch import apply_rigid, to_canonical
from articap.geometry.surfaces import point_groups, posed_surface, signed_distance_blocks
from articap.solvers.contact import (
    HandSurface,
    HandTrack,
    PartSurface,
    PartTrack,
    contact_sequence,
    intersection_rings,
)
from articap.solvers.fields import interaction_fields
from articap.solvers.frame_threads import thread_count
from articap.solvers.lbs import forward
from articap.solvers.open_hand import open_hand

DATA = Path(os.environ.get("ARTICAP_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")
SHARED = DATA / "arctic" / "objects" / "box"


def part_meshes():
    if (SHARED / "bottom.obj").exists():
        src = {"base": SHARED / "bottom.obj", "moving": SHARED / "top.obj"}
        meshes = {p: trimesh.load(f, process=False) for p, f in src.items()}
        where = "ARCTIC box, subdivided"
    else:
        from articap.sim.objects import procedural_objects

        meshes = dict(procedural_objects()["box"].object.meshes)
        where = "procedural box, subdivided"
    out = {}
    for p, m in meshes.items():
        while len(m.vertices) < 3000:
            m = m.subdivide()
        out[p] = m
    return out, where


def open_wrist(model):
    """The hand's faces without the palm's wrist pole: open at the wrist as MANO is (a boundary loop of 16 edges)."""
    from articap.solvers.open_hand import _PALM_RING, _PALM_U

    pole = len(_PALM_U) * _PALM_RING   # the palm tube's first pole, 16 mm behind the wrist joint
    return model.faces[~(model.faces == pole).any(axis=1)]


def scene(T, seed=0):
    rng = np.random.default_rng(seed)
    meshes, where = part_meshes()
    R = Rotation.random(T, random_state=seed).as_matrix()
    t = rng.uniform(-0.2, 0.2, (T, 3))
    hands = {}
    for k, side in enumerate(("left", "right")):
        model = open_hand(side, flat_hand_mean=False)  # the relaxed, grasp-like hand
        faces = open_wrist(model) if side == "left" else model.faces
        v = forward(model, rng.normal(scale=0.1, size=(T, 48))).vertices
        out = np.empty_like(v)
        part = meshes[("base", "moving")[k]]
        for f in range(T):
            pts, fid = trimesh.sample.sample_surface(part, 1, seed=seed * 1000 + 2 * f + k)
            target = pts[0] + part.face_normals[fid[0]] * rng.uniform(-0.006, 0.002)  # touching or penetrating
            w = v[f] - v[f, model.tip_vertices[1]] + target
            out[f] = w @ R[f].T + t[f]
        hands[side] = HandTrack(out, faces, np.ones(T, bool), HandSurface.from_faces(faces, len(model.v_template)))
    parts = {p: PartTrack(m, R, t, np.ones(T, bool), PartSurface.from_mesh(m, p)) for p, m in meshes.items()}
    return hands, parts, where


MAX_D = 0.02   # the distance band: articap's distances are exact within it and clamped to +-MAX_D beyond


def trimesh_baseline(hands, parts, frames):
    """The same queries with trimesh: closest_point + contains per part and per hand shell, per frame
    -> {(side, part): (hand vertices to the part (n, V), part vertices to the hand (n, Vp))}, signed."""
    got = {(side, p): ([], []) for side in hands for p in parts}
    for f in frames:
        for side, h in hands.items():
            topo = h.surface.topo
            v = topo.with_caps(h.vertices[f])
            shells = [trimesh.Trimesh(v, topo.faces[topo.shell_of_face == s], process=False) for s in range(topo.n_shells)]
            for p, tr in parts.items():
                pm = trimesh.Trimesh(tr.mesh.vertices @ tr.R[f].T + tr.t[f], tr.surface.topo.faces, process=False)
                _, d, _ = trimesh.proximity.closest_point(pm, h.vertices[f])
                got[side, p][0].append(np.where(pm.contains(h.vertices[f]), -d, d))
                per = []
                for m in shells:
                    _, d, _ = trimesh.proximity.closest_point(m, pm.vertices)
                    per.append(np.where(m.contains(pm.vertices), -d, d))
                got[side, p][1].append(np.min(per, axis=0))
    return {k: (np.array(a), np.array(b)) for k, (a, b) in got.items()}


# -- the peers, on the same signed-distance queries ----------------------------------------------------------

def articap_distances(hands, parts, frames, which=("hand", "part")):
    """articap's kernel on the queries the labels ask (the same calls as contact_sequence) -> {(side, part):
    (hand vertices to the part (n, V), part vertices to the hand (n, Vp))} and the reaches the rings need."""
    n = len(frames)
    out, reach = {}, {}
    for side, h in hands.items():
        hv = h.vertices[frames]
        hposed = posed_surface(h.surface.topo, hv, deforming=True) if "part" in which else None
        hgroups = point_groups(hv[0])
        for p, tr in parts.items():
            ps = tr.surface
            R, t = tr.R[frames], tr.t[frames]
            d_h = r_h = d_p = r_p = None
            if "hand" in which:
                d_h, r_h = signed_distance_blocks(ps.posed, to_canonical(R, t, hv), None, MAX_D, hgroups)
            if "part" in which:
                d_p, r_p = signed_distance_blocks(hposed, apply_rigid(R, t, ps.vertices), np.arange(n), MAX_D, ps.groups)
            out[side, p], reach[side, p] = (d_h, d_p), (r_h, r_p)
    return out, reach


def _feature_normals(V, F):
    """libigl's angle-weighted vertex normals, uniform edge normals and face normals of a mesh (the
    pseudonormal test's inputs)."""
    import igl

    FN = igl.per_face_normals(V, F, np.array([0.0, 0.0, 1.0]))
    VN = igl.per_vertex_normals(V, F, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_ANGLE)
    EN, _, EMAP = igl.per_edge_normals(V, F, igl.PER_EDGE_NORMALS_WEIGHTING_TYPE_UNIFORM)
    return FN, VN, EN, EMAP


def _pseudonormal_sign(V, F, normals, P, C, I):
    """igl.pseudonormal_test for every point at once: the normal of the closest feature (face, edge or vertex,
    from the closest point's barycentric coordinates in its face I) against P - C: -1 inside, +1 outside."""
    FN, VN, EN, EMAP = normals
    A, B, Cc = V[F[I, 0]], V[F[I, 1]], V[F[I, 2]]
    v0, v1, v2 = B - A, Cc - A, C - A
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - b1 - b2, b1, b2], axis=1)
    zero = bary < 1e-12
    nz = zero.sum(1)
    N = FN[I].copy()
    # an edge: the corner opposite it is at zero; libigl's EMAP numbers face edges by their opposite corner
    e = nz == 1
    N[e] = EN[EMAP[I[e] + len(F) * np.argmax(zero[e], axis=1)]]
    vtx = nz >= 2
    N[vtx] = VN[F[I[vtx], np.argmax(~zero[vtx], axis=1)]]
    return np.where(((P - C) * N).sum(1) < 0, -1.0, 1.0)


def libigl_peer(hands, parts, frames, sign):
    """libigl: hand vertices against each part's AABB tree (built once, canonical frame), signed by the
    pseudonormal or the fast winding number; part vertices against the posed hand's faces as one mesh
    (igl.signed_distance with the band as its bounds: a tree per frame, the hand deforms)."""
    import igl

    kind = {"pseudonormal": igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL,
            "fwn": igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER}[sign]
    trees = {}
    for p, tr in parts.items():
        V, F = np.asarray(tr.mesh.vertices, np.float64), np.asarray(tr.mesh.faces, np.int64)
        tree = igl.AABB()
        tree.init(V, F)
        trees[p] = (V, F, tree, _feature_normals(V, F) if sign == "pseudonormal" else None)
    got = {(side, p): ([], []) for side in hands for p in parts}
    for f in frames:
        for side, h in hands.items():
            HV, HF = np.asarray(h.vertices[f], np.float64), np.asarray(h.faces, np.int64)
            for p, tr in parts.items():
                V, F, tree, normals = trees[p]
                q = (h.vertices[f] - tr.t[f]) @ tr.R[f]
                sq, I, C = tree.squared_distance(V, F, q)
                if sign == "pseudonormal":
                    s = _pseudonormal_sign(V, F, normals, q, C, I)
                else:
                    s = np.where(igl.fast_winding_number(V, F, q) > 0.5, -1.0, 1.0)
                got[side, p][0].append(s * np.sqrt(sq))
                pw = tr.mesh.vertices @ tr.R[f].T + tr.t[f]
                d, _, _, _ = igl.signed_distance(np.asarray(pw, np.float64), HV, HF, sign_type=kind,
                                                 lower_bound=-MAX_D, upper_bound=MAX_D)
                got[side, p][1].append(d)
    return {k: (np.array(a), np.array(b)) for k, (a, b) in got.items()}


def open3d_peer(hands, parts, frames):
    """Open3D's RaycastingScene (float32): a scene per part built once (canonical frame), one scene per hand
    shell per frame (a scene's signed distance assumes one closed surface), the minimum over shells."""
    import open3d as o3d

    def scene_of(V, F):
        sc = o3d.t.geometry.RaycastingScene()
        sc.add_triangles(o3d.core.Tensor(np.asarray(V, np.float32)), o3d.core.Tensor(np.asarray(F, np.uint32)))
        return sc

    sd = lambda sc, P: sc.compute_signed_distance(o3d.core.Tensor(np.asarray(P, np.float32)), nthreads=1).numpy()
    pscenes = {p: scene_of(tr.mesh.vertices, tr.mesh.faces) for p, tr in parts.items()}
    got = {(side, p): ([], []) for side in hands for p in parts}
    for f in frames:
        for side, h in hands.items():
            hscenes = [scene_of(h.vertices[f], F) for F in _raw_shells(h)]
            for p, tr in parts.items():
                got[side, p][0].append(sd(pscenes[p], (h.vertices[f] - tr.t[f]) @ tr.R[f]))
                pw = tr.mesh.vertices @ tr.R[f].T + tr.t[f]
                got[side, p][1].append(np.min([sd(sc, pw) for sc in hscenes], axis=0))
    return {k: (np.array(a), np.array(b)) for k, (a, b) in got.items()}


def _raw_shells(h):
    """The hand's faces as the user has them (no caps: the left hand's wrist stays open), split per shell."""
    topo = h.surface.topo
    raw = topo.faces[(topo.faces < h.vertices.shape[1]).all(axis=1)]   # cap faces use the cap centres
    shell = topo.vertex_shell[raw[:, 0]]
    return [raw[shell == s] for s in range(topo.n_shells)]


def fcl_point_peer(hands, parts, frames):
    """python-fcl per point: the unsigned distance to each shell by fcl.distance (a BVH per part, built
    once; one per hand shell per frame), signed by articap's inside test (fcl has none), the minimum over
    shells (articap.solvers.fcl_engine, the code `articap contact --check` runs). -> (results, seconds by
    query kind {"hand": s, "part": s})."""
    from articap.solvers import fcl_engine as fe

    models = {p: fe.shell_models(tr.surface.topo, tr.surface.vertices) for p, tr in parts.items()}
    got = {(side, p): ([], []) for side in hands for p in parts}
    secs = {"hand": 0.0, "part": 0.0}
    for f in frames:
        for side, h in hands.items():
            topo = h.surface.topo
            hposed = posed_surface(topo, h.vertices[f], deforming=True)
            t0 = time.perf_counter()
            hmodels = fe.shell_models(topo, h.vertices[f])
            secs["part"] += time.perf_counter() - t0
            for p, tr in parts.items():
                ps = tr.surface
                q = (h.vertices[f] - tr.t[f]) @ tr.R[f]
                t0 = time.perf_counter()
                u = fe.unsigned_to_shells(models[p], q, MAX_D)
                secs["hand"] += time.perf_counter() - t0
                got[side, p][0].append(fe.union_signed(u, fe.shell_signs(ps.topo, None, q, MAX_D, deforming=False,
                                                                         posed=ps.posed), MAX_D))
                pw = ps.vertices @ tr.R[f].T + tr.t[f]
                t0 = time.perf_counter()
                u = fe.unsigned_to_shells(hmodels, pw, MAX_D)
                secs["part"] += time.perf_counter() - t0
                got[side, p][1].append(fe.union_signed(u, fe.shell_signs(topo, None, pw, MAX_D, deforming=True,
                                                                         posed=hposed), MAX_D))
    return {k: (np.array(a), np.array(b)) for k, (a, b) in got.items()}, secs


def articap_rings(hands, parts, frames, reach):
    """articap's intersection rings of every hand-part pair on the frames (given the distances' reaches,
    which the labels compute anyway) -> {(side, part): (ring_h (n, V), ring_p (n, Vp))}."""
    out = {}
    for side, h in hands.items():
        topo = h.surface.topo
        for p, tr in parts.items():
            q = to_canonical(tr.R[frames], tr.t[frames], h.vertices[frames])
            r_h, r_p = reach[side, p]
            out[side, p] = intersection_rings(topo.with_caps(q), topo.faces, h.vertices.shape[1], r_h, tr.surface, r_p)
    return out


def fcl_rings(hands, parts, frames):
    """FCL's collide with contacts on the same capped meshes: the crossing triangle pairs -> ring masks."""
    import fcl

    from articap.solvers import fcl_engine as fe

    whole = {p: fe.bvh(tr.surface.posed.verts[0], tr.surface.topo.faces) for p, tr in parts.items()}
    out = {(side, p): ([], []) for side in hands for p in parts}
    for f in frames:
        for side, h in hands.items():
            topo = h.surface.topo
            hobj = fcl.CollisionObject(fe.bvh(topo.with_caps(h.vertices[f]), topo.faces), fcl.Transform())
            for p, tr in parts.items():
                pobj = fcl.CollisionObject(whole[p], fcl.Transform(np.asarray(tr.R[f], np.float64), np.asarray(tr.t[f], np.float64)))
                res = fcl.CollisionResult()
                fcl.collide(hobj, pobj, fcl.CollisionRequest(num_max_contacts=fe.MAX_CONTACTS, enable_contact=True), res)
                pairs = np.array([(c.b1, c.b2) for c in res.contacts], dtype=np.int64).reshape(-1, 2)
                rh, rp = fe.ring_masks(topo.faces, h.vertices.shape[1], tr.surface.topo.faces, len(tr.surface.vertices),
                                       pairs[:, 0], pairs[:, 1])
                out[side, p][0].append(rh)
                out[side, p][1].append(rp)
    return {k: (np.array(a), np.array(b)) for k, (a, b) in out.items()}


def agreement(ref, got, rows):
    """The peer's values against articap's on articap's rows `rows` -> (max |difference| within the band,
    values differing by more than 1 um there, sign disagreements (hand vertices, part vertices), values in
    the band)."""
    diff, over, signs, band_n = 0.0, 0, [0, 0], 0
    for k, pair in got.items():
        for kind, (a, b) in enumerate(zip(ref[k], pair)):
            if b is None or a is None:
                continue
            a = a[rows].astype(np.float64)
            b = np.clip(np.asarray(b, np.float64), -MAX_D, MAX_D)
            band = (np.abs(a) < MAX_D) | (np.abs(b) < MAX_D)
            band_n += int(band.sum())
            if band.any():
                e = np.abs(a - b)[band]
                diff = max(diff, float(e.max()))
                over += int((e > 1e-6).sum())
            signs[kind] += int(((a < 0) != (b < 0)).sum())
    return diff, over, tuple(signs), band_n


def agreement_text(ref, got, rows) -> str:
    diff, over, (s_h, s_p), band = agreement(ref, got, rows)
    return (f"{len(rows)} frames: max |diff| {1e6 * diff:.3f} um in band, {over} over 1 um, wrong signs {s_h + s_p} "
            f"of {band} in band ({s_h} hand vertices, {s_p} part vertices)")


PEER_SAYS = {
    "libigl pseudonormal": "unsigned distance exact; sign by the closest feature's pseudonormal, wrong inside "
                           "overlapping shells (it sees the soup, not the union); depth to the nearest face of any "
                           "shell, not the union's; open wrist taken as it is; no band (bounds only clamp)",
    "libigl fast winding": "unsigned distance exact; sign by the fast winding number, right in overlapping shells "
                           "and at the open wrist; depth to the nearest face of any shell, not the union's",
    "Open3D raycasting": "float32; one scene per shell so the union is right (minimum over shells); sign by ray "
                         "parity, which assumes closed shells (the open palm is not: a ray out through the wrist "
                         "would miscount); no band",
    "python-fcl per point": "unsigned distance only (sign borrowed from articap's inside test), per shell and "
                            "point; no band, no union (taken here as articap takes it)",
    "trimesh": "closest_point + contains (ray parity) per capped shell: right sign and union as given here, "
               "caps and shells from articap's topology; closest_point breaks near-ties with a tolerance on squared "
               "distances (off by up to ~20 um within 0.1 mm of the surface); no band",
}


def peer_lines(hands, parts, T):
    """The side-by-side comparison (module docstring): one line per peer, one skip line per missing one."""
    lines = []
    frames = np.arange(min(T, 10))
    # articap, one thread (its kernels are single-threaded; the threads of contact_sequence are frames)
    t_h, _ = best_of(lambda: articap_distances(hands, parts, frames, ("hand",)), repeat=3)
    t_p, _ = best_of(lambda: articap_distances(hands, parts, frames, ("part",)), repeat=3)
    ref, reach = articap_distances(hands, parts, np.arange(T))
    t_art = (t_h + t_p) / len(frames)
    n_hand = sum(h.vertices.shape[1] for h in hands.values()) * len(parts)
    n_part = sum(len(tr.mesh.vertices) for tr in parts.values()) * len(hands)
    lines.append(f"peers (signed distances only, one thread; {n_hand} hand-vertex and {n_part} part-vertex queries a "
                 f"frame; agreement with articap within the {1e3 * MAX_D:g} mm band):")
    lines.append(f"  articap kernel            {1e3 * t_art:8.2f} ms/frame   ({1e6 * t_h / len(frames) / n_hand:.2f} us a "
                 f"hand vertex, {1e6 * t_p / len(frames) / n_part:.2f} us a part vertex)")

    def line(name, seconds, got, rows, extra=""):
        lines.append(f"  {name:<25} {1e3 * seconds:8.2f} ms/frame   x{seconds / t_art:.1f} articap's; "
                     f"{agreement_text(ref, got, rows)}{extra}")
        lines.append(f"  {'':<25} computes: {PEER_SAYS[name]}")

    try:
        import igl  # noqa: F401
    except ImportError:
        lines.append("  libigl: skipped (pip install libigl)")
    else:
        for sign, name in (("pseudonormal", "libigl pseudonormal"), ("fwn", "libigl fast winding")):
            t, got = best_of(lambda: libigl_peer(hands, parts, frames, sign), repeat=2)
            line(name, t / len(frames), got, frames)
    try:
        import open3d  # noqa: F401
    except ImportError:
        lines.append("  Open3D raycasting: skipped (pip install open3d-cpu)")
    else:
        few = frames[:4]
        t, got = best_of(lambda: open3d_peer(hands, parts, few), repeat=1)
        line("Open3D raycasting", t / len(few), got, few)
    try:
        import fcl  # noqa: F401
    except ImportError:
        lines.append("  python-fcl: skipped (pip install 'articap[fcl]')")
    else:
        one = frames[:1]
        t0 = time.perf_counter()
        got, secs = fcl_point_peer(hands, parts, one)
        t = time.perf_counter() - t0
        line("python-fcl per point", t / len(one), got, one,
             f"; {1e6 * secs['hand'] / n_hand:.1f} us a hand vertex, {1e6 * secs['part'] / n_part:.1f} us a part vertex")
        t_ring, ours = best_of(lambda: articap_rings(hands, parts, frames, {k: (r[0][frames], r[1][frames])
                                                                            for k, r in reach.items()}), repeat=3)
        t_fcl, theirs = best_of(lambda: fcl_rings(hands, parts, frames), repeat=2)
        differ = sum(int((a != b).sum()) for k in ours for a, b in zip(ours[k], theirs[k]))   # hand and part masks
        ring_v = sum(int(a.sum()) for k in ours for a in ours[k])
        lines.append(f"  python-fcl collide        {1e3 * t_fcl / len(frames):8.2f} ms/frame   x{t_fcl / t_ring:.1f} "
                     f"articap's rings ({1e3 * t_ring / len(frames):.2f} ms/frame; {len(frames)} frames, the hand's BVH built per "
                     f"frame); ring vertices {ring_v} articap, {differ} differ")
        lines.append(f"  {'':<25} computes: crossing triangle pairs with contacts, the same as articap's rings; no "
                     "distances, no labels")
    return lines, ref, t_art


def main() -> int:
    T = 60
    hands, parts, where = scene(T)
    nv = {p: len(tr.mesh.vertices) for p, tr in parts.items()}
    n = thread_count()   # every core (or $ARTICAP_THREADS): what `articap contact` uses
    labels = lambda k: contact_sequence(hands, parts, threads=k)
    fields = lambda k: interaction_fields(hands, parts, threads=k)
    t_fast, out = best_of(lambda: labels(n), repeat=3)
    t_one, _ = best_of(lambda: labels(1), repeat=2)
    cpu_one, _ = best_of(lambda: labels(1), repeat=2, clock=time.process_time)
    n_base = 3
    t0 = time.perf_counter()
    tri = trimesh_baseline(hands, parts, range(n_base))
    t_base = (time.perf_counter() - t0) / n_base
    peers, ref, t_art = peer_lines(hands, parts, T)
    t_fields, _ = best_of(lambda: fields(n), repeat=6)   # 0.1 s a run: more runs, a steadier minimum
    t_fields_one, _ = best_of(lambda: fields(1), repeat=6)
    cpu_fields, _ = best_of(lambda: fields(1), repeat=2, clock=time.process_time)
    fps = T / t_fast
    contact = {k: int((out[k] > 0).sum()) for k in ("left_part", "right_part", "base_hand", "moving_hand")}
    print(f"scene: {where}, {nv} vertices per part, two open hands (806 vertices), {T} frames; labels {contact}")
    print(f"articap contact_sequence  {fps:8.1f} frames/s   on {n} thread(s) ({target(fps, '>=', 200)}); one thread "
          f"{T / t_one:.1f} frames/s ({1e3 * cpu_one / T:.2f} ms CPU per frame), x{t_one / t_fast:.2f} on {n}")
    print(f"trimesh closest+contains  {1 / t_base:8.2f} frames/s   ({n_base} frames, one thread)")
    print(f"ratio                     {t_base * fps:8.1f} x       ({target(t_base * fps, '>=', 20, 'x')}; one thread against one: "
          f"{t_base * T / t_one:.0f} x)")
    print(f"interaction fields        {T / t_fields:8.1f} frames/s   on {n} thread(s) ({target(T / t_fields, '>=', 1000)}); one thread "
          f"{T / t_fields_one:.1f} frames/s ({1e3 * cpu_fields / T:.2f} ms CPU per frame), x{t_fields_one / t_fields:.2f} "
          f"on {n}")
    for line in peers:
        print(line)
    print(f"  {'trimesh':<25} {1e3 * t_base:8.2f} ms/frame   x{t_base / t_art:.0f} articap's; "
          f"{agreement_text(ref, tri, np.arange(n_base))}")
    print(f"  {'':<25} computes: {PEER_SAYS['trimesh']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
