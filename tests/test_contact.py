"""Contact labels: analytic cases with exact answers, and posed open hands against the brute-force truth."""
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from articap.sim.contact_truth import brute_force_contact
from articap.sim.objects import procedural_objects
from articap.solvers.contact import ContactConfig, HandTrack, PartTrack, contact_sequence
from articap.solvers.lbs import forward
from articap.solvers.open_hand import open_hand

CFG = ContactConfig()


def still(mesh, T=1):
    return PartTrack(mesh, np.repeat(np.eye(3)[None], T, 0), np.zeros((T, 3)), np.ones(T, bool))


def hand(vertices, faces):
    v = np.asarray(vertices, dtype=np.float64)
    v = v[None] if v.ndim == 2 else v
    return HandTrack(v, np.asarray(faces), np.ones(len(v), bool))


def both(hands, parts, cfg=CFG):
    fast, truth = contact_sequence(hands, parts, cfg), brute_force_contact(hands, parts, cfg)
    assert set(fast) == set(truth)
    for k in fast:
        if fast[k].dtype == np.float32:
            np.testing.assert_allclose(fast[k], truth[k], atol=1e-6, equal_nan=True, err_msg=k)
        elif fast[k].ndim:
            np.testing.assert_array_equal(fast[k], truth[k], err_msg=k)
    return fast


def test_sphere_on_a_plane():
    plate = trimesh.creation.box((0.2, 0.2, 0.01)).subdivide_to_size(0.01)
    plate.apply_translation([0, 0, -0.005])  # top face at z = 0
    ball = trimesh.creation.icosphere(3, radius=0.02)
    ball.apply_translation([0, 0, 0.02 - ball.vertices[:, 2].min() + 0.0005])  # lowest vertex 0.5 mm above
    out = both({"right": hand(ball.vertices, ball.faces)}, {"base": still(plate)})
    z = ball.vertices[:, 2]
    np.testing.assert_allclose(out["right_distance"][0], np.minimum(z, 0.02), atol=1e-7)
    np.testing.assert_array_equal(out["right_part"][0], np.where(z <= 0.003, 1, 0))


def test_box_on_box_at_a_known_face():
    low = trimesh.creation.box((0.1, 0.1, 0.1))  # top face at z = 0.05
    top = trimesh.creation.box((0.04, 0.04, 0.04)).subdivide_to_size(0.01)
    top.apply_translation([0.01, -0.02, 0.05 + 0.02 + 0.001])  # 1 mm gap over the top face
    out = both({"left": hand(top.vertices, top.faces)}, {"moving": still(low)})
    z = top.vertices[:, 2] - 0.05
    np.testing.assert_allclose(out["left_distance"][0], np.minimum(z, 0.02), atol=1e-7)
    np.testing.assert_array_equal(out["left_part"][0], np.where(np.isclose(z, 0.001), 2, 0))
    assert out["moving_hand"][0].sum() == 0  # the low box's corners are far from the small one


def capsule_finger(depth_below_top, radius=0.008, length=0.06):
    """A capsule along z whose tip is depth_below_top under z = 0."""
    c = trimesh.creation.capsule(height=length, radius=radius, count=[24, 24])
    c.apply_translation([0, 0, -c.vertices[:, 2].min() - depth_below_top])
    return c


def test_capsule_finger_through_a_thin_plate_counts_the_passed_through_tip():
    plate = trimesh.creation.box((0.1, 0.1, 0.004)).subdivide_to_size(0.005)
    plate.apply_translation([0, 0, -0.002])  # from z = -4 mm to 0
    finger = capsule_finger(0.012)  # tip 8 mm below the plate
    out = both({"right": hand(finger.vertices, finger.faces)}, {"base": still(plate)})
    z = finger.vertices[:, 2]
    lab = out["right_part"][0] > 0
    below = z < -0.004 - 1e-9
    assert lab[np.argmin(z)]  # the tip, 8 mm through and outside again, counts
    assert lab[below].all()  # every passed-through vertex is within the 10 mm cut-off
    inside = (z > -0.004) & (z < 0)
    assert lab[inside].all()
    assert not lab[z > 0.0035].any()  # the free side counts only by the 3 mm threshold
    # without the ring split the tip would not count: a cut-off of 5 mm keeps only the part near the plate
    out5 = contact_sequence({"right": hand(finger.vertices, finger.faces)}, {"base": still(plate)},
                            ContactConfig(penetration_cutoff_m=0.005))
    assert not out5["right_part"][0][np.argmin(z)]


def test_deep_fitting_failure_is_cut_off():
    block = trimesh.creation.box((0.1, 0.1, 0.05)).subdivide_to_size(0.01)
    block.apply_translation([0, 0, -0.025])  # top at z = 0
    finger = capsule_finger(0.030)  # 30 mm deep
    out = both({"right": hand(finger.vertices, finger.faces)}, {"base": still(block)})
    z = finger.vertices[:, 2]
    lab = out["right_part"][0] > 0
    d = out["right_distance"][0]
    assert not lab[np.argmin(z)] and not lab[d < -0.0101].any()
    np.testing.assert_array_equal(lab[(z < 0) & (d >= -0.0099)], True)  # the shallow part still counts


