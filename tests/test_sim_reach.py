"""articap.sim.reach: the open body following simulated hands (IK of its arms and fingers), and the hand shapes
matched to the body's own hands."""
import numpy as np
import pytest

from articap.errors import ModelError
from articap.sim.hands import grasp_release_motion
from articap.sim.interaction import hand_models
from articap.sim.reach import hand_frames, matching_hand_shape, reach_motion
from articap.solvers.body_fit import hand_targets
from articap.solvers.lbs import forward
from articap.solvers.open_body import open_body

RATE = 120.0
SIDES = ("left", "right")


@pytest.fixture(scope="module")
def reached():
    body = open_body()
    rng = np.random.default_rng(7)
    shape = rng.normal(size=body.n_shape)
    models = hand_models()
    shapes = {s: matching_hand_shape(body, shape, models[s], s) for s in SIDES}
    hands = {}
    for s in SIDES:
        pose, trans = grasp_release_motion(90, RATE, rng, side=s)
        hands[s] = hand_frames(models[s], pose, shapes[s], trans)
    pose, trans, info = reach_motion(body, shape, hands, RATE, np.random.default_rng(8))
    joints = forward(body, pose, shape, trans, vertex_ids=[]).joints
    return body, shape, hands, pose, trans, info, joints


def test_the_body_hands_lie_on_the_simulated_hands(reached):
    body, _, hands, _, _, info, joints = reached
    assert not info["unreached"].any()
    for s in SIDES:
        ids, target = hand_targets(body, {s: hands[s]["joints"]})
        d = np.linalg.norm(joints[:, ids] - target, axis=-1)          # (T, 21) metres, MANO order
        assert d[:, 0].max() <= 0.012 and np.median(d) <= 0.008       # wrist; every joint and tip
        assert np.allclose(d[:, 0], info["wrist_error"][:, SIDES.index(s)], atol=1e-9)


def test_the_placement_is_the_least_squares_one_no_rigid_move_improves_it(reached):
    """What the body fit's coupling minimises: the 21 joints' squared distances; a rigid move of the placed
    hand (Kabsch of its joints onto the simulated hand's) finds nothing better than a few tenths of a mm."""
    from articap.geometry.kabsch import fit_rigid

    body, _, hands, _, _, _, joints = reached
    for s in SIDES:
        ids, target = hand_targets(body, {s: hands[s]["joints"]})
        R, t = fit_rigid(joints[:, ids], target)
        moved = joints[:, ids] @ np.swapaxes(R, -1, -2) + t[:, None]
        before = np.sqrt(np.mean(np.sum((joints[:, ids] - target) ** 2, -1)))
        after = np.sqrt(np.mean(np.sum((moved - target) ** 2, -1)))
        assert before - after <= 0.0003


def test_the_wrists_follow_the_hands_as_they_move(reached):
    body, _, hands, _, trans, _, joints = reached
    names = list(body.joint_names)
    for s in SIDES:
        w = joints[:, names.index(f"{s}_wrist")]
        travel = np.linalg.norm(hands[s]["joints"][:, 0] - hands[s]["joints"][0, 0], axis=-1)
        assert travel.max() > 0.02                                    # the hand moves by centimetres
        assert np.linalg.norm(w - hands[s]["joints"][:, 0], axis=-1).max() <= 0.012
    assert np.ptp(trans, axis=0).max() < 0.1                          # the body sits: its pelvis drifts a little


def test_a_seed_gives_the_same_motion_twice(reached):
    body, shape, hands, pose, trans, _, _ = reached
    again = reach_motion(body, shape, hands, RATE, np.random.default_rng(8))
    assert np.array_equal(again[0], pose) and np.array_equal(again[1], trans)


def test_hand_shapes_matched_to_the_body_shrink_the_gap():
    """The hands of one person: the open hand's shape nearest the body's own hand brings the hands' digit
    proportions closer than the mean hand does."""
    from articap.sim.reach import FINGERS, TIPS, _hand_lengths, _Ids
    from articap.solvers.lbs import shaped_rest

    body = open_body()
    shape = np.random.default_rng(3).normal(size=body.n_shape)
    hand = hand_models()["right"]
    ids = _Ids(body)
    vb, Jb = (a[0] for a in shaped_rest(body, shape))
    tips = [vb[body.tip_vertices[5 + TIPS.index(f)]] for f in FINGERS]
    want = _hand_lengths(Jb, ids.fingers["right"], tips, ids.names["right_wrist"])

    def gap(beta):
        v, J = (a[0] for a in shaped_rest(hand, beta))
        got = _hand_lengths(J, [[1 + 3 * f, 2 + 3 * f, 3 + 3 * f] for f in range(5)],
                            [v[hand.tip_vertices[TIPS.index(f)]] for f in FINGERS], 0)
        return np.sqrt(np.mean((got - want) ** 2))

    beta = matching_hand_shape(body, shape, hand, "right")
    assert gap(beta) < 0.8 * gap(np.zeros(hand.n_shape))


def test_a_body_without_the_open_body_joints_is_refused():
    from articap.sim.stand_in_body import stand_in_body

    hands = {s: {"joints": np.zeros((3, 21, 3)), "rotations": np.tile(np.eye(3), (3, 16, 1, 1)),
                 "rest": np.zeros((16, 3))} for s in SIDES}
    with pytest.raises(ModelError, match="lacks the open body's arm and finger joints"):
        reach_motion(stand_in_body(), np.zeros(10), hands, RATE, np.random.default_rng(0))
    with pytest.raises(ModelError, match="both hands are needed"):
        reach_motion(open_body(), np.zeros(10), {"left": hands["left"]}, RATE, np.random.default_rng(0))


def test_no_joint_turns_by_more_than_a_few_degrees_between_frames(reached):
    """The forearm's twist is split between the elbow and the wrist from its unwrapped angle: where the twist
    the hand needs passes a half turn, neither joint flips."""
    from articap.geometry.rotations import axis_angle_to_matrix

    body, _, _, pose, _, _, _ = reached
    R = axis_angle_to_matrix(pose.reshape(len(pose), -1, 3))
    step = np.degrees(np.arccos(np.clip((np.einsum("tjab,tjab->tj", R[1:], R[:-1]) - 1) / 2, -1, 1)))
    assert step.max() < 10.0
