"""Stage II as a sequence estimate (articap.solvers.hand_sequence): against the tracked per-frame fit on
procedural grasps and ARCTIC hand motion, at a minimum of the whole cost, invalid frames left alone, short
occlusions bridged (flagged, with an uncertainty) and longer ones not, a heavy-tailed acceleration prior."""
from dataclasses import replace

import numpy as np
import pytest
from conftest import shared_data

from articap.solvers.arctic_metrics import acc_error
from articap.solvers.evaluation import mpjpe
from articap.solvers.hand_fit import fit_sequence, hand_observations, hand_rig
from articap.solvers.hand_layout import default_hand_layout
from articap.solvers.hand_models import load_hand_model
from articap.solvers.hand_sequence import (
    ROBUST_K,
    _frame_terms,
    acceleration_variance,
    cv_frames,
    fill_gaps,
    local_variance,
    marker_noise,
    prior_cost,
    refine_sequence,
    robust_factors,
)
from articap.solvers.marker_solve import FitConfig, apply_step
from articap.solvers.tracking import track

MM = 1e-3
RATE = 120.0


def _scores(fit, truth):
    e, _ = mpjpe(fit.joints, truth["joints"], fit.valid)
    rel, rel_t = fit.joints - fit.joints[:, :1], truth["joints"] - truth["joints"][:, :1]
    return e, float(np.nanmean(acc_error(rel, rel_t, RATE, fit.valid)))


def _both(models, layout, stream, truth, side="right"):
    rig = hand_rig(models[side], layout, side, shape=truth["shape"], offsets=truth["offsets"])
    obs = hand_observations(stream, rig)
    per = fit_sequence(rig, obs, FitConfig(), side)
    seq = fit_sequence(rig, obs, replace(FitConfig(), sequence=True), side)
    return per, seq


def test_sequence_estimate_cuts_the_acceleration_error_and_keeps_the_joints(hands):
    from test_hand_fit import grasp_capture

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=11, seconds=2.0, noise=0.0003, gap_fraction=0.05)
    truth["right"]["shape"] = shape["right"]
    per, seq = _both(models, layout, stream, truth["right"])
    e0, acc0 = _scores(per, truth["right"])
    e1, acc1 = _scores(seq, truth["right"])
    assert e1 <= e0 and e1 < 1.5 * MM
    assert acc1 < acc0 / 3
    np.testing.assert_array_equal(seq.valid, per.valid)


def test_invalid_frames_stay_invalid_and_the_rest_is_estimated(hands):
    from test_hand_fit import grasp_capture

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=12, seconds=1.5)
    vis = stream.visible.copy()
    vis[60:70] = False
    stream = stream.replace(visible=vis)
    truth["right"]["shape"] = shape["right"]
    per, seq = _both(models, layout, stream, truth["right"])
    assert not seq.valid[60:70].any() and np.isnan(seq.joints[60:70]).all()
    e1, _ = _scores(seq, truth["right"])
    e0, _ = _scores(per, truth["right"])
    assert e1 <= e0 + 0.05 * MM


def test_gauss_newton_ends_at_a_minimum_of_the_whole_cost(hands):
    from test_hand_fit import grasp_capture

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=13, seconds=0.12, gap_fraction=0.0)
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"], offsets=truth["right"]["offsets"])
    obs = hand_observations(stream, rig)
    cfg = FitConfig()
    res = track(rig, obs, cfg)
    kin = rig.kinematics()
    T = len(obs)
    valid = res.valid
    assert valid.all()
    W = np.full((T - 2, 17), 0.05)                      # a strong prior: the coupling matters (metres^2 per rad^2)
    R, t, c0, c1 = refine_sequence(kin, obs, cfg, res.R, res.t, valid, W, iterations=12)
    assert c1 < c0

    def total(R, t):
        return float(_frame_terms(kin, obs, cfg, R, t, np.arange(T), with_normal=False)[0].sum()) + prior_cost(R, t, W)

    base = total(R, t)
    assert base == pytest.approx(c1, rel=1e-9)
    none = refine_sequence(kin, obs, cfg, res.R, res.t, np.zeros(T, bool), W)   # nothing to estimate: left alone
    np.testing.assert_array_equal(none[0], res.R)
    np.testing.assert_array_equal(none[1], res.t)
    rng = np.random.default_rng(0)
    for _ in range(4):   # no direction lowers the cost to first order: the gradient used is the true one
        d = rng.normal(size=(T, 51)) * 1e-4
        up, down = total(*apply_step(R, t, d)), total(*apply_step(R, t, -d))
        assert min(up, down) >= base - 1e-3 * abs(up - down) - 1e-15


