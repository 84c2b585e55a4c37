"""The body's stage II as a sequence estimate (articap.solvers.body_fit with FitConfig.sequence) against the
per-frame fit: on a simulated open body with marker noise (joint error, acceleration error, the fastest
frames), coupled to the hands' joints (the estimate sees the targets), invalid frames left alone, and on the
real Vicon.c3d the error at held-out marker samples."""
from dataclasses import replace

import numpy as np
import pytest
from conftest import SHARED_DATA

from articap.sim.bodies import reach_hold_motion, simulate_body
from articap.solvers.arctic_metrics import acc_error
from articap.solvers.body_fit import BODY_FIT, body_rig, fit_body_sequence
from articap.solvers.evaluation import mpjpe
from articap.solvers.rig_fit import observations

MM = 1e-3
RATE = 120.0
SEQUENCE = replace(BODY_FIT, sequence=True)
VICON = SHARED_DATA / "c3d" / "Vicon.c3d"


def _plugin_gait_capture(seconds, seed=2026):
    """The open body with Plug-in Gait markers on a reach-and-hold motion (the joints no marker's segment owns
    held still, as bench_body), 0.5 mm noise, 5 % gaps; the rig with the true shape and placements."""
    from articap.sim.bodies import body_model

    rng = np.random.default_rng(seed)
    model, layout = body_model()
    W = np.asarray(model.weights)
    own = {int(np.argmax(W[int(m["vertex"])])) for m in layout.values()}
    still = [j for j in range(1, model.n_joints) if j not in own]
    shape = rng.normal(size=model.n_shape)
    pose, trans = reach_hold_motion(model, int(seconds * RATE), RATE, rng, still=still)
    stream, truth = simulate_body(model, layout, pose, shape, trans, RATE, rng, noise=0.0005)
    brig = body_rig(model, layout, shape=truth["shape"], offsets=truth["offsets"])
    return model, brig, observations(stream, brig.rig), truth


def _scores(fit, truth):
    e, per = mpjpe(fit.joints, truth["joints"], fit.valid)
    rel, rel_t = fit.joints - fit.joints[:, :1], truth["joints"] - truth["joints"][:, :1]
    return e, float(np.nanmean(acc_error(rel, rel_t, RATE, fit.valid))), per


@pytest.fixture(scope="module")
def plugin_gait():
    model, brig, obs, truth = _plugin_gait_capture(3.0)
    return model, brig, obs, truth, fit_body_sequence(brig, obs), fit_body_sequence(brig, obs, SEQUENCE)


def test_sequence_estimate_cuts_the_acceleration_error_and_keeps_the_joints(plugin_gait):
    """3 s at 120 Hz, 0.5 mm noise: MPJPE 4.8 -> 4.4 mm, ACC 47 -> 7 m/s^2 (root-relative joints)."""
    _, _, _, truth, per, seq = plugin_gait
    e0, acc0, _ = _scores(per, truth)
    e1, acc1, _ = _scores(seq, truth)
    np.testing.assert_array_equal(seq.valid, per.valid)
    assert seq.valid.all()
    assert e1 <= e0 and e1 <= 5 * MM
    assert acc1 <= acc0 / 2
    assert seq.marker_rms <= 1 * MM                       # the markers still fitted to their noise


def test_the_fastest_frames_are_no_worse_than_per_frame(plugin_gait):
    """No lag: on the 5 % of frames where the joints move fastest, the joint error is not above the per-frame
    fit's (0.1 mm allowed)."""
    _, _, _, truth, per, seq = plugin_gait
    rel = truth["joints"] - truth["joints"][:, :1]
    speed = np.full(len(rel), -np.inf)
    speed[1:-1] = np.linalg.norm(rel[2:] - rel[:-2], axis=-1).mean(1)
    fast = speed >= np.percentile(speed[1:-1], 95)
    _, _, e0 = _scores(per, truth)
    _, _, e1 = _scores(seq, truth)
    assert e1[fast].mean() <= e0[fast].mean() + 0.1 * MM


def test_invalid_frames_stay_invalid_and_the_rest_is_estimated(plugin_gait):
    _, brig, obs, truth, _, _ = plugin_gait
    obs = obs.copy()
    obs[100:112, 5:] = np.nan                             # 5 markers left: below BODY_FIT.min_markers
    seq = fit_body_sequence(brig, obs, SEQUENCE)
    assert not seq.valid[100:112].any() and seq.valid[:100].all() and seq.valid[112:].all()
    for a in (seq.pose, seq.trans, seq.joints, seq.fitting_err):
        assert np.isnan(a[100:112]).all() and np.isfinite(a[seq.valid]).all()
    e, _ = mpjpe(seq.joints, truth["joints"], seq.valid)
    assert e <= 5 * MM


