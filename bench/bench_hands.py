"""Stage II throughput for one hand (23 markers) against scipy.optimize.least_squares with 2-point
finite-difference Jacobians on the same frames and the same cost, in one run; plus stage I time.

Capture: the open hand (relaxed mean pose) driven by ARCTIC's laptop_use_01 right-hand poses
(resampled 30 -> 120 Hz) when ../shared/data is present, else a procedural grasp-and-release;
0.3 mm noise, 10% gaps. Both solvers see the fitted subject (stage I) and the same warm start
(the previous frame's solution). Runs on one core (BLAS threads pinned to 1).

Baseline cost, identical to stage II's: sum over seen markers of Geman-McClure rho(|r_m|^2) (each
marker's residual rescaled by sqrt(rho)/|r| so that plain least squares minimises it), the pose
prior and the velocity term to the previous frame's solution, parameterised by axis-angle.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import sys
import time
from pathlib import Path

import numpy as np
from _timing import target

ROOT = Path(__file__).resolve().parents[1]

from articap.geometry.rotations import axis_angle_to_matrix, log_so3, matrix_to_axis_angle
from articap.sim.hands import arctic_hand_poses, grasp_release_motion, resample_hand_poses, simulate_hands
from articap.solvers.evaluation import mpjpe
from articap.solvers.hand_fit import fit_sequence, fit_shape, hand_observations, hand_rig
from articap.solvers.hand_layout import default_hand_layout
from articap.solvers.hand_models import load_hand_model
from articap.solvers.kinematics import positions
from articap.solvers.lbs import forward
from articap.solvers.marker_rig import marker_positions
from articap.solvers.marker_solve import FitConfig
from articap.solvers.tracking import init_frames

RATE = 120.0
ARCTIC = (Path(os.environ.get("ARTICAP_DATA") or ROOT.parent / "shared" / "data")
          / "arctic" / "sequences" / "s1" / "laptop_use_01.mano.npy")


def capture(seconds: float, rng):
    model = load_hand_model("open", "right", flat_hand_mean=False)
    layout = default_hand_layout(model, "right")
    if ARCTIC.is_file():
        a = arctic_hand_poses(ARCTIC)["right"]
        n = int(seconds * 30) + 1
        pose, trans = resample_hand_poses(a["pose"][:n], a["trans"][:n], 30.0, RATE)
        shape, source = a["shape"], "ARCTIC laptop_use_01 right hand"
    else:
        pose, trans = grasp_release_motion(int(seconds * RATE), RATE, rng, side="right")
        shape, source = rng.normal(size=10), "procedural grasp-and-release"
    stream, truth = simulate_hands({"right": model}, layout, {"right": pose}, {"right": shape}, {"right": trans},
                                   RATE, rng, noise=0.0003, gap_fraction=0.1)
    return model, layout, stream, truth["right"], shape, source


def scores(model, rig, R_or_pose, t, obs, truth_joints, *, is_pose=False):
    """marker RMS (m) over seen markers and MPJPE (m, root-relative, 21 joints)."""
    T = len(obs)
    pose = R_or_pose if is_pose else matrix_to_axis_angle(R_or_pose).reshape(T, -1) - model.pose_mean
    R = axis_angle_to_matrix((pose + model.pose_mean).reshape(T, -1, 3))
    x = marker_positions(rig, R, t)
    rms = float(np.sqrt(np.nanmean(((x - obs) ** 2).sum(-1))))
    return rms, mpjpe(forward(model, pose, rig.shape, t).joints, truth_joints)[0]


def baseline(rig, obs, cfg, x_init):
    """Sequential scipy least_squares (method 'lm', 2-point finite differences), warm-started."""
    from scipy.optimize import least_squares

    kin = rig.kinematics()
    J = rig.model.n_joints
    mean = kin.pose_mean
    c2 = cfg.robust_scale ** 2
    T = len(obs)
    out = np.zeros((T, 3 * J + 3))
    prev = x_init.copy()
    nfev = 0
    for f in range(T):
        seen = np.isfinite(obs[f]).all(-1)
        y = obs[f][seen]
        Rprev = axis_angle_to_matrix(prev[:3 * J].reshape(1, J, 3))
        tprev = prev[3 * J:]
        has_prev = f > 0

        def fun(x):
            R = axis_angle_to_matrix(x[:3 * J].reshape(1, J, 3))
            t = x[3 * J:].reshape(1, 3)
            r = (positions(kin, R, t)[0][seen] - y)
            s = (r ** 2).sum(-1)
            scale = np.sqrt(c2 / (c2 + s))  # |r| * scale = sqrt(rho_GM(|r|^2))
            parts = [(r * scale[:, None]).ravel(), cfg.pose_prior * (log_so3(R[0, 1:]) - mean[1:]).ravel()]
            if has_prev:
                parts.append(cfg.velocity * log_so3(np.swapaxes(Rprev[0], -1, -2) @ R[0]).ravel())
                parts.append(cfg.velocity_trans * (x[3 * J:] - tprev))
            return np.concatenate(parts)

        sol = least_squares(fun, prev, method="lm", diff_step=None)
        nfev += sol.nfev
        out[f] = sol.x
        prev = sol.x
    return out, nfev


def main() -> int:
    rng = np.random.default_rng(2024)
    model, layout, stream, truth, shape, source = capture(10.0, rng)
    cfg = FitConfig()
    rig0 = hand_rig(model, layout, "right")
    obs_all = hand_observations(stream, rig0)
    print(f"capture: {source}, {len(obs_all)} frames at {RATE:g} Hz, {rig0.n_markers} markers, 0.3 mm noise, "
          f"{(~np.isfinite(obs_all).all(-1)).mean():.0%} gaps; one core")

    t0 = time.perf_counter()
    rig, info = fit_shape(rig0, [obs_all], cfg, rates=RATE)
    t_stage1 = time.perf_counter() - t0
    v = model.v_template
    rel = lambda b: (v + model.shapedirs @ b) - (model.J_regressor @ (v + model.shapedirs @ b))[0]
    shape_err = float(np.linalg.norm(rel(rig.shape) - rel(shape), axis=1).mean())
    print(f"stage I: {t_stage1:.2f} s ({target(t_stage1, '<', 10, ' s')}; {len(info['frames'])} frames, "
          f"{info['iterations']} iterations), "
          f"rest-pose vertex error {shape_err * 1e3:.2f} mm")

    # stage II on the whole capture (throughput at a realistic length)
    fit_sequence(rig, obs_all[:120], cfg, "right")  # warm-up (imports, caches)
    t0 = time.perf_counter()
    full = fit_sequence(rig, obs_all, cfg, "right")
    t_full = time.perf_counter() - t0
    e = np.linalg.norm((full.joints - full.joints[:, :1]) - (truth["joints"] - truth["joints"][:, :1]), axis=-1)
    fps_full = len(obs_all) / t_full
    print(f"stage II, whole capture: {fps_full:.0f} frames/s ({target(fps_full, '>=', 200)}), marker RMS {full.marker_rms * 1e3:.3f} mm, "
          f"MPJPE {e[full.valid].mean() * 1e3:.2f} mm, valid {full.valid.mean():.1%}")

    # head to head on the same frames: the first N frames
    N = 240
    obs = obs_all[:N]
    tj = truth["joints"][:N]
    t0 = time.perf_counter()
    ours = fit_sequence(rig, obs, cfg, "right")
    t_ours = time.perf_counter() - t0
    ours_rms, ours_mpjpe = ours.marker_rms, float(np.linalg.norm(
        (ours.joints - ours.joints[:, :1]) - (tj - tj[:, :1]), axis=-1).mean())
    # the baseline gets the same start for frame 0 (our scratch initialisation) and warm starts after
    R0, t0_ = init_frames(rig, obs[:1], cfg)
    x0 = np.concatenate([log_so3(R0[0]).ravel(), t0_[0]])
    t0 = time.perf_counter()
    xb, nfev = baseline(rig, obs, cfg, x0)
    t_base = time.perf_counter() - t0
    J = model.n_joints
    base_pose = xb[:, :3 * J] - model.pose_mean
    base_rms, base_mpjpe = scores(model, rig, base_pose, xb[:, 3 * J:], obs, tj, is_pose=True)
    fps_ours, fps_base = N / t_ours, N / t_base
    print(f"same {N} frames: ours {fps_ours:.0f} frames/s (RMS {ours_rms * 1e3:.3f} mm, MPJPE {ours_mpjpe * 1e3:.2f} mm) | "
          f"scipy least_squares lm 2-point {fps_base:.1f} frames/s (RMS {base_rms * 1e3:.3f} mm, "
          f"MPJPE {base_mpjpe * 1e3:.2f} mm, {nfev / N:.0f} evaluations/frame)")
    print(f"ratio (same frames): {fps_ours / fps_base:.1f}x ({target(fps_ours / fps_base, '>=', 10, 'x')}); "
          f"whole-capture throughput vs baseline: {fps_full / fps_base:.1f}x")

    ok = True
    if not (full.marker_rms <= 1.0e-3 and e[full.valid].mean() <= 3.0e-3 and shape_err <= 2.0e-3):
        print("FAIL: accuracy outside RMS <= 1 mm, MPJPE <= 3 mm, shape <= 2 mm")
        ok = False
    if ours_mpjpe > base_mpjpe + 0.5e-3:
        print("FAIL: stage II is less accurate than the baseline on the same frames")
        ok = False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
