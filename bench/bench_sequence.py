"""Object sequence estimate (articap.solvers.object_sequence): accuracy against the per-frame solve on held-out
ARCTIC motions, and speed.

Accuracy: each ARCTIC sequence of ../shared/data (box_grab_01, box_use_01, laptop_use_01; skipped when absent)
replayed at 120 Hz through simulated markers (0.3 mm noise, 5 % gaps), per frame and as a sequence: mean
vertex error (both parts), articulation error, ARCTIC's ACC (object vertices relative to the base's centroid,
h = 1/120 s), the error on the fastest 5 % of frames (by angular speed), and a 0.2 s drop-out of every base
marker at the fastest moment of the motion (the largest vertex error over the gap). Hands (held_out_hands):
MPJPE, joint ACC and the fastest 5 % per frame and as a sequence, the sequence on the true shape and offsets
(where the error is), and a drop-out of every marker of a hand, 0.2 s (bridged) and 0.5 s (left invalid).

Speed, one core (BLAS threads pinned to 1; CPU time, best of 3): the banded Gauss-Newton against scipy's
least_squares with finite differences on the same stacked problem (sequence_residuals, 1 s of frames), and the
whole estimate (cross-validation included) in frames per second against the capture's 120 Hz.
Exit 1 if an answer is wrong (not on timing alone).
"""
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _timing import best_of, target

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from articap.calib.axis import calibrate_object
from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from articap.sim.captures import simulate_calibration, simulate_object_capture, simulate_sequence
from articap.sim.objects import procedural_objects
from articap.solvers.arctic_metrics import acc_error
from articap.solvers.object_sequence import (
    object_model,
    refine_sequence,
    sequence_residuals,
    solve_object_sequence,
)
from articap.solvers.object_solve import posed_object, solve_object