def test_the_weights_come_from_the_data(hands):
    from test_hand_fit import grasp_capture

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=14, seconds=1.0, noise=0.0005)
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"], offsets=truth["right"]["offsets"])
    obs = hand_observations(stream, rig)
    res = track(rig, obs, FitConfig())
    sigma = marker_noise(rig.kinematics(), obs, res.R, res.t, res.valid)
    assert 0.4 * MM < sigma < 0.6 * MM                  # the simulated 0.5 mm
    q = acceleration_variance(res.R, res.t, res.valid)
    assert q.shape == (17,) and (q > 0).all()
    assert cv_frames(500).all() and 0.15 < cv_frames(3000).mean() <= 0.25 and cv_frames(10 ** 6).sum() == 480


def test_real_arctic_hand_motion_sequence_estimate():
    """ARCTIC's box_use_01 right hand (3 s from frame 100, 30 -> 120 Hz), 0.3 mm noise, 5 % gaps, true shape."""
    from articap.sim.hands import arctic_hand_poses, resample_hand_poses, simulate_hands

    models = {"right": load_hand_model("open", "right", flat_hand_mean=False)}
    layout = default_hand_layout(models["right"], "right")
    arctic = arctic_hand_poses(shared_data("arctic", "sequences", "s1", "box_use_01.mano.npy"))
    pose, trans = resample_hand_poses(arctic["right"]["pose"][100:191], arctic["right"]["trans"][100:191], 30, RATE)
    stream, truth = simulate_hands(models, layout, {"right": pose}, {"right": arctic["right"]["shape"]},
                                   {"right": trans}, RATE, np.random.default_rng(3), noise=0.0003, gap_fraction=0.05)
    truth["right"]["shape"] = arctic["right"]["shape"]
    per, seq = _both(models, layout, stream, truth["right"])
    e0, acc0 = _scores(per, truth["right"])
    e1, acc1 = _scores(seq, truth["right"])
    assert e1 <= e0 and e1 <= 1.5 * MM
    assert acc1 <= acc0 / 3


def test_real_arctic_hand_with_its_own_stage_one_is_within_the_issue_bound():
    """The held-out hand the issue's 1.5 mm goal was missed on (ARCTIC box_grab_01's right hand, 3 s from frame 100,
    both hands simulated as bench_sequence does: 0.3 mm noise, 5 % gaps): stage I fitted on the capture itself, on
    its denoised samples (the capture's rate given), then the sequence estimate. Measured 1.47 mm; 1.64 on the raw
    samples (1.71 before, with 12 frames and a shape prior of 1e-4)."""
    from articap.sim.hands import arctic_hand_poses, resample_hand_poses, simulate_hands
    from articap.solvers.hand_fit import fit_shape
    from articap.solvers.stage_one import ShapeConfig

    models = {s: load_hand_model("open", s, flat_hand_mean=False) for s in ("left", "right")}
    layout = {**default_hand_layout(models["left"], "left"), **default_hand_layout(models["right"], "right")}
    arctic = arctic_hand_poses(shared_data("arctic", "sequences", "s1", "box_grab_01.mano.npy"))
    pose, trans = {}, {}
    for s in models:
        pose[s], trans[s] = resample_hand_poses(arctic[s]["pose"][100:191], arctic[s]["trans"][100:191], 30, RATE)
    stream, truth = simulate_hands(models, layout, pose, {s: arctic[s]["shape"] for s in models}, trans, RATE,
                                   np.random.default_rng(7), noise=0.0003, gap_fraction=0.05)
    rig0 = hand_rig(models["right"], layout, "right")
    obs = hand_observations(stream, rig0)
    seq = replace(FitConfig(), sequence=True)
    errors = {}
    for name, kw in (("denoised", {"rates": RATE}), ("raw", {"shape_cfg": ShapeConfig(smooth_seconds=0)})):
        rig, info = fit_shape(rig0, [obs], FitConfig(), **kw)
        assert len(info["frames"]) == ShapeConfig().n_frames
        errors[name] = _scores(fit_sequence(rig, obs, seq, "right"), truth["right"])[0]
    assert errors["denoised"] <= 1.5 * MM, errors
    assert errors["denoised"] < errors["raw"] - 0.1 * MM, errors


