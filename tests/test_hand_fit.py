"""Hand (and body) marker fit: exact kinematics and Jacobians, accuracy on simulated captures driven by
real ARCTIC hand poses and by procedural grasps, graceful degradation, invalid frames, a body tree."""
from dataclasses import replace

import numpy as np
import pytest
from conftest import shared_data
from tree_models import tree_layout, tree_model, tree_with_correctives

from articap.geometry.rotations import axis_angle_to_matrix, log_so3
from articap.sim.hands import arctic_hand_poses, grasp_release_motion, resample_hand_poses, simulate_hands
from articap.solvers.evaluation import mpjpe, rest_shape_error
from articap.solvers.hand_fit import fit_sequence, fit_shape, hand_observations, hand_rig
from articap.solvers.kinematics import positions
from articap.solvers.lbs import forward
from articap.solvers.marker_rig import make_rig, marker_positions
from articap.solvers.marker_solve import FitConfig, FrameProblem, solve_frames
from articap.solvers.stage_one import denoise, fit_rig, select_frames
from articap.solvers.tracking import track

MM = 1e-3
RATE = 120.0


def fit_and_score(models, layout, stream, truth, shapes, side, cfg=FitConfig()):
    rig = hand_rig(models[side], layout, side)
    obs = hand_observations(stream, rig)
    rig, info = fit_shape(rig, [obs], cfg)
    fit = fit_sequence(rig, obs, cfg, side)
    err, per = mpjpe(fit.joints, truth[side]["joints"], fit.valid)
    return {"rms": fit.marker_rms, "mpjpe": err, "shape": rest_shape_error(models[side], rig.shape, shapes[side]),
            "fit": fit, "per": per, "info": info}


def grasp_capture(models, layout, seed, seconds=3.0, sides=("right",), **sim):
    rng = np.random.default_rng(seed)
    T = int(seconds * RATE)
    pose, trans, shape = {}, {}, {}
    for s in sides:
        pose[s], trans[s] = grasp_release_motion(T, RATE, rng, side=s)
        shape[s] = rng.normal(size=10)
    lay = {k: v for k, v in layout.items() if v["side"] in sides}
    stream, truth = simulate_hands(models, lay, pose, shape, trans, RATE, rng, **sim)
    return stream, truth, shape


# ----------------------------------------------------------------------------- kinematics and Jacobians
def test_rig_markers_are_skinned_vertices_plus_turned_offsets(rng):
    m = tree_with_correctives(rng)
    layout = tree_layout(m)
    rig = make_rig(m, layout, shape=rng.normal(size=10))
    pose, trans = rng.normal(scale=0.5, size=(5, 48)), rng.normal(size=(5, 3))
    out = forward(m, pose, rig.shape, trans)
    WR = np.einsum("mj,tjab->tmab", m.weights[rig.vertex], out.transforms[:, :, :3, :3])
    want = out.vertices[:, rig.vertex] + np.einsum("tmab,mb->tma", WR, rig.offsets)
    R = axis_angle_to_matrix((pose + m.pose_mean).reshape(5, 16, 3))
    np.testing.assert_allclose(marker_positions(rig, R, trans), want, atol=1e-12)  # metres


# ----------------------------------------------------------------------------- accuracy (RMS <= 1 mm, MPJPE <= 3 mm, shape <= 2 mm)
def test_real_arctic_hand_poses_are_recovered_within_the_issue_bounds(hands):
    """Open hand driven by ARCTIC's laptop_use_01 hand poses (3 s from frame 100, resampled 30 -> 120 Hz
    by rotation splines) and ARCTIC's shape coefficients; 0.3 mm noise, 10% gaps; both stages."""
    models, layout = hands
    arctic = arctic_hand_poses(shared_data("arctic", "sequences", "s1", "laptop_use_01.mano.npy"))
    rng = np.random.default_rng(7)
    pose, trans, shape = {}, {}, {}
    for s in ("left", "right"):
        pose[s], trans[s] = resample_hand_poses(arctic[s]["pose"][100:191], arctic[s]["trans"][100:191], 30, RATE)
        shape[s] = arctic[s]["shape"]
    stream, truth = simulate_hands(models, layout, pose, shape, trans, RATE, rng, noise=0.0003, gap_fraction=0.1)
    for s in ("left", "right"):
        r = fit_and_score(models, layout, stream, truth, shape, s)
        assert r["fit"].valid.all()
        assert r["rms"] <= 1.0 * MM, s
        assert r["mpjpe"] <= 3.0 * MM, s
        assert r["shape"] <= 2.0 * MM, s
        # thumb joints 13-15 and its tip: two markers a segment see its twist (20 markers: ~2 mm)
        assert r["per"][:, 13:17].mean() <= 1.5 * MM, s


