import numpy as np
import pytest
import trimesh

from capture.errors import ModelError
from conftest import shared_data
from solvers.lbs import forward
from solvers.open_hand import N_SHAPE, PALM_VERTICES, RELAXED_POSE, WRIST, open_hand

MIDDLE_TIP, THUMB_TIP = 18, 16


@pytest.fixture(scope="module")
def right():
    return open_hand("right")


@pytest.fixture(scope="module")
def left():
    return open_hand("left")


def edges(faces):
    return np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)


def stretch(model, posed):
    e = edges(model.faces)
    rest = np.linalg.norm(model.v_template[e[:, 0]] - model.v_template[e[:, 1]], axis=1)
    return np.linalg.norm(posed[..., e[:, 0], :] - posed[..., e[:, 1], :], axis=-1) / rest


def palm_breadth(model, verts):
    """Width across the metacarpal heads: the palm shell between the index and pinky MCPs."""
    J = model.J_regressor @ model.v_template
    v = model.v_template[PALM_VERTICES]
    level = (v[:, 0] < J[7, 0] + 0.005) & (v[:, 0] > J[1, 0] - 0.01)
    return np.ptp(verts[PALM_VERTICES][level, 2])


def test_open_hand_is_a_watertight_mano_like_mesh(right):
    mesh = trimesh.Trimesh(right.v_template, right.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert 700 <= right.n_vertices <= 900
    shells = mesh.split(only_watertight=False)
    assert len(shells) == 6  # palm + five digits, each closed and facing outward
    assert all(s.is_watertight and s.volume > 0 for s in shells)
    out = forward(right, np.zeros(48))
    assert out.joints.shape == (21, 3) and right.n_joints == 16 and right.n_shape == N_SHAPE == 10
    np.testing.assert_allclose(right.weights.sum(1), 1.0, atol=1e-12)
    np.testing.assert_allclose(right.J_regressor.sum(1), 1.0, atol=1e-12)
    assert right.weights.min() >= 0.0
    np.testing.assert_allclose(out.joints[0], WRIST, atol=1e-12)  # MANO's wrist joint position
    np.testing.assert_array_equal(right.posedirs, 0.0)
    np.testing.assert_array_equal(right.pose_mean, 0.0)


def test_rest_frame_matches_mano_orientation(right):
    J = forward(right, np.zeros(48)).joints
    # fingers point along -x, thumb on +z, the thumb lies palmar (-y) of the knuckles
    for mcp, tip in ((1, 17), (4, 18), (10, 19), (7, 20)):
        d = J[tip] - J[mcp]
        assert d[0] < -0.9 * np.linalg.norm(d)
    assert J[1, 2] > J[4, 2] > J[10, 2] > J[7, 2]  # index, middle, ring, pinky from the thumb side
    assert J[THUMB_TIP, 2] > J[1, 2] + 0.04 and J[THUMB_TIP, 1] < J[1, 1] - 0.01
    # each fingertip joint is the end of its own digit's chain
    for tip, last in zip(range(16, 21), (15, 3, 6, 12, 9)):
        assert np.linalg.norm(J[tip] - J[last]) < 0.035
        assert np.argmin(np.linalg.norm(J[:16] - J[tip], axis=1)) == last


def test_adult_proportions(right):
    J = forward(right, np.zeros(48)).joints
    length = np.linalg.norm(J[MIDDLE_TIP] - J[0])
    assert 0.180 <= length <= 0.195  # adult hand length ~ 17.5 (women) to 19.5 cm (men)
    assert 0.078 <= palm_breadth(right, right.v_template) <= 0.092  # metacarpal breadth ~8.5 cm
    phalanges = np.linalg.norm(np.diff(J[[4, 5, 6, 18]], axis=0), axis=1)
    np.testing.assert_allclose(phalanges, [0.043, 0.027, 0.023], atol=1e-3)  # middle finger (m)
    assert np.linalg.norm(J[17] - J[1]) < np.linalg.norm(J[18] - J[4])  # index shorter than middle
    assert np.linalg.norm(J[20] - J[7]) < np.linalg.norm(J[17] - J[1])  # pinky the shortest finger


def test_positive_flexion_bends_toward_the_palm_like_mano(right):
    for j, tip in ((1, 17), (5, 18), (11, 19), (8, 20)):
        pose = np.zeros(48)
        pose[3 * j + 2] = 0.5
        moved = forward(right, pose).joints[tip] - forward(right, np.zeros(48)).joints[tip]
        assert moved[1] < -0.005  # toward -y, the palm side


def test_bending_a_finger_90_degrees_moves_only_that_finger_and_stays_smooth(right):
    rest = right.v_template
    for j in range(1, 16):
        pose = np.zeros(48)
        pose[3 * j + 2] = np.pi / 2
        posed = forward(right, pose).vertices
        chain = [j]
        for k in range(j + 1, 16):  # j and its descendants
            if right.parents[k] in chain:
                chain.append(k)
        free = right.weights[:, chain].sum(1) == 0
        np.testing.assert_allclose(posed[free], rest[free], atol=1e-15)  # the rest of the hand does not move
        r = stretch(right, posed)
        assert 0.35 < r.min() and r.max() < 3.0, (j, r.min(), r.max())  # no vertex jumps through


def test_skinning_is_a_smooth_blend_across_each_joint(right):
    # a vertex ring exactly at a joint is split half and half between the two bones
    for j in (2, 5, 8, 11, 14):
        ring = np.flatnonzero(right.J_regressor[j])
        np.testing.assert_allclose(right.weights[ring][:, right.parents[j]], 0.5, atol=1e-12)
        np.testing.assert_allclose(right.weights[ring][:, j], 0.5, atol=1e-12)


@pytest.mark.parametrize("k, name", [(0, "size"), (1, "palm_width"), (2, "finger_length"), (3, "thickness"),
                                     (4, "thumb_length"), (7, "little_length")])
def test_shape_components_change_what_they_are_named_for(right, k, name):
    b = np.zeros(10)
    b[k] = 1.0
    base = forward(right, np.zeros(48))
    out = forward(right, np.zeros(48), b)
    J0, J1 = base.joints, out.joints

    def seg(J, a, c):
        return np.linalg.norm(J[c] - J[a])

    length = seg(J1, 0, 18) / seg(J0, 0, 18)
    finger = seg(J1, 4, 18) / seg(J0, 4, 18)
    thumb = seg(J1, 13, 16) / seg(J0, 13, 16)
    pinky = seg(J1, 7, 20) / seg(J0, 7, 20)
    breadth = palm_breadth(right, out.vertices) - palm_breadth(right, base.vertices)
    thick = np.ptp(out.vertices[PALM_VERTICES, 1]) - np.ptp(base.vertices[PALM_VERTICES, 1])
    if name == "size":
        assert length == pytest.approx(1.05, abs=0.003) and thumb == pytest.approx(1.05, abs=0.003)
    elif name == "palm_width":
        assert 0.003 < breadth < 0.006 and abs(length - 1) < 0.003 and abs(thick) < 1e-4
    elif name == "finger_length":
        assert finger == pytest.approx(1.05, abs=0.003) and abs(thumb - 1) < 1e-9 and abs(breadth) < 1e-9
    elif name == "thickness":
        assert 0.001 < thick < 0.004 and abs(length - 1) < 1e-5
    elif name == "thumb_length":
        assert thumb == pytest.approx(1.06, abs=0.003) and abs(length - 1) < 1e-9
    elif name == "little_length":
        assert pinky == pytest.approx(1.06, abs=0.003) and abs(finger - 1) < 1e-9
    # the wrist joint stays put for every shape; the other joints follow the vertices
    np.testing.assert_allclose(J1[0], WRIST, atol=1e-12)


def test_left_hand_is_the_mirror_of_the_right(right, left, rng):
    flip = np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(left.v_template, right.v_template * flip, atol=1e-15)
    np.testing.assert_array_equal(left.faces, right.faces[:, ::-1])
    mesh = trimesh.Trimesh(left.v_template, left.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0 and left.side == "left"
    pose = rng.normal(scale=0.4, size=48)
    shape = rng.normal(size=10)
    mirrored = pose * np.tile([1.0, -1.0, -1.0], 16)  # the mirror image of an axis-angle rotation
    np.testing.assert_allclose(forward(left, mirrored, shape).vertices, forward(right, pose, shape).vertices * flip,
                               atol=1e-12)


def test_relaxed_mean_and_bad_side(right):
    relaxed = open_hand("right", flat_hand_mean=False)
    np.testing.assert_array_equal(relaxed.pose_mean, RELAXED_POSE)
    np.testing.assert_allclose(forward(relaxed, np.zeros(48)).vertices, forward(right, RELAXED_POSE).vertices)
    with pytest.raises(ModelError, match="side must be 'right' or 'left', got 'up'"):
        open_hand("up")


@pytest.mark.parametrize("sequence", ["box_grab_01", "laptop_use_01"])
def test_real_arctic_poses_keep_the_open_hand_in_one_piece(sequence):
    path = shared_data("arctic", "sequences", "s1", f"{sequence}.mano.npy")
    data = np.load(path, allow_pickle=True).item()
    for side in ("right", "left"):
        model = open_hand(side, flat_hand_mean=False)  # ARCTIC's poses are relative to a mean hand
        h = data[side]
        frames = np.arange(0, len(h["pose"]), 10)
        pose = np.concatenate([h["rot"][frames], h["pose"][frames]], axis=1)
        out = forward(model, pose, None, h["trans"][frames])
        wrist = out.joints[:, :1]
        reach = np.linalg.norm(out.vertices - wrist, axis=-1)
        assert np.isfinite(out.vertices).all()
        assert reach.max() < 0.23  # nothing flies off: the open hand spans 0.20 m from the wrist at most
        assert np.ptp(out.vertices, axis=1).max() < 0.25
        r = stretch(model, out.vertices)
        assert np.quantile(r, 0.999) < 3.0 and r.max() < 6.0
