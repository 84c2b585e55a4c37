"""Simulated hand captures: markers are skinned vertices plus offsets, gaps favour fingers, dropouts
and swaps do what they say, ARCTIC poses load and resample, a seed repeats the capture."""
import numpy as np
import pytest
from conftest import shared_data

from articap.errors import LayoutError, MarkerDataError
from articap.sim.hands import (
    arctic_hand_poses,
    grasp_release_motion,
    marker_fingers,
    resample_hand_poses,
    simulate_hands,
)
from articap.solvers.hand_layout import default_hand_layout
from articap.solvers.hand_models import load_hand_model
from articap.solvers.lbs import forward, vertex_normals

RATE = 120.0


@pytest.fixture(scope="module")
def right():
    m = load_hand_model("open", "right")
    return m, default_hand_layout(m, "right")


def sim(right, seed=1, T=240, **kw):
    m, lay = right
    rng = np.random.default_rng(seed)
    pose, trans = grasp_release_motion(T, RATE, rng, side="right")
    shape = rng.normal(size=10)
    return simulate_hands({"right": m}, lay, {"right": pose}, {"right": shape}, {"right": trans}, RATE, rng, **kw)


def test_a_seed_gives_the_same_capture_twice(right):
    a, ta = sim(right, seed=3, swaps=1)
    b, tb = sim(right, seed=3, swaps=1)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert ta["swaps"] == tb["swaps"]
    c, _ = sim(right, seed=4)
    assert not np.array_equal(np.nan_to_num(a.positions), np.nan_to_num(c.positions))


def test_noise_free_markers_sit_offset_above_their_vertex_at_rest(right):
    m, lay = right
    T = 3
    stream, truth = simulate_hands({"right": m}, lay, {"right": np.zeros((T, 48))}, {"right": np.zeros(10)},
                                   {"right": np.zeros((T, 3))}, RATE, np.random.default_rng(0), noise=0.0,
                                   gap_fraction=0.0, offset_jitter=0.0)
    vid = np.array([lay[k]["vertex"] for k in stream.labels])
    n = vertex_normals(m.v_template, m.faces)[vid]
    want = m.v_template[vid] + 0.002 * n  # the layout's 2 mm along the rest normal
    np.testing.assert_allclose(stream.positions[0], want, atol=1e-12)  # metres
    assert stream.visible.all()


def test_posed_markers_follow_their_vertex_and_truth_joints_are_the_model_joints(right):
    m, lay = right
    stream, truth = sim(right, noise=0.0, gap_fraction=0.0, offset_jitter=0.0)
    t = truth["right"]
    out = forward(m, t["pose"], t["shape"], t["trans"])
    np.testing.assert_allclose(t["joints"], out.joints, atol=1e-12)
    vid = np.array([lay[k]["vertex"] for k in stream.labels])
    d = np.linalg.norm(stream.positions - out.vertices[:, vid], axis=-1)
    rigid = m.weights[vid].max(1) > 1 - 1e-9
    np.testing.assert_allclose(d[:, rigid], 0.002, atol=1e-9)  # offsets on one bone keep their 2 mm length
    np.testing.assert_allclose(d, 0.002, atol=2e-5)  # blended skinning shortens them by < 0.02 mm
    assert t["joints"].shape == (240, 21, 3)


def test_gap_fraction_is_met_and_fingers_are_hidden_more_than_the_back_of_the_hand(right):
    m, lay = right
    stream, truth = sim(right, T=1200, gap_fraction=0.1)
    hidden = ~stream.visible
    assert abs(hidden.mean() - 0.1) < 0.02
    finger = marker_fingers({"right": m}, {k: lay[k] for k in stream.labels})
    on_finger = np.array([finger[k] is not None for k in stream.labels])
    assert hidden[:, on_finger].mean() > 1.5 * hidden[:, ~on_finger].mean()
    assert np.isnan(stream.positions[hidden]).all() and np.isfinite(stream.positions[~hidden]).all()
    # gaps come in runs, not single samples
    starts = (hidden[1:] & ~hidden[:-1]).sum()
    assert hidden.sum() / max(starts, 1) > 5


