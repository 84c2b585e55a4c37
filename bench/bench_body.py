"""Body fit accuracy and speed (articap.solvers.body_fit) against the issue's goals, each figure printed with its
target and verdict (_timing.target): at 0.5 mm marker noise on the exact model, body MPJPE <= 5 mm, mean vertex
error <= 5 mm, marker RMS <= 1 mm, shape <= 3 mm vertex error (rest pose); stage II >= 120 frames/s (real time
at 120 Hz) on one core; stage I < 60 s; stage II >= 20x scipy.optimize.least_squares with 2-point
finite-difference Jacobians per frame on the same frames and the same cost (bench_hands.baseline), with the
accuracy of both against the truth.

Bodies, one after the other in the same run: the open body (articap.solvers.open_body, 54 joints with
fingers, no pose correctives) with the shipped Vicon Plug-in Gait layout (39 markers: head, trunk, arms,
hands, pelvis, legs; articap.sim.bodies.body_model), the joints of segments that carry no marker of their own
(fingers, collars, scapulae, the spine joints between T10 and the pelvis: the markers cannot tell a collar's
turn from a shoulder's, the prior decides) held at rest in the motion; then the stand-in body (sim.stand_in_body: 19 joints, 57 markers,
dense random pose correctives). Capture: a sampled shape, 20 s of reach-and-hold at 120 Hz, 0.5 mm noise, 5 %
gaps. One core (BLAS threads pinned to 1).

Stage II as a sequence estimate (FitConfig.sequence, the pipeline's body_sequence) against the per-frame fit on
each body's capture: >= 120 frames/s, MPJPE no worse, ACC (root-relative joints) at least 2x lower, the fastest
5 % of frames no worse; the same coupled to both hands' joints; and the real Vicon.c3d (when it is on the
machine): the markers' median residual per frame against the sequence estimate, and at held-out samples.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _timing import target
from bench_hands import baseline

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))   # conftest's Vicon.c3d body, as the tests fit it
from conftest import SHARED_DATA  # noqa: E402

from articap.geometry.rotations import axis_angle_to_matrix, log_so3
from articap.sim.bodies import reach_hold_motion, simulate_body
from articap.solvers import marker_solve
from articap.solvers.arctic_metrics import acc_error
from articap.solvers.body_fit import BODY_FIT, body_rig, fit_body_sequence, fit_body_shape
from articap.solvers.evaluation import mpjpe, rest_shape_error
from articap.solvers.kinematics import positions
from articap.solvers.lbs import forward
from articap.solvers.rig_fit import observations, solved_pose
from articap.solvers.tracking import TrackResult, init_frames

RATE = 120.0
FINGERS = ("thumb", "index", "middle", "ring", "pinky")


def open_body_and_layout(rng):
    """The open body, its Plug-in Gait markers, and the joints no marker's vertex mostly follows (held still)."""
    from articap.sim.bodies import body_model

    model, layout = body_model()
    W = np.asarray(model.weights)
    own = {int(np.argmax(W[int(m["vertex"])])) for m in layout.values()}   # segments with a marker of their own
    still = [j for j in range(1, model.n_joints) if j not in own]
    return model, layout, still


def stand_in_and_layout(rng):
    from articap.sim.stand_in_body import stand_in_body, stand_in_layout

    model = stand_in_body()
    return model, stand_in_layout(model), []


