import numpy as np
import pytest
import trimesh
from conftest import shared_data

from articap.errors import ModelError
from articap.solvers.lbs import forward
from articap.solvers.open_hand import N_SHAPE, PALM_VERTICES, RELAXED_POSE, WRIST, open_hand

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
                                     (4, "thumb_length"), (5, "palm_length"), (6, "index_ring_ratio"),
                                     (7, "little_length"), (8, "finger_girth"), (9, "wrist_width")])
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
    elif name == "palm_length":
        assert seg(J1, 0, 4) / seg(J0, 0, 4) == pytest.approx(1.04, abs=0.003) and abs(finger - 1) < 1e-9
    elif name == "index_ring_ratio":
        assert seg(J1, 1, 17) / seg(J0, 1, 17) == pytest.approx(1.03, abs=0.002)
        assert seg(J1, 10, 19) / seg(J0, 10, 19) == pytest.approx(0.97, abs=0.002) and abs(finger - 1) < 1e-9
    elif name == "finger_girth":
        ring = np.flatnonzero(right.J_regressor[5])  # the middle finger's PIP ring
        girth = np.ptp(out.vertices[ring, 2]) / np.ptp(base.vertices[ring, 2])
        assert girth == pytest.approx(1.07, abs=0.005) and abs(thick) < 1e-9 and abs(length - 1) < 1e-5
    elif name == "wrist_width":
        ring = np.flatnonzero(right.J_regressor[0])  # the wrist ring
        assert np.ptp(out.vertices[ring, 2]) / np.ptp(base.vertices[ring, 2]) == pytest.approx(1.06, abs=0.003)
        assert abs(breadth) < 1e-9 and abs(length - 1) < 1e-9
    # the wrist joint stays put for every shape; the other joints follow the vertices
    np.testing.assert_allclose(J1[0], WRIST, atol=1e-12)


def test_shapes_within_three_sd_stay_valid_hands(right, rng):
    betas = rng.uniform(-3, 3, size=(8, 10))
    out = forward(right, np.zeros((8, 48)), betas)
    for v, J in zip(out.vertices, out.joints):
        shells = trimesh.Trimesh(v, right.faces, process=False).split(only_watertight=False)
        assert all(s.is_watertight and s.volume > 5e-6 for s in shells)  # none turns inside out
        assert 0.15 < np.linalg.norm(J[MIDDLE_TIP] - J[0]) < 0.23
    # shape is linear: coefficients add
    a, b = betas[0], betas[1]
    np.testing.assert_allclose(forward(right, np.zeros(48), a + b).vertices - right.v_template,
                               (forward(right, np.zeros(48), a).vertices - right.v_template)
                               + (forward(right, np.zeros(48), b).vertices - right.v_template), atol=1e-12)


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


def point_mesh_distance(points, mesh):
    """(N,) unsigned distance, metres, from points (N, 3) to a triangle mesh (python-fcl BVH)."""
    import fcl

    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.vertices), len(mesh.faces))
    bvh.addSubModel(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32))
    bvh.endModel()
    target = fcl.CollisionObject(bvh, fcl.Transform())
    out = []
    for p in points:
        probe = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform(np.asarray(p, dtype=np.float64)))
        out.append(fcl.distance(probe, target, fcl.DistanceRequest(), fcl.DistanceResult()))
    return np.array(out)


@pytest.mark.parametrize("sequence, obj", [("box_grab_01", "box"), ("box_use_01", "box"), ("laptop_use_01", "laptop")])
def test_real_arctic_grasps_put_open_hand_fingertips_on_the_object(sequence, obj):
    """ARCTIC's MANO poses drive the open hand onto the real object: its rest frame and proportions match
    MANO's. RELAXED_POSE was fitted on box_use_01 and laptop_use_01; box_grab_01 is held out."""
    from articap.geometry.rotations import axis_angle_to_matrix

    data = np.load(shared_data("arctic", "sequences", "s1", f"{sequence}.mano.npy"), allow_pickle=True).item()
    motion = np.load(shared_data("arctic", "sequences", "s1", f"{sequence}.object.npy"))
    parts = {p: trimesh.load(shared_data("arctic", "objects", obj, f"{p}.obj")) for p in ("top", "bottom")}
    frames = np.arange(0, len(motion), 15)
    R = axis_angle_to_matrix(motion[frames, 1:4])
    t = motion[frames, 4:] / 1000.0  # ARCTIC's object translation is in millimetres
    R_top = axis_angle_to_matrix(motion[frames, :1] * np.array([0.0, 0.0, -1.0]))  # top about (0, 0, -1)

    def tip_distances(side, flat):
        h = data[side]
        pose = np.concatenate([h["rot"][frames], h["pose"][frames]], axis=1)
        tips = forward(open_hand(side, flat_hand_mean=flat), pose, None, h["trans"][frames]).joints[:, 16:21]
        canon = np.einsum("tba,tnb->tna", R, tips - t[:, None])  # world -> object frame
        d_bottom = point_mesh_distance(canon.reshape(-1, 3), parts["bottom"])
        d_top = point_mesh_distance(np.einsum("tba,tnb->tna", R_top, canon).reshape(-1, 3), parts["top"])
        return np.minimum(d_bottom, d_top).reshape(len(frames), 5)  # (frames, thumb..pinky), metres

    for side in ("right", "left"):
        d = tip_distances(side, flat=False)
        nearest = d.min(axis=1)
        assert np.quantile(d[:, 0], 0.2) < 0.006 and np.quantile(d[:, 1], 0.2) < 0.006, side  # thumb, index
        assert np.quantile(nearest, 0.25) < 0.003 and np.median(nearest) < 0.012, side
        # the same poses on the flat hand miss the object: ARCTIC's poses are relative to a mean hand
        assert np.median(tip_distances(side, flat=True).min(axis=1)) > 0.025, side