def test_a_long_sequence_solved_in_overlapping_pieces_matches_one_solve(hands, monkeypatch):
    from test_hand_fit import grasp_capture

    import articap.solvers.hand_sequence as hs
    from articap.solvers.kinematics import positions

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=15, seconds=1.5)
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"], offsets=truth["right"]["offsets"])
    obs = hand_observations(stream, rig)
    cfg = FitConfig()
    res = track(rig, obs, cfg)
    kin = rig.kinematics()
    R0 = np.where(res.valid[:, None, None, None], res.R, np.eye(3))
    t0 = np.nan_to_num(res.t)
    Ra, ta, _ = hs.hand_sequence(kin, obs, cfg, R0, t0, res.valid, factor=0.01)
    monkeypatch.setattr(hs, "SEQUENCE_PIECE", 150)            # pieces of 150 frames, 60 of them overlapping
    monkeypatch.setattr(hs, "SEQUENCE_OVERLAP", 60)
    Rb, tb, _ = hs.hand_sequence(kin, obs, cfg, R0, t0, res.valid, factor=0.01)
    v = res.valid
    d = np.linalg.norm(positions(kin, Ra[v], ta[v]) - positions(kin, Rb[v], tb[v]), axis=-1)
    assert d.max() < 0.01 * MM                                  # metres: the markers within 10 microns


def test_the_tracked_poses_stay_the_callers_unless_it_gives_them_up(hands, monkeypatch):
    """overwrite=False refines a copy (the caller's R, t untouched); overwrite=True refines R, t themselves, in
    pieces too (each piece starts from the poses before the pass, not from its neighbour's answer): the same
    estimate either way."""
    from test_hand_fit import grasp_capture

    import articap.solvers.hand_sequence as hs

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=15, seconds=1.5)
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"], offsets=truth["right"]["offsets"])
    obs = hand_observations(stream, rig)
    res = track(rig, obs, FitConfig())
    kin = rig.kinematics()
    R0 = np.where(res.valid[:, None, None, None], res.R, np.eye(3))
    t0 = np.nan_to_num(res.t)
    keep_R, keep_t = R0.copy(), t0.copy()
    monkeypatch.setattr(hs, "SEQUENCE_PIECE", 150)
    monkeypatch.setattr(hs, "SEQUENCE_OVERLAP", 60)
    Ra, ta, _ = hs.hand_sequence(kin, obs, FitConfig(), R0, t0, res.valid, factor=0.01)
    assert np.array_equal(R0, keep_R) and np.array_equal(t0, keep_t)
    Rb, tb, _ = hs.hand_sequence(kin, obs, FitConfig(), R0, t0, res.valid, factor=0.01, overwrite=True)
    assert Rb is R0 and tb is t0
    assert np.abs(Rb - Ra).max() < 1e-12 and np.abs(tb - ta).max() < 1e-12 * 1e3 * MM   # metres
    assert np.abs(Ra - keep_R).max() > 1e-4                                              # it did refine


def test_a_hand_unseen_for_0_2_s_is_bridged_and_for_0_5_s_stays_invalid(hands):
    """Every marker of the hand dropped for 24 frames (0.2 s, bridge 30 frames = 0.25 s at 120 Hz): bridged, not
    valid, the joints within 2.5 mm of the truth over the gap (measured: 0.7-1.9 mm on seeds 16, 17, 21) and an
    uncertainty of the right size; dropped for 60 frames (0.5 s): invalid, NaN, not bridged."""
    from test_hand_fit import grasp_capture

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=17, seconds=1.5, noise=0.0003, gap_fraction=0.05)
    tr = truth["right"]
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"], offsets=tr["offsets"])
    obs = hand_observations(stream, rig)
    cfg = replace(FitConfig(), sequence=True, bridge=30)
    short = obs.copy()
    short[70:94] = np.nan
    fit = fit_sequence(rig, short, cfg, "right")
    gap = slice(70, 94)
    assert fit.bridged[gap].all() and fit.bridged.sum() == 24 and not fit.valid[gap].any()
    _, per = mpjpe(fit.joints, tr["joints"])
    assert per[gap].mean(-1).max() < 2.5 * MM                                   # ARCTIC's wrist-relative MPJPE
    assert np.linalg.norm(fit.joints[gap] - tr["joints"][gap], axis=-1).mean(-1).max() < 2.5 * MM   # and in place
    unc = fit.uncertainty_mm[gap]
    assert np.isfinite(unc).all() and 0.2 < unc.min() and unc.max() < 5.0       # mm, largest mid-gap
    assert unc[12] > unc[0] and unc[12] > unc[-1]
    assert np.isnan(np.delete(fit.uncertainty_mm, np.arange(70, 94))).all()
    e_valid, _ = mpjpe(fit.joints, tr["joints"], fit.valid)
    assert e_valid < 1.0 * MM

    long = obs.copy()
    long[70:130] = np.nan
    fit = fit_sequence(rig, long, cfg, "right")
    assert not fit.bridged.any() and not fit.valid[70:130].any() and np.isnan(fit.joints[70:130]).all()