def test_procedural_grasp_and_release_is_recovered_within_the_issue_bounds(hands):
    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=3, sides=("left", "right"))
    for s in ("left", "right"):
        r = fit_and_score(models, layout, stream, truth, shape, s)
        assert r["rms"] <= 1.0 * MM and r["mpjpe"] <= 3.0 * MM and r["shape"] <= 2.0 * MM, (s, r["rms"], r["mpjpe"], r["shape"])


# ----------------------------------------------------------------------------- graceful degradation
def test_thirty_percent_gaps_degrade_gracefully(hands):
    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=4, gap_fraction=0.3)
    r = fit_and_score(models, layout, stream, truth, shape, "right")
    assert r["fit"].valid.mean() > 0.9
    assert r["rms"] <= 1.0 * MM and r["mpjpe"] <= 4.5 * MM and r["shape"] <= 3.0 * MM


def test_one_swapped_label_does_not_pull_the_hand_away(hands):
    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=5, swaps=1)
    a, b, s0, s1 = truth["swaps"][0]
    robust = fit_and_score(models, layout, stream, truth, shape, "right")
    plain = fit_and_score(models, layout, stream, truth, shape, "right", cfg=replace(FitConfig(), robust_scale=None))
    in_swap = np.zeros(len(robust["per"]), bool)
    in_swap[s0:s1] = True
    err_robust = robust["per"][in_swap].mean()
    err_plain = plain["per"][in_swap].mean()
    assert err_robust <= 4.5 * MM            # while the two labels are swapped
    assert err_robust < 0.6 * err_plain      # plain least squares is pulled away
    assert robust["mpjpe"] <= 4.0 * MM


def test_one_second_finger_dropout_keeps_the_hand_and_the_other_fingers(hands):
    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=6, finger_dropout=("right", "index", 1.0, 1.0))
    r = fit_and_score(models, layout, stream, truth, shape, "right")
    out = slice(int(1.0 * RATE), int(2.0 * RATE))
    assert r["fit"].valid[out].all()  # 17 markers remain: the frames are still solved
    index = [1, 2, 3, 17]
    others = [j for j in range(21) if j not in index]
    assert r["per"][out][:, others].mean() <= 3.5 * MM
    assert r["per"][out][:, index].mean() <= 25 * MM  # the unseen finger follows prior and velocity only
    assert r["mpjpe"] <= 4.5 * MM


def test_frames_with_too_few_markers_are_invalid_and_nan(hands):
    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=8, seconds=1.0, gap_fraction=0.05)
    pos = stream.positions.copy()
    pos[40:50, 5:] = np.nan  # frames 40..49 keep 5 markers of 23
    stream = stream.replace(positions=pos, visible=np.isfinite(pos).all(-1))
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"],
                   offsets={k: v for k, v in truth["right"]["offsets"].items()})
    fit = fit_sequence(rig, hand_observations(stream, rig), FitConfig(), "right")
    assert not fit.valid[40:50].any() and fit.valid[:40].all() and fit.valid[50:].all()
    assert np.isnan(fit.pose[40:50]).all() and np.isnan(fit.joints[40:50]).all() and np.isnan(fit.fitting_err[40:50]).all()
    err, _ = mpjpe(fit.joints, truth["right"]["joints"], fit.valid)
    assert err <= 3.0 * MM  # tracking resumes after the invalid stretch