def test_coupled_sequence_sees_the_hand_targets_where_the_arm_markers_are_gone():
    """The stand-in body without its right forearm and hand markers: only the hand's wrist target places the
    right wrist. The sequence estimate keeps it on the target (as the per-frame fit does) and smooths the
    rest."""
    from test_body_coupling import _capture, _without

    from articap.sim.stand_in_body import stand_in_body, stand_in_layout
    from articap.solvers.body_fit import joint_names

    model = stand_in_body()
    layout = stand_in_layout(model)
    stream, truth = _capture(model, layout, 3, 120)
    w = joint_names(model).index("right_wrist")
    rng = np.random.default_rng(5)
    hand = np.full((len(truth["joints"]), 21, 3), np.nan)
    hand[:, 0] = truth["joints"][:, w] + rng.normal(scale=0.0003, size=(len(hand), 3))
    stream, layout = _without(stream, layout, ("right_elbow", "right_wrist"))
    brig = body_rig(model, layout, shape=truth["shape"], offsets=truth["offsets"])
    obs = observations(stream, brig.rig)
    per = fit_body_sequence(brig, obs, hand_joints={"right": hand})
    seq = fit_body_sequence(brig, obs, SEQUENCE, hand_joints={"right": hand})
    plain = fit_body_sequence(brig, obs, SEQUENCE)
    d = {k: np.linalg.norm(f.joints[:, w] - hand[:, 0], axis=-1) for k, f in (("per", per), ("seq", seq),
                                                                              ("plain", plain))}
    assert d["seq"].max() <= 2 * MM and np.median(d["plain"]) > 5 * MM
    assert seq.marker_rms <= per.marker_rms + 0.2 * MM
    e0, acc0, _ = _scores(per, truth)
    e1, acc1, _ = _scores(seq, truth)
    assert e1 <= e0 + 0.1 * MM and acc1 <= acc0 / 2


def test_coupled_open_body_fingers_keep_the_hands_joints():
    """The open body's fingers, moved by the hands' targets only, stay on the hands' joints when the sequence
    estimate re-estimates the wrist they hang from (their world rotations kept)."""
    from articap.solvers.body_fit import hand_targets
    from articap.solvers.open_body import RIGHT_FINGERS, RIGHT_WRIST

    model, brig, obs, truth = _plugin_gait_capture(1.0, seed=4)
    J = model.n_joints
    right = truth["joints"][:, np.r_[RIGHT_WRIST, RIGHT_FINGERS, J + 5:J + 10]]
    assert len(hand_targets(model, {"right": right})[0]) == 21
    fit = fit_body_sequence(brig, obs, SEQUENCE, hand_joints={"right": right})
    assert fit.valid.all()
    d = np.linalg.norm(fit.joints[:, np.r_[RIGHT_WRIST, RIGHT_FINGERS]] - right[:, :16], axis=-1)
    assert d[:, 0].max() <= 2 * MM and np.median(d[:, 1:]) <= 2 * MM


@pytest.mark.skipif(not VICON.is_file(), reason=f"the real capture {VICON} is not on this machine")
def test_vicon_c3d_held_out_marker_samples_are_nearer_with_the_sequence_estimate():
    """Daphnee (Vicon.c3d, 580 frames at 100 Hz, the shipped daphnee-vicon layout): every tenth marker sample
    held out of stage II; the median over the markers of each one's median distance at its held-out samples
    is 3.9 mm per frame and 2.8 mm as a sequence estimate, while the seen markers' stays within 0.1 mm."""
    from conftest import held_out_mm, vicon_body

    from articap.solvers.body_bootstrap import per_marker_median

    model, brig, obs, hold = vicon_body(VICON)
    train = np.where(hold[..., None], np.nan, obs)

    per = fit_body_sequence(brig, train)
    seq = fit_body_sequence(brig, train, SEQUENCE)
    assert per.valid.all() and seq.valid.all()
    h0, h1 = (held_out_mm(model, brig, obs, hold, f) for f in (per, seq))
    assert h1 <= h0 - 0.5                                  # mm
    fitted = [1e3 * np.median(list(per_marker_median(f).values())) for f in (per, seq)]
    assert fitted[1] <= fitted[0] + 0.15                   # mm, the seen samples


def test_a_larger_rig_solves_shorter_pieces_of_bounded_memory():
    from articap.solvers.hand_sequence import MIN_SEQUENCE_PIECE, SEQUENCE_MEMORY, SEQUENCE_PIECE, sequence_piece

    assert sequence_piece(51) == SEQUENCE_PIECE and sequence_piece(21) == SEQUENCE_PIECE   # a hand, an object
    for n in (75, 120, 165):                              # bodies: 24, 39, 54 joints
        frames = sequence_piece(n)
        assert MIN_SEQUENCE_PIECE <= frames < SEQUENCE_PIECE
        assert frames * n * n <= SEQUENCE_MEMORY * SEQUENCE_PIECE * 51 * 51 or frames == MIN_SEQUENCE_PIECE