def test_hand_5mm_away_has_no_contact():
    model = open_hand("right")
    v = forward(model, np.zeros(48)).vertices
    plate = trimesh.creation.box((0.3, 0.3, 0.01)).subdivide_to_size(0.02)
    v = v - [0, v[:, 1].min() - 0.005 - 0.005, 0]  # plate top at y = 0.005... lowest hand vertex at +5 mm
    plate.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    out = both({"right": hand(v, model.faces)}, {"base": still(plate)})
    assert out["right_part"].sum() == 0 and out["base_hand"].sum() == 0
    assert out["right_distance"].min() == pytest.approx(0.005, abs=1e-6)


def grasps(T, seed):
    rng = np.random.default_rng(seed)
    obj = procedural_objects()["box"].object
    meshes = {p: m.subdivide_to_size(0.03) for p, m in obj.meshes.items()}
    R = Rotation.random(T, random_state=seed).as_matrix()
    t = rng.uniform(-0.1, 0.1, (T, 3))
    hands = {}
    for side in ("left", "right"):
        model = open_hand(side)
        v = forward(model, rng.normal(scale=0.3, size=(T, 48))).vertices
        out = np.empty_like(v)
        for f in range(T):
            pts, fid = trimesh.sample.sample_surface(meshes["base"], 1, seed=seed * 100 + f + (side == "left"))
            target = pts[0] + meshes["base"].face_normals[fid[0]] * rng.uniform(-0.008, 0.004)
            w = v[f] - v[f, model.tip_vertices[rng.integers(5)]] + target
            out[f] = w @ R[f].T + t[f]
        hands[side] = HandTrack(out, model.faces, rng.random(T) > 0.15)
    parts = {p: PartTrack(meshes[p], R, t, np.ones(T, bool)) for p in ("base", "moving")}
    return hands, parts


def f1(a, b):
    return 2 * (a & b).sum() / max(a.sum() + b.sum(), 1)


@pytest.mark.slow
def test_posed_open_hands_against_brute_force():
    hands, parts = grasps(8, 7)
    fast, truth = contact_sequence(hands, parts), brute_force_contact(hands, parts)
    for k in ("left_part", "right_part", "base_hand", "moving_hand"):
        assert f1(fast[k] > 0, truth[k] > 0) >= 0.99, k
        assert (fast[k] > 0).sum() > 20  # the scene really has contact
    for k in ("left_distance", "right_distance", "base_distance", "moving_distance"):
        np.testing.assert_allclose(fast[k], truth[k], atol=1e-5, equal_nan=True, err_msg=k)
        assert (fast[k] < 0).any()  # and penetration


def test_invalid_frames_are_nan_and_zero():
    hands, parts = grasps(4, 3)
    hands = {"right": HandTrack(hands["right"].vertices, hands["right"].faces, np.array([1, 0, 1, 1], bool))}
    parts = {p: PartTrack(tr.mesh, tr.R, tr.t, np.array([1, 1, 0, 1], bool)) for p, tr in parts.items()}
    out = contact_sequence(hands, parts)
    assert set(out) == {"right_distance", "right_part", "base_distance", "base_hand", "moving_distance",
                        "moving_hand", "threshold_m", "penetration_cutoff_m", "max_distance_m"}
    for k in ("right_distance", "base_distance", "moving_distance"):
        assert np.isnan(out[k][[1, 2]]).all() and not np.isnan(out[k][[0, 3]]).any()
    for k in ("right_part", "base_hand", "moving_hand"):
        assert (out[k][[1, 2]] == 0).all()
    assert out["threshold_m"].shape == () and out["right_distance"].dtype == np.float32
    assert out["right_part"].dtype == np.int8


@pytest.mark.slow
def test_folded_finger_skin_on_arctic_replay_is_inside():
    """ARCTIC's box_use_01 on the open hand: where a bent finger's skin folds into itself, an object
    vertex is covered twice (winding number 2). Ray parity and libigl's raw winding-number distance
    (scaled by 1 - 2w) both got it wrong; the labels and signed distances must match the brute force."""
    from conftest import shared_data

    from articap.pipelines.demo.truth import truth_tracks
    from articap.sim.interaction import replay_arctic

    root = shared_data("arctic")
    seq = root / "sequences" / "s1"
    _, truth = replay_arctic(seq / "box_use_01.object.npy", seq / "box_use_01.mano.npy", root / "objects" / "box",
                             np.random.default_rng(0), frames=(100, 103))
    hands, parts = truth_tracks(truth)
    fast, slow = contact_sequence(hands, parts), brute_force_contact(hands, parts)
    for k in ("left_part", "right_part", "base_hand", "moving_hand"):
        assert np.array_equal(fast[k], slow[k]), k
    for k in ("left_distance", "right_distance", "base_distance", "moving_distance"):
        assert np.nanmax(np.abs(fast[k].astype(float) - slow[k])) < 1e-5, k
    assert fast["moving_distance"][0, 167] == pytest.approx(-0.002015, abs=2e-6)   # the doubly covered vertex