def test_smoothing_pass_keeps_accuracy(hands):
    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=9, seconds=2.0)
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"], offsets=truth["right"]["offsets"])
    obs = hand_observations(stream, rig)
    a = fit_sequence(rig, obs, FitConfig(), "right")
    b = fit_sequence(rig, obs, replace(FitConfig(), smooth_passes=2), "right")
    ea, _ = mpjpe(a.joints, truth["right"]["joints"], a.valid)
    eb, _ = mpjpe(b.joints, truth["right"]["joints"], b.valid)
    jerk = lambda f: np.nanmean(np.abs(np.diff(f.joints, 2, axis=0)))
    assert eb <= ea + 0.2 * MM and jerk(b) <= jerk(a)


# ----------------------------------------------------------------------------- body on a synthetic tree
def body_tree(rng):
    """A 14-joint body: pelvis, spine, chest, neck, head, 2 x (shoulder, elbow, wrist), 2 x (hip, knee)."""
    parents = np.array([-1, 0, 1, 2, 3, 2, 5, 6, 2, 8, 9, 0, 11, 0, 13])[:15]
    J = np.array([[0, 0, 1.0], [0, 0, 1.15], [0, 0, 1.35], [0, 0, 1.5], [0, 0, 1.62],
                  [0.18, 0, 1.42], [0.45, 0, 1.42], [0.7, 0, 1.42],
                  [-0.18, 0, 1.42], [-0.45, 0, 1.42], [-0.7, 0, 1.42],
                  [0.1, 0, 0.95], [0.1, 0, 0.5], [-0.1, 0, 0.95], [-0.1, 0, 0.5]])
    return tree_model(parents, J, rng, radius=0.05, leaf_length=0.12, posedirs=2e-3, name="body")


def test_body_fits_on_a_synthetic_kinematic_tree(rng):
    m = body_tree(rng)
    owner = m.weights.argmax(1)
    rigid = m.weights.max(1) > 0.99
    markers = {}
    for j in range(m.n_joints):  # three markers per bone, spread round it
        cand = np.flatnonzero((owner == j) & rigid)
        cand = cand[len(cand) // 10:]  # skip the regressor vertices
        for k, v in enumerate(cand[np.linspace(0, len(cand) - 1, 3).astype(int)]):
            markers[f"B{j:02d}_{k}"] = {"vertex": int(v), "offset": 0.01}
    T = 240
    t = np.arange(T) / RATE
    pose = np.zeros((T, 45))
    pose[:, 3:] = 0.4 * np.sin(2 * np.pi * np.outer(t, rng.uniform(0.2, 0.6, 42)) + rng.uniform(0, 6, 42))
    pose[:, :3] = [0.2, -0.1, 0.5] + 0.3 * np.sin(2 * np.pi * 0.3 * t)[:, None]
    trans = np.c_[0.5 * t, 0.1 * np.sin(t), np.zeros(T)]
    beta = rng.normal(size=10)
    truth_rig = make_rig(m, markers, shape=beta)
    truth_rig = truth_rig.with_fit(beta, truth_rig.offsets + rng.normal(scale=0.002, size=truth_rig.offsets.shape))
    R = axis_angle_to_matrix(pose.reshape(T, 15, 3))
    obs = marker_positions(truth_rig, R, trans) + rng.normal(scale=0.0005, size=(T, len(markers), 3))
    obs[rng.random(obs.shape[:2]) < 0.1] = np.nan
    rig0 = make_rig(m, markers)
    idx = select_frames(obs, 12, 20)
    rig, info = fit_rig(rig0, obs[idx])
    res = track(rig, obs)
    joints = forward(m, res.rotvecs(m.pose_mean), rig.shape, res.t).joints
    truth = forward(m, pose, beta, trans).joints
    e = np.linalg.norm(joints - truth, axis=-1)
    assert res.valid.all()
    assert np.sqrt(np.nanmean((res.residual ** 2).sum(-1))) <= 1.0 * MM
    assert e.mean() <= 5.0 * MM  # metres: joints of a 1.7 m body from 45 markers
    assert rest_shape_error(m, rig.shape, beta) <= 5.0 * MM


def test_select_frames_takes_well_seen_frames_spread_over_the_capture():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(1000, 20, 3))
    obs[rng.random((1000, 20)) < 0.3] = np.nan
    obs[:100] = np.nan  # nothing seen in the first 100 frames
    idx = select_frames(obs, 12, 6)
    seen = np.isfinite(obs).all(-1).sum(1)
    assert len(idx) == 12 and np.all(np.diff(idx) > 0) and idx[0] >= 100
    assert idx[0] < 100 + 900 / 12 + 1 and idx[-1] > 1000 - 900 / 12 - 1  # one per twelfth of the valid span
    assert seen[idx].min() >= np.percentile(seen[100:], 90)