def test_finger_dropout_hides_exactly_that_finger_for_that_second(right):
    stream, truth = sim(right, gap_fraction=0.0, finger_dropout=("right", "ring", 0.5, 1.0))
    cols = [i for i, k in enumerate(stream.labels) if k.startswith("R_RNG")]
    assert len(cols) == 3
    assert (~stream.visible[60:180, cols]).all() and stream.visible[:60].all() and stream.visible[180:].all()
    others = [i for i in range(stream.n_markers) if i not in cols]
    assert stream.visible[:, others].all()
    with pytest.raises(LayoutError, match="no markers on the right sixth"):
        sim(right, finger_dropout=("right", "sixth", 0.0, 1.0))


def test_a_swap_exchanges_two_finger_markers_for_a_third_of_the_capture(right):
    stream, truth = sim(right, gap_fraction=0.0, noise=0.0, swaps=1)
    a, b, s, e = truth["swaps"][0]
    ia, ib = stream.index([a, b])
    clean = truth["right"]["markers"]
    order = {k: i for i, k in enumerate(truth["right"]["labels"])}
    np.testing.assert_allclose(stream.positions[s:e, ia], clean[s:e, order[b]], atol=1e-12)
    np.testing.assert_allclose(stream.positions[:s, ia], clean[:s, order[a]], atol=1e-12)
    assert e - s == 80


def test_grasp_release_flexes_the_fingers_toward_the_palm(right):
    m, _ = right
    pose, trans = grasp_release_motion(360, RATE, np.random.default_rng(2), side="right")
    assert pose.shape == (360, 48) and trans.shape == (360, 3)
    local = pose.copy()
    local[:, :3] = 0.0
    j = forward(m, local).joints
    # the back of the hand faces +y (MANO): closing the fist moves the index tip to -y of the open hand
    closed = np.argmax(local[:, 3 * 2 + 2])
    assert j[closed, 17, 1] < j[0, 17, 1] - 0.02 or j[closed, 17, 1] < -0.02
    assert np.abs(np.diff(pose, axis=0)).max() < 0.1  # smooth at 120 Hz (radians per frame)


def test_arctic_poses_load_and_resample_smoothly():
    seq = arctic_hand_poses(shared_data("arctic", "sequences", "s1", "box_use_01.mano.npy"))
    assert set(seq) == {"left", "right"}
    r = seq["right"]
    assert r["pose"].shape[1] == 48 and r["shape"].shape == (10,) and r["rate"] == 30.0
    p, t = resample_hand_poses(r["pose"][:31], r["trans"][:31], 30.0, 120.0)
    assert p.shape == (121, 48) and t.shape == (121, 3)
    from scipy.spatial.transform import Rotation
    # the resampled curve passes through the 30 Hz samples (same rotations, any axis-angle branch)
    a = Rotation.from_rotvec(p[::4].reshape(-1, 3))
    b = Rotation.from_rotvec(r["pose"][:31].reshape(-1, 3))
    assert (a.inv() * b).magnitude().max() < 1e-6
    np.testing.assert_allclose(t[::4], r["trans"][:31], atol=1e-9)


def test_a_file_that_is_not_a_mano_pickle_is_a_marker_data_error(tmp_path):
    bad = tmp_path / "x.mano.npy"
    np.save(bad, np.zeros(3))
    with pytest.raises(MarkerDataError, match="x.mano.npy"):
        arctic_hand_poses(bad)


class _Hostile:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        import os
        return (os.mkdir, (self.target,))


def test_a_hostile_mano_npy_is_refused_without_running_code(tmp_path):
    bad = tmp_path / "evil.mano.npy"
    np.save(bad, np.array({"right": _Hostile(str(tmp_path / "pwned"))}, dtype=object), allow_pickle=True)
    with pytest.raises(MarkerDataError, match="evil.mano.npy"):
        arctic_hand_poses(bad)
    assert not (tmp_path / "pwned").exists()


def test_arctic_fitting_err_is_in_millimetres():
    """Why articap writes fitting_err in mm into <stem>.mano.npy: ARCTIC's own values are 2-3 (mm);
    in metres they would be impossible."""
    d = np.load(shared_data("arctic", "sequences", "s1", "box_use_01.mano.npy"), allow_pickle=True).item()
    for s in ("left", "right"):
        assert 0.5 < np.nanmedian(np.asarray(d[s]["fitting_err"], float)) < 20.0