def run(what: str, model, layout, still, rng) -> bool:
    brig0 = body_rig(model, layout)
    shape = rng.normal(size=model.n_shape)
    pose, trans = reach_hold_motion(model, int(20 * RATE), RATE, rng, still=still)
    stream, truth = simulate_body(model, layout, pose, shape, trans, RATE, rng, noise=0.0005)
    obs_all = observations(stream, brig0.rig)
    print(f"== {what}: body {model.name} ({model.n_joints} joints, {len(brig0.keep)} in the solve), {len(obs_all)} "
          f"frames at {RATE:g} Hz, {brig0.rig.n_markers} markers, 0.5 mm noise, "
          f"{(~np.isfinite(obs_all).all(-1)).mean():.0%} gaps; one core")

    t0 = time.perf_counter()
    brig, info = fit_body_shape(brig0, [obs_all])
    t1 = time.perf_counter() - t0
    shape_err = rest_shape_error(model, brig.shape, shape)
    print(f"stage I: {t1:.2f} s ({target(t1, '<', 60, ' s')}; {len(info['frames'])} frames, {info['iterations']} "
          f"iterations), shape error {shape_err * 1e3:.2f} mm ({target(shape_err * 1e3, '<=', 3, ' mm')})")

    fit_body_sequence(brig, obs_all[:120])   # warm-up (imports, caches, compiled kernels)
    t0 = time.perf_counter()
    fit = fit_body_sequence(brig, obs_all)
    t2 = time.perf_counter() - t0
    fps = len(obs_all) / t2
    err, _ = mpjpe(fit.joints, truth["joints"], fit.valid)
    v = fit.valid
    vert = np.linalg.norm(forward(model, fit.pose[v][::10], fit.shape, fit.trans[v][::10]).vertices
                          - forward(model, pose[v][::10], shape, trans[v][::10]).vertices, axis=-1).mean()
    print(f"stage II, whole capture: {fps:.0f} frames/s ({target(fps, '>=', 120)}), valid {v.mean():.1%}")
    print(f"accuracy: MPJPE {err * 1e3:.2f} mm ({target(err * 1e3, '<=', 5, ' mm')}), mean vertex error "
          f"{vert * 1e3:.2f} mm ({target(vert * 1e3, '<=', 5, ' mm')}), marker RMS {fit.marker_rms * 1e3:.3f} mm "
          f"({target(fit.marker_rms * 1e3, '<=', 1, ' mm')})")

    seq_ok = sequence_lines(model, brig, obs_all, truth, fit, fps)
    if brig.rig.kinematics().posedirs is None:   # the sparse assembly against the dense one, same frames
        marker_solve.SPARSE_NORMAL = False
        try:
            t0 = time.perf_counter()
            dense = fit_body_sequence(brig, obs_all)
            t3 = time.perf_counter() - t0
        finally:
            marker_solve.SPARSE_NORMAL = True
        d = np.nanmax(np.abs(dense.joints - fit.joints))
        print(f"  dense normal equations (every Jacobian block): {len(obs_all) / t3:.0f} frames/s; chain blocks only "
              f"{t3 / t2:.1f}x faster, joints within {d * 1e3:.1e} mm")
    N = 120   # head to head on the same frames (1 s), the same warm start for frame 0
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
    print(f"ratio (same frames): {ratio:.1f}x ({target(ratio, '>=', 20, 'x')}); whole-capture throughput vs "
          f"baseline: {fps / (N / t_base):.0f}x")
    ok = (fit.marker_rms <= 1e-3 and e_ours <= e_base + 0.5e-3 and err <= 5e-3 and vert <= 5e-3
          and shape_err <= 3e-3 and seq_ok)
    if not ok:
        print("FAIL: accuracy outside MPJPE <= 5 mm, vertex <= 5 mm, RMS <= 1 mm, shape <= 3 mm, or worse than the "
              "baseline on the same frames")
    return ok


def _scores(fit, truth, fast):
    """MPJPE (m), ACC of the root-relative joints (m/s^2), MPJPE over the `fast` frames (m)."""
    e, per = mpjpe(fit.joints, truth["joints"], fit.valid)
    rel, rel_t = fit.joints - fit.joints[:, :1], truth["joints"] - truth["joints"][:, :1]
    return e, float(np.nanmean(acc_error(rel, rel_t, RATE, fit.valid))), float(per[fast & fit.valid].mean())


def fastest(truth, share=0.05):
    """(T,) bool: the `share` of frames whose root-relative joints move fastest (central differences)."""
    rel = truth["joints"] - truth["joints"][:, :1]
    speed = np.full(len(rel), -np.inf)
    speed[1:-1] = np.linalg.norm(rel[2:] - rel[:-2], axis=-1).mean(1)
    return speed >= np.percentile(speed[1:-1], 100 * (1 - share))


def sequence_lines(model, brig, obs, truth, per, per_fps) -> bool:
    """Stage II as a sequence estimate (FitConfig.sequence) against the per-frame fit `per` on the same capture:
    speed (>= 120 frames/s, real time at 120 Hz), MPJPE no worse, ACC at least 2x lower, the fastest 5 % of
    frames no worse (0.1 mm allowed), marker RMS <= 1 mm."""
    cfg = replace(BODY_FIT, sequence=True)
    fit_body_sequence(brig, obs[:240], cfg)   # warm-up
    t0 = time.perf_counter()
    seq = fit_body_sequence(brig, obs, cfg)
    dt = time.perf_counter() - t0
    fps = len(obs) / dt
    fast = fastest(truth)
    (e0, a0, f0), (e1, a1, f1) = _scores(per, truth, fast), _scores(seq, truth, fast)
    v = seq.valid
    vert = np.linalg.norm(forward(model, seq.pose[v][::10], seq.shape, seq.trans[v][::10]).vertices
                          - forward(model, truth["pose"][v][::10], truth["shape"], truth["trans"][v][::10]).vertices,
                          axis=-1).mean()
    print(f"sequence estimate: {fps:.0f} frames/s ({target(fps, '>=', 120)}; per frame {per_fps:.0f}), MPJPE "
          f"{e0 * 1e3:.2f} -> {e1 * 1e3:.2f} mm ({target(e1 * 1e3, '<=', e0 * 1e3, ' mm')}), mean vertex error "
          f"{vert * 1e3:.2f} mm, marker RMS {seq.marker_rms * 1e3:.3f} mm ({target(seq.marker_rms * 1e3, '<=', 1, ' mm')})")
    print(f"  ACC {a0:.1f} -> {a1:.1f} m/s^2: {a0 / a1:.1f}x lower ({target(a0 / a1, '>=', 2, 'x')}); fastest 5 % of "
          f"frames MPJPE {f0 * 1e3:.2f} -> {f1 * 1e3:.2f} mm ({target(f1 * 1e3, '<=', f0 * 1e3 + 0.1, ' mm')})")
    return bool(e1 <= e0 and a1 * 2 <= a0 and f1 <= f0 + 1e-4 and seq.marker_rms <= 1e-3)


