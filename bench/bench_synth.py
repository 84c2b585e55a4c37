"""Benchmark articap.geometry.meshes (culled vs naive point-mesh distance) and the cost of the default dataset.

Run from the repo root: python bench/bench_synth.py. Exits 1 if the fast distance disagrees with the
naive one (timing alone never fails).
"""
import sys

import numpy as np
import trimesh
from _timing import best_of

from articap.geometry.meshes import point_mesh_distance, point_mesh_distance_naive
from articap.sim.captures import simulate_dataset
from articap.sim.objects import _sample_surface


def main() -> int:
    rng = np.random.default_rng(0)
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.1)  # 1280 faces, ARCTIC meshes have 500
    pts, nrm = _sample_surface(mesh, 3000, rng)
    P = pts + 0.0015 * nrm  # marker candidates: near the surface, the case place_markers asks about
    t_fast, fast = best_of(lambda: point_mesh_distance(P, mesh))
    t_naive, naive = best_of(lambda: point_mesh_distance_naive(P, mesh), repeat=1)
    err = np.abs(fast - naive).max()
    print(f"point_mesh_distance, 3000 points x {len(mesh.faces)} faces: culled {t_fast * 1e3:.0f} ms, "
          f"naive {t_naive * 1e3:.0f} ms, speed-up x{t_naive / t_fast:.1f}, max difference {err:.1e} m")
    t_ds, caps = best_of(lambda: simulate_dataset(seed=0), repeat=1)
    frames = sum(c["stream"].n_frames for c in caps)
    print(f"simulate_dataset (default: 3 objects x 2 captures x 10 s at 120 Hz): {t_ds:.2f} s, "
          f"{frames / t_ds:.0f} frames/s including object construction")
    return 0 if err < 1e-12 else 1


if __name__ == "__main__":
    sys.exit(main())