RATE = 120.0
DATA = Path(os.environ.get("ARTICAP_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
SEQS = ("box_grab_01", "box_use_01", "laptop_use_01")


def cpu(fn, n=3):
    return best_of(fn, n, clock=time.process_time)


def scores(sim, sol, cal, truth, frames):
    """(T,) vertex error (m), mean articulation error (deg), ACC (m/s^2) over `frames`."""
    o = sim.object
    est = posed_object(o, sol.R, sol.trans, sol.arti, cal)
    tru = posed_object(o, axis_angle_to_matrix(truth["rot"]), truth["trans"], truth["arti"],
                   axis=(truth["axis_point"], truth["axis_direction"]))
    nb = len(o.meshes["base"].vertices)
    err = np.linalg.norm(est - tru, axis=2).mean(axis=1)
    acc = acc_error(est - est[:, :nb].mean(1, keepdims=True), tru - tru[:, :nb].mean(1, keepdims=True), RATE, frames)
    arti = np.degrees(np.abs(sol.arti - truth["arti"]))[frames].mean()
    return np.where(frames, err, np.nan), float(arti), float(np.nanmean(acc))


def angular_speed(rot):
    R = axis_angle_to_matrix(rot)
    om = np.linalg.norm(matrix_to_axis_angle(R[1:] @ R[:-1].transpose(0, 2, 1)), axis=1) * RATE
    return np.concatenate([[om[0]], np.maximum(om[1:], om[:-1]), [om[-1]]])


def held_out(seq):
    from test_object_solve import upsample_arctic

    from articap.sim.interaction import arctic_object

    name = seq.split("_")[0]
    rows = np.load(DATA / "arctic" / "sequences" / "s1" / f"{seq}.object.npy")
    sim = replace(arctic_object(DATA / "arctic" / "objects" / name, seed=7), range=np.radians([0.0, 120.0]))
    rng = np.random.default_rng(len(seq))
    stream_c, _ = simulate_calibration(sim, 1200, RATE, rng, noise=0.0003, gap_fraction=0.05)
    cal = calibrate_object(sim.object, stream_c.positions)
    stream, truth = simulate_object_capture(sim, *upsample_arctic(rows), RATE, rng, noise=0.0003, gap_fraction=0.05)
    pf = solve_object(sim.object, stream.positions, calib=cal)
    (sol, rep) = solve_object_sequence(sim.object, stream.positions, cal, rate=RATE, per_frame=pf)
    v = pf.valid
    e0, a0, acc0 = scores(sim, pf, cal, truth, v)
    e1, a1, acc1 = scores(sim, sol, cal, truth, v)
    speed = angular_speed(truth["rot"])
    fast = np.argsort(np.where(v, speed, -1))[::-1][: int(0.05 * v.sum())]
    # a 0.2 s drop-out of every base marker where the motion is fastest
    s0 = int(np.argmax(speed[100:-100])) + 100 - 12
    pos = stream.positions.copy()
    pos[s0:s0 + 24][:, sim.object.part_mask("base")] = np.nan
    drop, _ = solve_object_sequence(sim.object, pos, cal, rate=RATE)
    gap = np.zeros(len(pos), bool)
    gap[s0:s0 + 24] = True
    eg, _, _ = scores(sim, drop, cal, truth, gap)
    return dict(v0=1e3 * np.nanmean(e0), v1=1e3 * np.nanmean(e1), a0=a0, a1=a1, acc0=acc0, acc1=acc1,
                f0=1e3 * np.mean(e0[fast]), f1=1e3 * np.mean(e1[fast]), gap=1e3 * np.nanmax(eg[gap]),
                gap_bridged=bool(drop.bridged[gap].all()), gap_unc=float(np.nanmax(drop.uncertainty_mm[gap])),
                factor=rep.factor, sigma=rep.sigma_mm, frames=len(v))


def speed_vs_scipy():
    """The banded Gauss-Newton and scipy's least_squares (finite differences) on one stacked problem."""
    from scipy.optimize import least_squares

    sim = procedural_objects()["laptop"]
    rng = np.random.default_rng(5)
    stream_c, _ = simulate_calibration(sim, 1200, RATE, rng)
    cal = calibrate_object(sim.object, stream_c.positions)
    T = 120
    stream, truth = simulate_sequence(sim, T, RATE, rng, noise=0.0003, gap_fraction=0.05)
    model = object_model(sim.object, cal)
    pf = solve_object(sim.object, stream.positions, calib=cal)
    x = np.nan_to_num(stream.positions)
    used = pf.used.copy()
    W = np.tile([1e7, 1e9, 1e6], (T - 2, 1))
    act = np.ones(T, bool)
    start = np.column_stack([pf.rot, pf.trans, pf.arti])
    ok = np.isfinite(start).all(axis=1)
    start[~ok] = start[ok][0]
    R0, t0, w0 = axis_angle_to_matrix(start[:, :3]), start[:, 3:6], start[:, 6]

    def ours():
        return refine_sequence(model, R0, t0, w0, x, used, 0.0003, W, act, iterations=6, huber=np.inf)

    def theirs():
        return least_squares(lambda p: sequence_residuals(model, p.reshape(T, 7), x, used, 0.0003, W), start.ravel(),
                             method="trf")

    t_ours, (R, t, w) = cpu(ours)
    t_ref, ref = cpu(theirs, 1)
    c_ours = float((sequence_residuals(model, np.column_stack([matrix_to_axis_angle(R), t, w]), x, used, 0.0003, W) ** 2).sum())
    c_ref = 2 * float(ref.cost)
    return t_ours, t_ref, c_ours, c_ref, T


def held_out_hands(seq):
    """Both hands of `seq` (3 s from ARCTIC frame 100, 30 -> 120 Hz), stage I fitted on the capture, open hand:
    per side (MPJPE mm, joint ACC m/s2, seconds, fastest 5 % MPJPE mm) tracked per frame and as a sequence, and
    a drop-out of every marker of the hand where the wrist turns fastest: 0.2 s (bridged: the largest MPJPE and
    the largest wrist-anchored joint error over the gap, mm, the largest uncertainty said, all frames bridged)
    and 0.5 s (beyond bridge_s: still invalid)."""
    from articap.sim.hands import arctic_hand_poses, resample_hand_poses, simulate_hands
    from articap.solvers.banded import bridge_frames
    from articap.solvers.evaluation import mpjpe
    from articap.solvers.hand_fit import fit_sequence, fit_shape, hand_observations, hand_rig
    from articap.solvers.hand_layout import default_hand_layout
    from articap.solvers.hand_models import load_hand_model
    from articap.solvers.hand_sequence import fill_gaps
    from articap.solvers.marker_solve import FitConfig
    from articap.solvers.object_sequence import SequenceConfig
    from articap.solvers.rig_fit import solved_pose
    from articap.solvers.tracking import track, track_result

    models = {s: load_hand_model("open", s, flat_hand_mean=False) for s in ("left", "right")}
    layout = {}
    for s, m in models.items():
        layout.update(default_hand_layout(m, s))
    arctic = arctic_hand_poses(DATA / "arctic" / "sequences" / "s1" / f"{seq}.mano.npy")
    pose, trans, shape = {}, {}, {}
    for s in models:
        pose[s], trans[s] = resample_hand_poses(arctic[s]["pose"][100:191], arctic[s]["trans"][100:191], 30, RATE)
        shape[s] = arctic[s]["shape"]
    stream, truth = simulate_hands(models, layout, pose, shape, trans, RATE, np.random.default_rng(7), noise=0.0003,
                                   gap_fraction=0.05)
    out = {}
    for s in models:
        speed = angular_speed(truth[s]["pose"][:, :3])          # the wrist's turn, rad/s
        rig = hand_rig(models[s], layout, s)
        obs = hand_observations(stream, rig)
        rig, _ = fit_shape(rig, [obs], FitConfig(), rates=RATE)
        row = []
        for cfg in (FitConfig(), replace(FitConfig(), sequence=True)):
            t0 = time.process_time()
            fit = fit_sequence(rig, obs, cfg, s)
            dt = time.process_time() - t0
            e, per = mpjpe(fit.joints, truth[s]["joints"], fit.valid)
            rel, rel_t = fit.joints - fit.joints[:, :1], truth[s]["joints"] - truth[s]["joints"][:, :1]
            acc = float(np.nanmean(acc_error(rel, rel_t, RATE, fit.valid)))
            fast = np.argsort(np.where(fit.valid, speed, -1))[::-1][: int(0.05 * fit.valid.sum())]
            row.append((1e3 * e, acc, dt, 1e3 * per[fast].mean()))
        # where the error is: the same sequence estimate on the simulation's true shape and marker offsets
        true_rig = hand_rig(models[s], layout, s, shape=truth[s]["shape"], offsets=truth[s]["offsets"])
        fit = fit_sequence(true_rig, obs, replace(FitConfig(), sequence=True), s)
        row.append(1e3 * mpjpe(fit.joints, truth[s]["joints"], fit.valid)[0])
        bridge = int(SequenceConfig().bridge_s * RATE + 1e-9)              # the pipeline's default, 0.25 s
        s0 = int(np.argmax(speed[40:-40])) + 40
        for n in (24, 60):
            a = s0 - n // 2
            drop = obs.copy()
            drop[a:a + n] = np.nan
            fit = fit_sequence(rig, drop, replace(FitConfig(), sequence=True, bridge=bridge), s)
            gap = slice(a, a + n)
            if n > bridge:
                row.append(dict(invalid=bool(not (fit.valid | fit.bridged)[gap].any() and not fit.bridged.any())))
                continue
            # against the obvious bridge: the tracked poses either side joined along the geodesic
            res = track(rig, drop, FitConfig())
            br = bridge_frames(res.valid, bridge)
            Rf, tf = fill_gaps(np.where(res.valid[:, None, None, None], res.R, np.eye(3)), np.nan_to_num(res.t),
                               res.valid, br)
            _, _, joints_fill = solved_pose(rig.model, track_result(rig.kinematics(), drop, Rf, tf, res.valid | br,
                                                                    res.n_seen), rig.shape)
            err = {}
            for name, joints in (("seq", fit.joints), ("fill", joints_fill)):
                err[name] = (1e3 * mpjpe(joints, truth[s]["joints"])[1][gap].mean(-1).max(),
                             1e3 * np.linalg.norm(joints - truth[s]["joints"], axis=-1).mean(-1)[gap].max())
            row.append(dict(bridged=bool(fit.bridged[gap].all()), mpjpe=err["seq"][0], joints=err["seq"][1],
                            fill_mpjpe=err["fill"][0], fill_joints=err["fill"][1],
                            unc=float(np.nanmax(fit.uncertainty_mm[gap])), peak=float(speed[40:-40].max())))
        out[s] = row
    return out


def main() -> int:
    bad = 0
    t_ours, t_ref, c_ours, c_ref, T = speed_vs_scipy()
    print(f"stacked problem, {T} frames x 7 unknowns: banded Gauss-Newton {1e3 * t_ours:.1f} ms, scipy least_squares "
          f"(finite differences) {t_ref:.2f} s: {t_ref / t_ours:.0f}x  {target(t_ref / t_ours, '>=', 20, 'x')}")
    print(f"  cost: ours {c_ours:.6g}, scipy {c_ref:.6g}")
    if not c_ours <= c_ref * (1 + 1e-6):
        print("  WRONG: the banded Gauss-Newton stops above scipy's minimum")
        bad = 1
    # whole estimate, frames per second (a procedural 30 s capture)
    sim = procedural_objects()["laptop"]
    rng = np.random.default_rng(6)
    stream_c, _ = simulate_calibration(sim, 1200, RATE, rng)
    cal = calibrate_object(sim.object, stream_c.positions)
    stream, _ = simulate_sequence(sim, 3600, RATE, rng, noise=0.0003, gap_fraction=0.05)
    t_pf, pf = cpu(lambda: solve_object(sim.object, stream.positions, calib=cal))
    t_seq, _ = cpu(lambda: solve_object_sequence(sim.object, stream.positions, cal, rate=RATE, per_frame=pf))
    fps = 3600 / (t_pf + t_seq)
    print(f"30 s at 120 Hz, one core: per-frame solve {t_pf:.2f} s, sequence estimate {t_seq:.2f} s "
          f"(cross-validation included): {fps:.0f} frames/s  {target(fps / RATE, '>=', 1, 'x real time')}")
    if not (DATA / "arctic").is_dir():
        print(f"held-out ARCTIC motions: skipped ({DATA / 'arctic'} is absent)")
        return bad
    worst = {}
    for seq in SEQS:
        r = held_out(seq)
        print(f"{seq} ({r['frames']} frames, noise {r['sigma']:.3f} mm, factor {r['factor']:.3g}): vertex "
              f"{r['v0']:.3f} -> {r['v1']:.3f} mm, arti {r['a0']:.3f} -> {r['a1']:.3f} deg, ACC {r['acc0']:.2f} -> "
              f"{r['acc1']:.2f} m/s2 ({r['acc0'] / r['acc1']:.1f}x), fastest 5 % {r['f0']:.3f} -> {r['f1']:.3f} mm; "
              f"0.2 s base drop-out: max {r['gap']:.2f} mm (uncertainty said {r['gap_unc']:.2f} mm), "
              f"bridged {r['gap_bridged']}")
        for k, f in (("v1", max), ("a1", max), ("gap", max)):
            worst[k] = f(worst.get(k, -np.inf), r[k])
        worst["acc"] = min(worst.get("acc", np.inf), r["acc0"] / r["acc1"])
        worst["fast"] = max(worst.get("fast", -np.inf), r["f1"] - r["f0"])
        if not r["gap_bridged"]:
            bad = 1
    print(f"worst vertex {worst['v1']:.3f} mm  {target(worst['v1'], '<=', 0.15, ' mm')}")
    print(f"worst articulation {worst['a1']:.3f} deg  {target(worst['a1'], '<=', 0.15, ' deg')}")
    print(f"least ACC gain {worst['acc']:.1f}x  {target(worst['acc'], '>=', 3, 'x')}")
    print(f"fastest 5 %: sequence minus per-frame at worst {worst['fast']:+.3f} mm  {target(worst['fast'], '<=', 0, ' mm')}")
    print(f"0.2 s base drop-out, worst vertex error over the gap {worst['gap']:.2f} mm  {target(worst['gap'], '<=', 2, ' mm')}")
    hw = {"e": -np.inf, "e_true": -np.inf, "acc": np.inf, "worse": -np.inf, "fast": -np.inf, "gap": -np.inf, "gap_joints": -np.inf}
    for seq in SEQS:
        for side, ((e0, a0, t0, f0), (e1, a1, t1, f1), e_true, short, long) in held_out_hands(seq).items():
            print(f"{seq} {side} hand (360 frames): MPJPE {e0:.3f} -> {e1:.3f} mm ({e_true:.3f} mm on the true shape "
                  f"and offsets), joint ACC {a0:.1f} -> {a1:.1f} m/s2 "
                  f"({a0 / a1:.1f}x), fastest 5 % (wrist) {f0:.3f} -> {f1:.3f} mm; stage II {t0:.1f} s tracked, "
                  f"{t1:.1f} s with the sequence estimate")
            print(f"  every marker of the hand dropped where the wrist turns fastest ({short['peak']:.1f} rad/s): "
                  f"0.2 s bridged {short['bridged']}, max MPJPE {short['mpjpe']:.2f} mm, max joint error "
                  f"{short['joints']:.2f} mm (uncertainty said {short['unc']:.2f} mm; the geodesic between the tracked "
                  f"neighbours {short['fill_mpjpe']:.2f}, {short['fill_joints']:.2f} mm); 0.5 s left invalid "
                  f"{long['invalid']}")
            hw["e"], hw["acc"], hw["worse"] = max(hw["e"], e1), min(hw["acc"], a0 / a1), max(hw["worse"], e1 - e0)
            hw["fast"], hw["e_true"] = max(hw["fast"], f1 - f0), max(hw["e_true"], e_true)
            hw["gap"], hw["gap_joints"] = max(hw["gap"], short["mpjpe"]), max(hw["gap_joints"], short["joints"])
            hw["gap_gain"] = min(hw.get("gap_gain", np.inf), short["fill_mpjpe"] / short["mpjpe"],
                                 short["fill_joints"] / short["joints"])
            if not (short["bridged"] and long["invalid"]):
                print("  WRONG: the 0.2 s drop-out is not bridged, or the 0.5 s one is not left invalid")
                bad = 1
    print(f"hands: worst MPJPE {hw['e']:.3f} mm  {target(hw['e'], '<=', 1.5, ' mm')} (stage I's shape and offsets "
          f"dominate it: {hw['e_true']:.3f} mm at worst on the true ones); least ACC gain {hw['acc']:.1f}x  {target(hw['acc'], '>=', 3, 'x')}; sequence minus "
          f"per-frame MPJPE at worst {hw['worse']:+.3f} mm  {target(hw['worse'], '<=', 0, ' mm')}; fastest 5 % at worst "
          f"{hw['fast']:+.3f} mm  {target(hw['fast'], '<=', 0, ' mm')}")
    print(f"hands: 0.2 s drop-out of every marker of a hand where the wrist turns fastest, bridged: worst MPJPE over "
          f"the gap {hw['gap']:.2f} mm, worst joint error (not wrist-relative) {hw['gap_joints']:.2f} mm; against the "
          f"geodesic between the tracked neighbours at least {hw['gap_gain']:.2f}x lower  "
          f"{target(hw['gap_gain'], '>=', 1, 'x')}")
    return bad


if __name__ == "__main__":
    sys.exit(main())