def test_fit_hands_fits_the_sides_present_and_skips_an_absent_hand(hands):
    from articap.solvers.hand_fit import fit_hands
    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=12, seconds=1.5)
    fits, rigs, infos = fit_hands(models, layout, stream)
    assert set(fits) == {"right"} and infos["right"] is not None
    err, _ = mpjpe(fits["right"].joints, truth["right"]["joints"], fits["right"].valid)
    assert err <= 3.5 * MM
    again, _, infos2 = fit_hands(models, layout, stream, fitted={"right": {"shape": rigs["right"].shape,
                                                                          "offsets": rigs["right"].offsets_by_label()}})
    assert infos2["right"] is None  # stage I skipped when the subject has a fit
    np.testing.assert_allclose(again["right"].joints, fits["right"].joints, atol=1e-9)
    # the left hand's labels recorded but never seen: skipped too; nothing seen at all: an error naming the capture
    from articap.capture.stream import MarkerStream
    from articap.errors import LayoutError
    left = [lab for lab in layout if layout[lab]["side"] == "left"]
    pos = np.concatenate([stream.positions[:20], np.full((20, len(left), 3), np.nan)], axis=1)
    blind = MarkerStream(pos, labels=stream.labels + tuple(left), rate=RATE)
    stored = {"right": {"shape": rigs["right"].shape, "offsets": rigs["right"].offsets_by_label()}}
    assert set(fit_hands(models, layout, blind, fitted=stored)[0]) == {"right"}
    dark = MarkerStream(np.full_like(pos, np.nan), labels=blind.labels, rate=RATE, meta={"source": "dark.c3d"})
    with pytest.raises(LayoutError, match="dark.c3d: none of the subject's hand markers"):
        fit_hands(models, layout, dark, fitted=stored)


def test_batched_lm_reaches_the_minimum_scipy_finds_for_the_same_cost(hands):
    """The slow obvious reference: scipy least_squares (2-point differences) on the same per-frame cost
    (Geman-McClure data term as rescaled residuals, pose prior, velocity term), same starts."""
    from scipy.optimize import least_squares

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=13, seconds=0.1)
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"], offsets=truth["right"]["offsets"])
    obs = hand_observations(stream, rig)[:4]
    cfg = FitConfig()
    kin = rig.kinematics()
    m = rig.model
    R0 = axis_angle_to_matrix((truth["right"]["pose"][:4] + m.pose_mean).reshape(4, 16, 3))
    R0 = R0 @ axis_angle_to_matrix(np.random.default_rng(0).normal(scale=0.05, size=(4, 16, 3)))  # perturbed start
    t0 = truth["right"]["trans"][:4] + 0.003
    Rprev, tprev = R0[[0, 0, 1, 2]], t0[[0, 0, 1, 2]]
    prob = FrameProblem(kin, obs, cfg, prev=(Rprev, tprev, np.ones(4)))
    R, t, c = solve_frames(prob, R0, t0, 30)
    c2 = cfg.robust_scale ** 2
    for f in range(4):
        seen = np.isfinite(obs[f]).all(-1)

        def fun(x):
            Rx = axis_angle_to_matrix(x[:48].reshape(1, 16, 3))
            r = positions(kin, Rx, x[48:].reshape(1, 3))[0][seen] - obs[f][seen]
            w = np.sqrt(c2 / (c2 + (r ** 2).sum(-1)))
            return np.concatenate([(r * w[:, None]).ravel(),
                                   cfg.pose_prior * (log_so3(Rx[0, 1:]) - kin.pose_mean[1:]).ravel(),
                                   cfg.velocity * log_so3(Rprev[f].swapaxes(-1, -2) @ Rx[0]).ravel(),
                                   cfg.velocity_trans * (x[48:] - tprev[f])])

        x0 = np.concatenate([log_so3(R0[f]).ravel(), t0[f]])
        ref = least_squares(fun, x0, method="lm", xtol=1e-12, ftol=1e-12)
        assert c[f] <= 2 * ref.cost * (1 + 1e-6) + 1e-14  # scipy's cost is half the sum of squares
        j_ours = forward(m, log_so3(R[f]).ravel() - m.pose_mean, shape["right"], t[f]).joints
        j_ref = forward(m, ref.x[:48] - m.pose_mean, shape["right"], ref.x[48:]).joints
        assert np.abs(j_ours - j_ref).max() < 0.05 * MM


