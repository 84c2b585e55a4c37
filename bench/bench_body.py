"""Body fit speed (articap.solvers.body_fit): stage II frames/s on one core, stage I seconds, and stage II
against scipy.optimize.least_squares with 2-point finite-difference Jacobians per frame on the same frames
and the same cost (bench_hands.baseline), with the accuracy of both against the truth; each figure is
printed with its target and verdict (_timing.target).

Capture: the simulated subjects' body (articap.sim.bodies.body_model: the stand-in body until the open body
is in the package), a sampled shape, 20 s of reach-and-hold at 120 Hz, 0.5 mm noise, 5 % gaps. One core
(BLAS threads pinned to 1).
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import sys
import time

import numpy as np
from _timing import target
from bench_hands import baseline

from articap.geometry.rotations import axis_angle_to_matrix, log_so3
from articap.sim.bodies import body_model, reach_hold_motion, simulate_body
from articap.solvers.body_fit import BODY_FIT, body_rig, fit_body_sequence, fit_body_shape
from articap.solvers.evaluation import mpjpe, rest_shape_error
from articap.solvers.kinematics import positions
from articap.solvers.lbs import forward
from articap.solvers.rig_fit import observations, solved_pose
from articap.solvers.tracking import TrackResult, init_frames

RATE = 120.0


def main() -> int:
    rng = np.random.default_rng(2026)
    model, layout = body_model()
    shape = rng.normal(size=model.n_shape)
    pose, trans = reach_hold_motion(model, int(20 * RATE), RATE, rng)
    stream, truth = simulate_body(model, layout, pose, shape, trans, RATE, rng, noise=0.0005)
    brig0 = body_rig(model, layout)
    obs_all = observations(stream, brig0.rig)
    print(f"capture: body {model.name} ({model.n_joints} joints, {len(brig0.keep)} in the solve), {len(obs_all)} frames "
          f"at {RATE:g} Hz, {brig0.rig.n_markers} markers, 0.5 mm noise, {(~np.isfinite(obs_all).all(-1)).mean():.0%} "
          "gaps; one core")

    t0 = time.perf_counter()
    brig, info = fit_body_shape(brig0, [obs_all])
    t1 = time.perf_counter() - t0
    print(f"stage I: {t1:.2f} s ({target(t1, '<', 60, ' s')}; {len(info['frames'])} frames, {info['iterations']} "
          f"iterations), shape error {rest_shape_error(model, brig.shape, shape) * 1e3:.2f} mm")

    fit_body_sequence(brig, obs_all[:120])   # warm-up (imports, caches)
    t0 = time.perf_counter()
    fit = fit_body_sequence(brig, obs_all)
    t2 = time.perf_counter() - t0
    fps = len(obs_all) / t2
    err, _ = mpjpe(fit.joints, truth["joints"], fit.valid)
    v = fit.valid
    vert = np.linalg.norm(forward(model, fit.pose[v][::10], fit.shape, fit.trans[v][::10]).vertices
                          - forward(model, pose[v][::10], shape, trans[v][::10]).vertices, axis=-1).mean()
    print(f"stage II, whole capture: {fps:.0f} frames/s ({target(fps, '>=', 120)}), marker RMS "
          f"{fit.marker_rms * 1e3:.3f} mm, MPJPE {err * 1e3:.2f} mm, vertex {vert * 1e3:.2f} mm, valid {v.mean():.1%}")

    N = 240   # head to head on the same frames, the same warm start for frame 0
    obs = obs_all[:N]
    t0 = time.perf_counter()
    ours = fit_body_sequence(brig, obs)
    t_ours = time.perf_counter() - t0
    R0, tr0 = init_frames(brig.rig, obs[:1], BODY_FIT)
    x0 = np.concatenate([log_so3(R0[0]).ravel(), tr0[0]])
    t0 = time.perf_counter()
    xb, nfev = baseline(brig.rig, obs, BODY_FIT, x0)
    t_base = time.perf_counter() - t0
    Jr = len(brig.keep)
    R = axis_angle_to_matrix(xb[:, :3 * Jr].reshape(N, Jr, 3))
    res = TrackResult(R, xb[:, 3 * Jr:], np.ones(N, bool), np.zeros(N, int), np.zeros(N), np.zeros(obs.shape))
    base_joints = solved_pose(model, res, brig.shape, brig.keep)[2]
    base_rms = float(np.sqrt(np.nanmean(((positions(brig.rig.kinematics(), R, xb[:, 3 * Jr:]) - obs) ** 2).sum(-1))))
    e_ours = mpjpe(ours.joints, truth["joints"][:N])[0]
    e_base = mpjpe(base_joints, truth["joints"][:N])[0]
    ratio = t_base / t_ours
    print(f"same {N} frames: ours {N / t_ours:.0f} frames/s (RMS {ours.marker_rms * 1e3:.3f} mm, MPJPE "
          f"{e_ours * 1e3:.2f} mm) | scipy least_squares lm 2-point {N / t_base:.1f} frames/s (RMS "
          f"{base_rms * 1e3:.3f} mm, MPJPE {e_base * 1e3:.2f} mm, {nfev / N:.0f} evaluations/frame)")
    print(f"ratio (same frames): {ratio:.1f}x ({target(ratio, '>=', 20, 'x')})")
    ok = fit.marker_rms <= 1e-3 and err <= 5e-3 and e_ours <= e_base + 0.5e-3
    if not ok:
        print("FAIL: accuracy outside RMS <= 1 mm, MPJPE <= 5 mm, or worse than the baseline on the same frames")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
