"""Contact labels and interaction fields for two open hands grasping a two-part object of ~4000 vertices per
part (ARCTIC's box meshes from ../shared/data subdivided, else the procedural box), per frame.

articap's contact_sequence against trimesh.proximity.closest_point + contains on the same queries (every
hand vertex against each part, every part vertex against each hand shell; same process, same frames).
Prints frames/s of each and the ratio; targets: >= 200 frames/s and >= 20x; interaction fields >= 1000
frames/s. articap runs on every core (as `articap contact` does; ARTICAP_THREADS=1 for one), and on one
thread in the same run; trimesh on one."""
import os
import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from _timing import best_of, target
from scipy.spatial.transform import Rotation

from articap.solvers.contact import HandSurface, HandTrack, PartSurface, PartTrack, contact_sequence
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


def scene(T, seed=0):
    rng = np.random.default_rng(seed)
    meshes, where = part_meshes()
    R = Rotation.random(T, random_state=seed).as_matrix()
    t = rng.uniform(-0.2, 0.2, (T, 3))
    hands = {}
    for k, side in enumerate(("left", "right")):
        model = open_hand(side, flat_hand_mean=False)  # the relaxed, grasp-like hand
        v = forward(model, rng.normal(scale=0.1, size=(T, 48))).vertices
        out = np.empty_like(v)
        part = meshes[("base", "moving")[k]]
        for f in range(T):
            pts, fid = trimesh.sample.sample_surface(part, 1, seed=seed * 1000 + 2 * f + k)
            target = pts[0] + part.face_normals[fid[0]] * rng.uniform(-0.006, 0.002)  # touching or penetrating
            w = v[f] - v[f, model.tip_vertices[1]] + target
            out[f] = w @ R[f].T + t[f]
        hands[side] = HandTrack(out, model.faces, np.ones(T, bool), HandSurface.from_faces(model.faces, len(model.v_template)))
    parts = {p: PartTrack(m, R, t, np.ones(T, bool), PartSurface.from_mesh(m, p)) for p, m in meshes.items()}
    return hands, parts, where


def trimesh_baseline(hands, parts, frames):
    """The same queries with trimesh: closest_point + contains per part and per hand shell, per frame."""
    for f in frames:
        for side, h in hands.items():
            topo = h.surface.topo
            v = topo.with_caps(h.vertices[f])
            shells = [trimesh.Trimesh(v, topo.faces[topo.shell_of_face == s], process=False) for s in range(topo.n_shells)]
            for p, tr in parts.items():
                pm = trimesh.Trimesh(tr.mesh.vertices @ tr.R[f].T + tr.t[f], tr.surface.topo.faces, process=False)
                trimesh.proximity.closest_point(pm, h.vertices[f])
                pm.contains(h.vertices[f])
                for m in shells:
                    trimesh.proximity.closest_point(m, pm.vertices)
                    m.contains(pm.vertices)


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
    trimesh_baseline(hands, parts, range(n_base))
    t_base = (time.perf_counter() - t0) / n_base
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
