"""Stage II as a sequence estimate (articap.solvers.hand_sequence): against the tracked per-frame fit on
procedural grasps and ARCTIC hand motion, at a minimum of the whole cost, invalid frames left alone."""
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
    _frame_terms,
    acceleration_variance,
    cv_frames,
    marker_noise,
    prior_cost,
    refine_sequence,
)
from articap.solvers.marker_solve import FitConfig, apply_step
from articap.solvers.tracking import track

MM = 1e-3
RATE = 120.0


@pytest.fixture(scope="module")
def hands():
    models = {s: load_hand_model("open", s, flat_hand_mean=False) for s in ("left", "right")}
    layout = {}
    for s, m in models.items():
        layout.update(default_hand_layout(m, s))
    return models, layout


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
