"""Object solve speed: 100 000 frames of a 10-marker object, and a 30 s / 120 Hz axis calibration.

Figures are ratios against a per-frame loop (scipy Rotation.align_vectors for the base pose,
projection for the angle) timed in the same run. One core: BLAS threads pinned to 1, and times are
the process's CPU time (time.process_time, best of 3), so other jobs on a shared machine inflate
them less than wall-clock time would.
Exit 1 if an answer is wrong (not on timing alone).
"""
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import sys
import time

from _timing import best_of, target


def best_of_cpu(fn, n=3):  # CPU time: this bench reports one-core throughput
    return best_of(fn, n, clock=time.process_time)

import numpy as np

from articap.calib.axis import calibrate_object
from articap.sim.captures import random_motion, simulate_calibration, simulate_object_capture
from articap.sim.objects import procedural_objects
from articap.solvers.articulation import marker_angles
from articap.solvers.evaluation import object_errors
from articap.solvers.object_solve import solve_object

N = 100_000
N_LOOP = 5_000


def loop_solve(obj, pos, p, d):
    """The obvious per-frame loop: align_vectors on the visible base markers, then median angle."""
    from scipy.spatial.transform import Rotation

    b, m = obj.part_mask("base"), obj.part_mask("moving")
    src, rest = obj.marker_positions[b], obj.marker_positions[m]
    arti = np.full(len(pos), np.nan)
    for f in range(len(pos)):
        x = pos[f, b]
        ok = np.isfinite(x).all(axis=1)
        if ok.sum() < 3:
            continue
        sb, xb = src[ok].mean(0), x[ok].mean(0)
        rot, _ = Rotation.align_vectors(x[ok] - xb, src[ok] - sb)
        R = rot.as_matrix()
        t = xb - R @ sb
        can = (pos[f, m] - t) @ R
        a = marker_angles(can[None], rest, p, d)[0]
        if np.isfinite(a).any():
            arti[f] = np.nanmedian(a)
    return arti




def main() -> int:
    ok = True
    sim = procedural_objects()["box"]
    obj = sim.object
    rng = np.random.default_rng(0)
    cal_stream, _ = simulate_calibration(sim, 3600, 120.0, rng)
    t_cal, cal = best_of_cpu(lambda: calibrate_object(obj, cal_stream.positions))
    print(f"calibration (CPU s), 30 s at 120 Hz ({len(obj.labels_of('moving'))} moving markers): {t_cal:.3f} s "
          f"({target(t_cal, '<', 2, ' s')})")

    rot, trans = random_motion(N, 120.0, rng)
    arti = np.radians(50) * (1 - np.cos(np.arange(N) / 120.0)) + 0.1
    stream, truth = simulate_object_capture(sim, arti, rot, trans, 120.0, rng)
    pos = stream.positions
    print(f"{N} frames x {pos.shape[1]} markers, 0.3 mm noise, {1 - stream.visible.mean():.1%} gaps")

    t_loop, arti_loop = best_of_cpu(lambda: loop_solve(obj, pos[:N_LOOP], cal.axis_point, cal.axis_direction), n=1)
    fps_loop = N_LOOP / t_loop
    print(f"per-frame loop (align_vectors + projection), {N_LOOP} frames: {fps_loop:,.0f} frames/s")
    for label, kw in (("Kabsch + projection (refine=0)", dict(refine=0)),
                      ("default: + joint 7-dof polish", {})):
        t, sol = best_of_cpu(lambda: solve_object(obj, pos, calib=cal, **kw))
        fps = N / t
        e = object_errors(obj, sol, cal, truth)
        print(f"{label}: {t:.3f} s, {fps:,.0f} frames/s ({target(fps, '>=', 100_000)}), {fps / fps_loop:.1f}x the "
              f"loop ({target(fps / fps_loop, '>=', 10, 'x')}); articulation error {e['arti_mae_deg']:.3f} deg, "
              f"vertices {e['vertex_mean_mm']:.3f} mm, {e['valid']} valid")
        if e["arti_mae_deg"] > 0.3 or e["vertex_mean_mm"] > 0.5 or e["valid"] < 0.95 * N:
            print("  WRONG: accuracy outside articulation 0.3 deg, vertices 0.5 mm, 95% of frames valid")
            ok = False
        if kw.get("refine") == 0:
            diff = np.degrees(np.nanmean(np.abs(sol.arti[:N_LOOP] - arti_loop)))
            print(f"  agrees with the loop's angles to {diff:.4f} deg on average")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
