"""ARCTIC's metrics (articap.solvers.arctic_metrics) on tiny cases whose values are known by hand:
millimetres, degrees, per cent and m/s^2, not just "small"."""
import numpy as np
import pytest
from scipy.spatial.distance import pdist

from articap.solvers.arctic_metrics import (
    HandFrames,
    ObjectFrames,
    SequenceFrames,
    aae_deg,
    acc_error,
    cdev_mm,
    contact_windows,
    field_error_mm,
    hands_mean,
    mdev_mm,
    mpjpe_ra_mm,
    mrrpe_mm,
    object_diameter,
    reduce_mean,
    reduce_sequences,
    sequence_metrics,
    skip_ends,
    success_rate_pct,
)

MM = 1e-3


def _joints(rng, T=40):
    return rng.normal(scale=0.05, size=(T, 21, 3))


def test_a_translated_hand_has_zero_root_aligned_mpjpe_and_its_translation_as_mrrpe(rng):
    right, left = _joints(rng), _joints(rng) + [0.3, 0, 0]
    shift = np.array([0.003, -0.004, 0.0])     # 5 mm
    assert np.allclose(mpjpe_ra_mm(right + shift, right), 0, atol=1e-9)
    e = mrrpe_mm(right[:, 0] + shift, left[:, 0], right[:, 0], left[:, 0])
    assert np.allclose(e, 5.0)
    both = mrrpe_mm(right[:, 0] + shift, left[:, 0] + shift, right[:, 0], left[:, 0])
    assert np.allclose(both, 0, atol=1e-9)     # relative roots: a common translation costs nothing


def test_mpjpe_of_one_moved_joint_is_its_share_and_invalid_frames_are_nan(rng):
    gt = _joints(rng, T=5)
    pred = gt.copy()
    pred[:, 7, 2] += 0.021                     # one joint of 21 off by 21 mm -> 1 mm
    valid = np.array([1, 1, 0, 1, 1], bool)
    e = mpjpe_ra_mm(pred, gt, valid)
    assert np.isnan(e[2]) and np.allclose(e[valid], 1.0)


def test_hands_mean_skips_an_absent_or_invalid_hand():
    r = np.array([1.0, np.nan, 3.0])
    l = np.array([3.0, 2.0, np.nan])
    assert np.allclose(hands_mean(r, l), [2.0, 2.0, 3.0])
    assert np.allclose(hands_mean(r, None), [1.0, np.nan, 3.0], equal_nan=True)
    assert np.isnan(hands_mean(np.array([np.nan]), np.array([np.nan]))).all()


def test_one_degree_of_articulation_error_is_aae_one_and_there_is_no_wrapping():
    gt = np.radians(np.linspace(0, 90, 30))
    assert np.allclose(aae_deg(gt + np.radians(1.0), gt), 1.0)
    assert np.allclose(aae_deg(np.radians([-179.0]), np.radians([179.0])), 358.0)
    assert np.isnan(aae_deg(gt, gt, np.zeros(30, bool))).all()


def test_constant_velocity_gives_zero_acc_and_constant_acceleration_its_value(rng):
    rate, T = 120.0, 50
    t = np.arange(T) / rate
    gt = rng.normal(scale=0.05, size=(T, 30, 3))
    moving = gt + t[:, None, None] * np.array([0.4, -0.2, 0.1])           # constant velocity
    e = acc_error(moving, gt, rate)
    assert np.isnan(e[0]) and np.isnan(e[-1]) and np.allclose(e[1:-1], 0, atol=1e-9)
    a = np.array([0.0, 3.0, 4.0])                                         # |a| = 5 m/s^2
    e = acc_error(gt + 0.5 * t[:, None, None] ** 2 * a, gt, rate)
    assert np.allclose(e[1:-1], 5.0, atol=1e-6)
    # h = 1 / rate: the same motion judged at 30 fps would read 16 x smaller
    assert np.allclose(acc_error(gt + 0.5 * t[:, None, None] ** 2 * a, gt, 30.0)[1:-1], 5.0 / 16, atol=1e-6)


def test_acc_is_valid_only_where_the_frame_and_both_neighbours_are(rng):
    T = 12
    gt = rng.normal(size=(T, 4, 3))
    valid = np.ones(T, bool)
    valid[5] = False
    e = acc_error(gt, gt, 30.0, valid)
    assert np.isnan(e[[0, 4, 5, 6, 11]]).all() and np.isfinite(np.delete(e, [0, 4, 5, 6, 11])).all()
    f = acc_error(gt[..., 0], gt[..., 0], 30.0)                          # a scalar field (T, V)
    assert f.shape == (T,) and np.allclose(f[1:-1], 0)


