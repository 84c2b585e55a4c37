"""`articap new-object --mesh`: the marker-to-mesh ICP's one distance call, articap's kernel against libigl's.

register_to_meshes asks, every Gauss-Newton step and for all 96 starts at once, the signed distance of each
marker guess to its part and the outward normal there. articap answers with its own exact kernel
(articap.geometry.surfaces, prepared once per part; the normal as the distance's gradient, 7 queries a
point); libigl answers with igl.signed_distance (pseudonormal; its AABB tree built inside each call, the
Python API takes no tree), what new-object runs (articap.calib.new_object.igl_residual). Target: articap at
least as fast (ratio >= 1x) to replace libigl there; it is not, so libigl stays (README, new-object). Same process, same guesses: the time of one call and of the whole registration,
their ratio, and how far apart the two registrations put the markers. The scene is the simulated
scissors (procedural, both parts) of tests/test_new_object.py, and the ARCTIC box when ../shared/data has it."""
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("IGL_NUM_THREADS", "1")   # one thread each
import numpy as np
import trimesh
from _timing import best_of, target
from scipy.spatial.transform import Rotation

from articap.calib.new_object import igl_residual, register_to_meshes

DATA = Path(os.environ.get("ARTICAP_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")


#: central-difference step of the distance's gradient (the normal), metres
GRADIENT_STEP = 1e-7


class ArticapResidual:
    """For guesses x (S, M, 3): signed distance to each marker's part minus offset (S, M) metres (negative: too
    close or inside) and the unit outward normal at the closest surface point (S, M, 3): the gradient of the
    signed distance (central differences), which is the closest face's normal wherever the closest point
    is inside a face. Each part's surface is prepared once (articap.geometry.surfaces)."""

    def __init__(self, meshes: dict, parts):
        from articap.geometry.surfaces import posed_surface
        from articap.geometry.topology import SurfaceTopology

        self.surfaces = {}
        for q in parts:
            V = np.asarray(meshes[q].vertices, dtype=np.float64)
            topo = SurfaceTopology.from_faces(np.asarray(meshes[q].faces, dtype=np.int64), len(V), str(q))
            from scipy.spatial import cKDTree

            self.surfaces[q] = (posed_surface(topo, V), cKDTree(V))

    def __call__(self, x, parts, offset):
        from articap.geometry.surfaces import signed_distance

        res = np.empty(x.shape[:2])
        nrm = np.empty_like(x)
        h = GRADIENT_STEP
        steps = np.concatenate([np.zeros((1, 3)), h * np.eye(3), -h * np.eye(3)])   # (7, 3)
        for q, (surf, tree) in self.surfaces.items():
            m = parts == q
            pts = x[:, m].reshape(-1, 3)
            # the band: exact wherever these points are (the nearest vertex is no nearer than the surface)
            band = 1.01 * float(tree.query(pts)[0].max()) + 2 * h + 1e-6
            d = signed_distance(surf, (pts[None] + steps[:, None]).reshape(-1, 3), None, band).reshape(7, -1)
            g = (d[1:4] - d[4:7]).T / (2 * h)
            nrm[:, m] = (g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)).reshape(len(x), -1, 3)
            res[:, m] = (d[0] - offset).reshape(len(x), -1)
        return res, nrm


def scenes():
    from articap.sim.objects import procedural_objects

    sim = procedural_objects()["scissors"].object
    yield "procedural scissors", dict(sim.meshes), sim.marker_positions, np.array(sim.marker_parts)
    box = DATA / "arctic" / "objects" / "box"
    if (box / "bottom.obj").exists():
        meshes = {"base": trimesh.load(box / "bottom.obj", process=False), "moving": trimesh.load(box / "top.obj", process=False)}
        rng = np.random.default_rng(3)
        pts, parts = [], []
        for q, m in meshes.items():   # 5 markers a part, 1.5 mm off the surface
            p, f = trimesh.sample.sample_surface(m, 5, seed=int(rng.integers(1 << 30)))
            pts.append(p + 0.0015 * m.face_normals[f])
            parts += [q] * 5
        yield "ARCTIC box", meshes, np.concatenate(pts), np.array(parts)


def main() -> int:
    for name, meshes, markers, parts in scenes():
        R = Rotation.random(random_state=4).as_matrix()
        world = markers @ R.T + np.array([0.3, -0.1, 0.8])
        nf = {q: len(m.faces) for q, m in meshes.items()}
        ours = ArticapResidual(meshes, np.unique(parts))
        theirs = igl_residual(meshes)   # what new-object runs
        x = world[None] + np.random.default_rng(0).normal(scale=0.02, size=(96, 1, 3))   # 96 guesses, 2 cm off
        t_ours, (r1, n1) = best_of(lambda: ours(x, parts, 0.0015), repeat=5)
        t_igl, (r2, n2) = best_of(lambda: theirs(x, parts, 0.0015), repeat=5)
        cos = (n1 * n2).sum(-1)
        t0 = time.perf_counter()
        a = register_to_meshes(world, parts, meshes, offset=0.0015, residual=ours)
        t_reg = time.perf_counter() - t0
        t0 = time.perf_counter()
        b = register_to_meshes(world, parts, meshes, offset=0.0015)
        t_reg_igl = time.perf_counter() - t0
        apart = np.linalg.norm((world @ a.R.T + a.t) - (world @ b.R.T + b.t), axis=1).max()
        print(f"{name} ({nf} faces, {len(parts)} markers, 96 starts):")
        assert np.isfinite(r1).all() and np.isfinite(r2).all()
        print(f"  one call      articap {1e3 * t_ours:7.2f} ms   libigl {1e3 * t_igl:7.2f} ms   x{t_igl / t_ours:.2f} "
              f"({target(t_igl / t_ours, '>=', 1, 'x')}); distances differ by {np.abs(r1 - r2).max():.1e} m, "
              f"normals by {np.degrees(np.arccos(np.clip(cos.min(), -1, 1))):.2f} deg at most "
              f"(median {np.degrees(np.arccos(np.clip(np.median(cos), -1, 1))):.4f})")
        print(f"  registration  articap {t_reg:7.3f} s    libigl {t_reg_igl:7.3f} s    x{t_reg_igl / t_reg:.2f}; "
              f"RMS {a.rms_mm:.4f} / {b.rms_mm:.4f} mm, markers {1e3 * apart:.4f} mm apart")
    return 0


if __name__ == "__main__":
    sys.exit(main())