def test_without_a_bridge_setting_nothing_is_bridged(hands):
    from test_hand_fit import grasp_capture

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=18, seconds=0.5)
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"], offsets=truth["right"]["offsets"])
    obs = hand_observations(stream, rig)
    obs[20:30] = np.nan
    fit = fit_sequence(rig, obs, replace(FitConfig(), sequence=True), "right")
    assert not fit.bridged.any() and np.isnan(fit.joints[20:30]).all()
    assert fit_sequence(rig, obs, FitConfig(), "right").bridged is None          # per frame: no such flag


def test_gaps_start_from_the_geodesic_between_their_neighbours():
    from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle

    T, J = 7, 2
    rv = np.zeros((T, J, 3))
    rv[:, 0, 2] = np.linspace(0.0, 0.6, T)                                      # a steady turn about z
    R, t = axis_angle_to_matrix(rv), np.linspace(0, 1, T)[:, None] * np.array([0.0, 0.06, 0.0])
    valid = np.ones(T, bool)
    valid[2:5] = False
    Rb, tb = R.copy(), t.copy()
    Rb[2:5], tb[2:5] = np.eye(3), 0.0
    Rf, tf = fill_gaps(Rb, tb, valid, ~valid)
    np.testing.assert_allclose(matrix_to_axis_angle(Rf), rv, atol=1e-12)       # radians
    np.testing.assert_allclose(tf, t, atol=1e-15)                               # metres


def test_the_heavy_tailed_prior_lets_a_burst_through():
    from articap.geometry.rotations import axis_angle_to_matrix

    T, J = 9, 1
    rv = np.zeros((T, J, 3))
    rv[5:, 0, 0] = 0.01 * np.arange(1, T - 4)                                   # a sudden turn from frame 4 on
    R, t = axis_angle_to_matrix(rv), np.zeros((T, 3))
    base = np.array([1e-6, 1e-6])                                               # prior std 1e-3 rad per frame^2
    f = robust_factors(R, t, base, np.ones(T - 2, bool))
    assert f.shape == (T - 2, J + 1)
    np.testing.assert_allclose(f[3, 0], (ROBUST_K / (0.01 / np.sqrt(3e-6))) ** 2, rtol=1e-9)   # the burst
    assert (f[np.arange(T - 2) != 3, 0] == 1.0).all() and (f[:, 1] == 1.0).all()
    q = np.array([1e-6, 1e-6])
    loc = local_variance(R, t, np.ones(T, bool), q, half=1)
    assert (loc >= 1.0).all() and loc[3, 0] > 10 and loc[0, 0] == 1.0


def test_bridged_hand_frames_are_written_to_hands_npz(hands, tmp_path):
    from test_hand_fit import grasp_capture

    from articap.pipelines.files.solutions import save_hands

    models, layout = hands
    stream, truth, shape = grasp_capture(models, layout, seed=19, seconds=0.5)
    rig = hand_rig(models["right"], layout, "right", shape=shape["right"], offsets=truth["right"]["offsets"])
    obs = hand_observations(stream, rig)
    obs[25:35] = np.nan
    fit = fit_sequence(rig, obs, replace(FitConfig(), sequence=True, bridge=30), "right")
    npz, _ = save_hands(tmp_path, "take", {"right": fit})
    with np.load(npz) as z:
        np.testing.assert_array_equal(z["right_bridged"], fit.bridged)
        assert z["right_bridged"][25:35].all() and not z["right_valid"][25:35].any()
        assert np.isfinite(z["right_uncertainty_mm"][25:35]).all() and np.isfinite(z["right_joints"][25:35]).all()