def test_object_diameter_is_the_largest_vertex_distance(rng):
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 2) for z in (0, 3)], float)
    assert object_diameter(cube) == pytest.approx(np.sqrt(14))
    pts = rng.normal(size=(500, 3))
    assert object_diameter(pts) == pytest.approx(pdist(pts).max())
    assert object_diameter(np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0]], float)) == pytest.approx(3.0)   # flat


def test_success_rate_counts_the_vertices_within_five_percent_of_the_diameter(rng):
    T, V = 6, 10
    gt = rng.normal(scale=0.1, size=(T, V, 3))
    base = np.zeros(V, bool)
    base[:4] = True
    diameter = 0.2                                                       # 5 % = 10 mm
    pred = gt + [0.5, 0, 0]                                              # a translation: root-aligned away
    pred[:, 6:, 1] += 0.011                                              # 4 of 10 vertices 11 mm off (not base)
    pred[:, 4, 1] += 0.009                                               # one 9 mm off: still a success
    root = lambda v: v[:, base].mean(axis=1)
    sr = success_rate_pct(pred, gt, root(pred), root(gt), diameter)
    assert np.allclose(sr, 60.0)


def test_contact_deviation_is_the_predicted_distance_of_the_truths_contact_pairs():
    T, Vh, Vo = 3, 4, 5
    obj = np.zeros((T, Vo, 3))
    obj[:, :, 0] = np.arange(Vo) * 0.1
    hand = np.zeros((T, Vh, 3))
    idx = np.array([[2, 3, 0, 1]] * T)
    field = np.array([[0.002, 0.003, 0.05, 0.01]] * T)                  # vertices 0 and 1 in contact (<= 3 mm)
    hand[:, 0] = obj[:, 2] + [0, 0.004, 0]                               # predicted 4 mm off its pair
    hand[:, 1] = obj[:, 3] + [0, 0, 0.006]                               # 6 mm
    hand[:, 2:] = 1.0                                                    # far, not in contact: ignored
    field[2] = 0.05                                                      # frame 2: no contact pair at all
    e = cdev_mm(hand, obj, field, idx)
    assert np.allclose(e[:2], 5.0) and np.isnan(e[2])
    assert np.isnan(cdev_mm(hand, obj, field, idx, np.array([0, 1, 1], bool))[0])


def _contact_track(T, runs, j=3, Vh=2):
    """Truth distance (T, Vh): hand vertex 0 in contact (1 mm) during each run [a, b), else 5 cm."""
    d = np.full((T, Vh), 0.05)
    for a, b in runs:
        d[a:b, 0] = 0.001
    return d, np.full((T, Vh), j)


def test_a_sliding_contact_has_the_known_mdev():
    T = 60
    vo0 = np.zeros((6, 3))
    vo0[:, 0] = np.arange(6) * 0.01
    d, idx = _contact_track(T, [(5, 35)])                                # 30 frames, closes at frame 35
    w = contact_windows(d, idx, vo0)
    assert w.tolist() == [[5, 34, 0, 3]]
    obj = np.tile(vo0, (T, 1, 1)) + np.arange(T)[:, None, None] * [0.0, 0.002, 0.0]   # object moves 2 mm/frame
    hand = np.zeros((T, 2, 3))
    hand[:, 0] = obj[:, 3] + np.arange(T)[:, None] * [0.001, 0, 0]      # the finger slides 1 mm/frame on it
    assert np.allclose(mdev_mm(w, hand, obj), 1.0)
    still = hand.copy()
    still[:, 0] = obj[:, 3]                                              # moves with the object: no deviation
    assert np.allclose(mdev_mm(w, still, obj), 0.0, atol=1e-9)
    valid = np.ones(T, bool)
    valid[10] = False                                                    # steps 9->10 and 10->11 are not counted
    hand[11, 0] += 0.1                                                   # and the jump hidden behind them
    hand[12:, 0] += 0.1
    assert np.allclose(mdev_mm(w, hand, obj, valid), 1.0)