def coupled(rng) -> bool:
    """The open body coupled to both hands' joints (the truth's with 0.3 mm noise, as hands.npz gives them), 4 s:
    per frame against the sequence estimate (speed, MPJPE, ACC)."""
    from articap.solvers.open_body import LEFT_FINGERS, LEFT_WRIST, RIGHT_FINGERS, RIGHT_WRIST

    model, layout, still = open_body_and_layout(rng)
    J = model.n_joints
    pose, trans = reach_hold_motion(model, int(4 * RATE), RATE, rng, still=still)
    stream, truth = simulate_body(model, layout, pose, rng.normal(size=model.n_shape), trans, RATE, rng, noise=0.0005)
    brig = body_rig(model, layout, shape=truth["shape"], offsets=truth["offsets"])
    obs = observations(stream, brig.rig)
    gt = truth["joints"]
    hands = {"left": gt[:, np.r_[LEFT_WRIST, LEFT_FINGERS, J:J + 5]],
             "right": gt[:, np.r_[RIGHT_WRIST, RIGHT_FINGERS, J + 5:J + 10]]}
    hands = {s: h + rng.normal(scale=3e-4, size=h.shape) for s, h in hands.items()}
    fit_body_sequence(brig, obs[:60], hand_joints={s: h[:60] for s, h in hands.items()})   # warm-up
    fast = fastest(truth)
    out = {}
    for name, cfg in (("per frame", BODY_FIT), ("sequence", replace(BODY_FIT, sequence=True))):
        t0 = time.perf_counter()
        fit = fit_body_sequence(brig, obs, cfg, hand_joints=hands)
        out[name] = (len(obs) / (time.perf_counter() - t0), *_scores(fit, truth, fast))
    (p_fps, e0, a0, f0), (s_fps, e1, a1, f1) = out["per frame"], out["sequence"]
    print(f"== coupled to both hands' joints (0.3 mm noise), {len(obs)} frames: per frame {p_fps:.0f} frames/s, "
          f"sequence {s_fps:.0f} frames/s; MPJPE {e0 * 1e3:.2f} -> {e1 * 1e3:.2f} mm "
          f"({target(e1 * 1e3, '<=', e0 * 1e3, ' mm')}), ACC {a0:.1f} -> {a1:.1f} m/s^2 ({a0 / a1:.1f}x lower, "
          f"{target(a0 / a1, '>=', 2, 'x')}), fastest 5 % {f0 * 1e3:.2f} -> {f1 * 1e3:.2f} mm")
    return bool(e1 <= e0 and 2 * a1 <= a0 and f1 <= f0 + 1e-4)


VICON = SHARED_DATA / "c3d" / "Vicon.c3d"


def vicon() -> bool:
    """The real Vicon.c3d (Daphnee, 580 frames at 100 Hz, the daphnee-vicon layout, the default stage I): the
    median over the markers of each marker's median residual, every frame, and at held-out samples (every
    tenth sample of each marker left out of stage II), per frame against the sequence estimate."""
    from conftest import held_out_mm, vicon_body

    from articap.solvers.body_bootstrap import per_marker_median

    if not VICON.is_file():
        print(f"== Vicon.c3d: skipped, {VICON} is not on this machine")
        return True
    model, brig, obs, hold = vicon_body(VICON)
    T = len(obs)
    rows = {}
    for name, cfg in (("per frame", BODY_FIT), ("sequence", replace(BODY_FIT, sequence=True))):
        t0 = time.perf_counter()
        fit = fit_body_sequence(brig, obs, cfg)
        fps = T / (time.perf_counter() - t0)
        seen = 1e3 * np.median(list(per_marker_median(fit).values()))
        out = held_out_mm(model, brig, obs, hold, fit_body_sequence(brig, np.where(hold[..., None], np.nan, obs), cfg))
        rows[name] = (fps, seen, out)
    (f0, s0, h0), (f1, s1, h1) = rows["per frame"], rows["sequence"]
    print(f"== Vicon.c3d (Daphnee, {T} frames at 100 Hz): per frame {f0:.0f} frames/s, sequence {f1:.0f}; median of "
          f"the markers' median residuals {s0:.2f} -> {s1:.2f} mm ({target(s1, '<=', 8, ' mm')}); at held-out samples "
          f"{h0:.2f} -> {h1:.2f} mm ({target(h1, '<=', h0, ' mm')})")
    return bool(h1 <= h0 and s1 <= 8)


def main() -> int:
    which = sys.argv[1:] or ["open", "standin", "coupled", "vicon"]
    ok = True
    if "open" in which:
        rng = np.random.default_rng(2026)
        ok &= run("open body, Plug-in Gait", *open_body_and_layout(rng), rng)
    if "standin" in which:
        rng = np.random.default_rng(2026)
        ok &= run("stand-in body", *stand_in_and_layout(rng), rng)
    if "coupled" in which:
        ok &= coupled(np.random.default_rng(2027))
    if "vicon" in which:
        ok &= vicon()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