def test_real_arctic_hand_poses_at_their_own_30_hz_are_recovered(hands):
    """ARCTIC's frames as they are (30 Hz, 6 s of box_use_01), no resampling: larger steps between frames."""
    models, layout = hands
    arctic = arctic_hand_poses(shared_data("arctic", "sequences", "s1", "box_use_01.mano.npy"))
    rng = np.random.default_rng(17)
    sl = slice(300, 480)
    pose = {s: arctic[s]["pose"][sl] for s in arctic}
    trans = {s: arctic[s]["trans"][sl] for s in arctic}
    shape = {s: arctic[s]["shape"] for s in arctic}
    stream, truth = simulate_hands(models, layout, pose, shape, trans, 30.0, rng)
    for s in ("left", "right"):
        r = fit_and_score(models, layout, stream, truth, shape, s)
        assert r["rms"] <= 1.0 * MM and r["mpjpe"] <= 3.0 * MM and r["shape"] <= 2.0 * MM, (s, r["rms"], r["mpjpe"], r["shape"])
        assert r["per"][:, 13:17].mean() <= 1.5 * MM, s  # thumb (20 markers: 3-4 mm at 30 Hz)


def test_stage_one_denoising_follows_the_motion_through_gaps_and_cuts_the_noise():
    """denoise: a quadratic motion comes back exactly at every sample it keeps, gaps and all, a cubic one where the
    window is whole (its odd terms cancel); white noise drops to the quadratic's centre gain (21 frames: 0.33x); a
    sample whose window is too sparse, or at the capture's ends, is left out; a capture shorter than the window is
    kept as it is."""
    rng = np.random.default_rng(0)
    t = np.arange(600) / 120.0
    quad = np.stack([0.3 * t ** 2 - 0.2 * t, np.zeros_like(t), 0.05 * t ** 2], -1)[:, None].repeat(2, 1)  # (T, 2, 3)
    cubic = quad + np.array([0.1, 0.0, -0.2]) * t[:, None, None] ** 3
    gaps = rng.random((600, 2)) < 0.05
    gaps[300:312, 1] = True                      # a 12-frame gap: samples beside it see too little of their window
    got = denoise(np.where(gaps[..., None], np.nan, quad), 21)
    kept = np.isfinite(got[..., 0])
    assert np.abs(got[kept] - quad[kept]).max() < 1e-12
    assert not kept[gaps].any() and not kept[:3].any() and not kept[-3:].any()
    assert kept[~gaps].mean() > 0.9 and not kept[296:316, 1].any()
    whole = np.convolve(np.ones(600), np.ones(21), "same") == 21
    assert np.abs(denoise(cubic, 21)[whole] - cubic[whole]).max() < 1e-12
    noisy = denoise(quad + rng.normal(scale=0.0003, size=quad.shape), 21) - quad
    assert 0.3 < np.nanstd(noisy) / 0.0003 < 0.37          # the centre gain of a 21-frame quadratic: 0.33
    short = np.where(gaps[:15, :, None], np.nan, quad[:15])
    np.testing.assert_array_equal(denoise(short, 21), short)