def test_mdev_windows_need_15_frames_closed_runs_and_a_still_object_vertex():
    T = 80
    vo0 = np.zeros((40, 3))
    vo0[:, 0] = np.arange(40) * 0.01                                     # object vertices 1 cm apart
    d, idx = _contact_track(T, [(0, 14), (20, 35), (60, 80)])            # 14 frames; 15 frames; open at the end
    w = contact_windows(d, idx, vo0)
    assert w.tolist() == [[20, 34, 0, 3]]
    assert contact_windows(*_contact_track(T, [(60, 80)]), vo0).shape == (0, 4)   # only an open run: no window
    assert len(mdev_mm(np.zeros((0, 4), int), np.zeros((T, 2, 3)), np.zeros((T, 40, 3)))) == 0
    # sliding: the nearest object vertex walks along the object (1 cm per frame): dropped
    d, idx = _contact_track(T, [(20, 40)])
    idx[20:40, 0] = np.arange(20)
    assert contact_windows(d, idx, vo0).shape == (0, 4)
    # 6 frames on vertex 6, 14 on vertex 5, 1 cm apart: 114 of the 280 unmasked pairs differ, a mean of
    # 4.07 mm > 3 mm: dropped; 2 mm apart (0.81 mm): kept, j = the most frequent
    idx[20:40, 0] = 5
    idx[20:26, 0] = 6
    assert contact_windows(d, idx, vo0).shape == (0, 4)
    assert contact_windows(d, idx, vo0 * 0.2).tolist() == [[20, 39, 0, 5]]
    # the distance must be strictly below 3 mm
    d[20:40, 0] = 0.003
    assert contact_windows(d, idx, vo0 * 0.2).shape == (0, 4)


def test_mdev_sliding_test_masks_the_upper_triangle_of_the_first_15_by_15_block():
    """A 16-frame run whose last nearest vertex is far: of the 16 x 16 matrix, the 120 entries above the
    diagonal of the first 15 x 15 block and its 15 diagonal zeros are masked, leaving 121 entries, 30 of
    them (column 15 and row 15 off the diagonal) at distance D: mean = 30 D / 121."""
    T = 40
    vo0 = np.zeros((10, 3))
    vo0[1, 0] = 0.0161                                                   # 30 * 16.1 / 121 = 3.99 mm > 3 mm
    d, idx = _contact_track(T, [(5, 21)], j=0)
    idx[20, 0] = 1
    assert contact_windows(d, idx, vo0).shape == (0, 4)
    vo0[1, 0] = 0.0120                                                   # 30 * 12 / 121 = 2.98 mm: kept
    assert contact_windows(d, idx, vo0).tolist() == [[5, 20, 0, 0]]


def test_field_error_clamps_the_truth_not_the_prediction():
    gt = np.array([[0.2, 0.05], [0.02, 0.03]])
    pred = np.array([[0.1, 0.05], [0.2, 0.03]])
    # frame 0: truth 0.2 -> 0.1 = the prediction: 0; frame 1: the prediction 0.2 is not clamped: |0.02 - 0.2| / 2
    assert np.allclose(field_error_mm(pred, gt), [0.0, 90.0])
    assert np.isnan(field_error_mm(pred, gt, np.array([False, True]))[0])


def test_reduction_is_frame_weighted_across_sequences():
    a, b = np.full(10, 1.0), np.full(30, 3.0)
    b[:5] = np.nan                                                       # invalid frames do not count
    mean, n = reduce_mean([a, b])
    assert n == 35 and mean == pytest.approx((10 * 1 + 25 * 3) / 35)
    assert np.isnan(reduce_mean([np.array([np.nan]), np.zeros(0)])[0])


def test_skip_ends_keeps_arctics_range():
    assert skip_ends(100) == slice(10, 90)
    assert skip_ends(20) == slice(0, 0) and skip_ends(100, 0) == slice(0, 100)


# ------------------------------------------------------------------------------- a whole sequence

def _scene(rng, T=40):
    """Two hands of 21 joints and 30 vertices, and a two-part object whose vertex 0 coincides with right
    hand vertex 0 (a contact of distance 0) in every frame; fields by brute force nearest vertex."""
    from scipy.spatial.distance import cdist

    t = np.arange(T)[:, None, None]
    obj_v = rng.normal(scale=0.05, size=(1, 20, 3)) + t * [0.001, 0, 0]
    base = np.zeros(20, bool)
    base[:12] = True
    hands = {}
    for k, side in enumerate(("right", "left")):
        j = rng.normal(scale=0.03, size=(1, 21, 3)) + [0.2 * k, 0.2, 0] + t * [0, 0.001, 0]
        v = rng.normal(scale=0.03, size=(1, 30, 3)) + [0.2 * k, 0.2, 0] + t * [0, 0.001, 0]
        hands[side] = [np.broadcast_to(j, (T, 21, 3)).copy(), np.broadcast_to(v, (T, 30, 3)).copy()]
    obj_v = np.broadcast_to(obj_v, (T, 20, 3)).copy()
    hands["right"][1][:, 0] = obj_v[:, 0]
    arti = np.linspace(0, 1, T)

    def frames(hands, obj_v, arti):
        fields = {}
        for side, (_, v) in hands.items():
            D = np.stack([cdist(v[f], obj_v[f]) for f in range(T)])
            fields[f"field_{side[0]}2o"] = np.minimum(D.min(axis=2), 0.1)
            fields[f"index_{side[0]}2o"] = D.argmin(axis=2)
            fields[f"field_o2{side[0]}"] = np.minimum(D.min(axis=1), 0.1)
        return SequenceFrames({s: HandFrames(j, v, np.ones(T, bool)) for s, (j, v) in hands.items()},
                              ObjectFrames(obj_v, base, arti, np.ones(T, bool)), fields)
    return hands, obj_v, arti, frames


def test_sequence_metrics_of_hands_translated_5_mm(rng):
    hands, obj_v, arti, frames = _scene(rng)
    truth = frames(hands, obj_v, arti)
    shift = np.array([0.0, 0.003, 0.004])
    moved = {s: [j + shift, v + shift] for s, (j, v) in hands.items()}
    pred = frames(moved, obj_v, arti + np.radians(1))
    m = sequence_metrics(pred, truth, rate=120.0, diameter=object_diameter(obj_v[0]))
    assert m["frames"] == 20 and m["mpjpe_mm"].shape == (20,)
    assert np.allclose(m["mpjpe_mm"], 0, atol=1e-9) and np.allclose(m["mrrpe_rl_mm"], 0, atol=1e-9)
    assert np.allclose(m["mrrpe_ro_mm"], 5.0) and np.allclose(m["aae_deg"], 1.0)
    assert np.allclose(m["success_rate_pct"], 100.0)
    assert np.allclose(m["cdev_mm"], 5.0)                 # right vertex 0 touched object vertex 0; the left hand has no pair
    assert np.allclose(m["acc_h_ms2"], np.r_[np.nan, np.zeros(18), np.nan], atol=1e-9, equal_nan=True)
    assert np.allclose(m["acc_o_ms2"][1:-1], 0, atol=1e-9)
    # the contact lasts the whole (cropped) sequence, so its run never closes: no MDev window (NaN, as said)
    assert m["mdev_windows"] == 0 and m["mdev_mm"].shape == (0,)
    assert np.isnan(reduce_sequences([m])["mdev_mm"])
    assert m["missing"] == {"right": 0, "left": 0, "object": 0}


def test_sequence_metrics_skip_the_ends_by_default_and_a_hand_may_be_absent(rng):
    hands, obj_v, arti, frames = _scene(rng, T=30)
    truth = frames(hands, obj_v, arti)
    bad = {s: [j.copy(), v.copy()] for s, (j, v) in hands.items()}
    bad["right"][0][:10, 5, 0] += 0.021                      # the first 10 frames: 1 mm of MPJPE on the right hand
    pred = frames(bad, obj_v, arti)
    kept = sequence_metrics(pred, truth, 30.0)
    assert kept["frames"] == 10 and np.allclose(kept["mpjpe_mm"], 0)
    every = sequence_metrics(pred, truth, 30.0, skip=0)
    assert every["frames"] == 30
    assert np.allclose(every["mpjpe_mm"][:10], 0.5) and reduce_mean([every["mpjpe_mm"]])[0] == pytest.approx(5 / 30)
    one = SequenceFrames({"right": pred.hands["right"]}, pred.object, pred.fields)
    m = sequence_metrics(one, truth, 30.0, skip=0)       # the prediction has no left hand
    assert np.allclose(m["mpjpe_mm"][:10], 1.0) and np.isnan(m["mrrpe_rl_mm"]).all()
    assert m["missing"]["left"] == 30 and np.isfinite(m["mrrpe_ro_mm"]).all()


def test_reduce_sequences_weights_by_frame(rng):
    hands, obj_v, arti, frames = _scene(rng, T=60)
    truth = frames(hands, obj_v, arti)
    off = frames(hands, obj_v, arti + np.radians(2))
    two_deg = sequence_metrics(off, truth, 30.0, skip=0)     # 60 frames of 2 deg
    exact = sequence_metrics(truth, truth, 30.0)              # 40 frames (after the skip) of 0 deg
    r = reduce_sequences([two_deg, exact])
    assert r["frames"] == 100 and r["aae_deg"] == pytest.approx(2 * 60 / 100)   # not (2 + 0) / 2
