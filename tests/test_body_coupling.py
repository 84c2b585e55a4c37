"""The body's stage II coupled to the hands' fits (articap.solvers.body_fit hand_joints): the body's wrist and
finger joints agree with the hands' joints where the hands are fitted; the body markers alone decide
elsewhere; the targets never make a frame valid."""
import numpy as np
import pytest

from articap.errors import LayoutError
from articap.sim.bodies import reach_hold_motion, simulate_body
from articap.sim.stand_in_body import stand_in_body, stand_in_layout
from articap.solvers.body_fit import HAND_COUPLING, fit_body, fit_body_sequence, hand_targets, joint_names

RATE = 120.0


def _capture(model, layout, seed, frames, **kw):
    rng = np.random.default_rng(seed)
    shape = rng.normal(scale=1.0, size=model.n_shape)
    pose, trans = reach_hold_motion(model, frames, RATE, rng, still=kw.pop("still", ()))
    return simulate_body(model, layout, pose, shape, trans, RATE, rng, noise=0.0005, **kw)


def _known_fit(truth):
    return {"shape": truth["shape"], "offsets": truth["offsets"]}


def _without(stream, layout, prefixes):
    gone = [lab for lab in layout if lab.startswith(prefixes)]
    assert gone
    return stream.select([lab for lab in stream.labels if lab not in gone]), {k: v for k, v in layout.items()
                                                                              if k not in gone}


@pytest.fixture(scope="module")
def standin():
    model = stand_in_body()
    layout = stand_in_layout(model)
    stream, truth = _capture(model, layout, 3, 72)
    names = joint_names(model)
    w = {s: names.index(f"{s}_wrist") for s in ("left", "right")}
    # the hands' fits: MANO joint 0 at the body's true wrist (0.3 mm noise), the rest unknown to this body
    rng = np.random.default_rng(5)
    hands = {s: np.full((len(truth["joints"]), 21, 3), np.nan) for s in w}
    for s, j in w.items():
        hands[s][:, 0] = truth["joints"][:, j] + rng.normal(scale=0.0003, size=(len(truth["joints"]), 3))
    return model, layout, stream, truth, hands, w


def test_coupled_wrist_follows_the_hand_where_the_arm_markers_are_gone(standin):
    model, layout, stream, truth, hands, w = standin
    stream, layout = _without(stream, layout, ("right_elbow", "right_wrist"))   # forearm and hand markers
    known = _known_fit(truth)
    plain, _, _ = fit_body(model, layout, stream, fitted=known)
    coupled, _, _ = fit_body(model, layout, stream, fitted=known, hand_joints=hands)
    assert plain.valid.all() and coupled.valid.all()
    d_plain = np.linalg.norm(plain.joints[:, w["right"]] - hands["right"][:, 0], axis=-1)
    d_coupled = np.linalg.norm(coupled.joints[:, w["right"]] - hands["right"][:, 0], axis=-1)
    assert d_coupled.max() <= 0.002                 # 2 mm at worst
    # uncoupled, only the blend of the upper-arm skin near the elbow moves the forearm: off by many mm
    assert np.median(d_plain) > 0.005 and d_plain.max() > 0.01
    # the body's own markers are fitted as well as without the coupling
    assert coupled.marker_rms <= plain.marker_rms + 0.0002
    assert coupled.residual.shape == plain.residual.shape == (len(stream.positions), len(layout), 3)


def test_hand_gaps_leave_the_body_markers_to_decide_and_never_validate_a_frame(standin):
    model, layout, stream, truth, hands, w = standin
    hands = {s: h.copy() for s, h in hands.items()}
    hands["left"][10:25] = np.nan                   # the left hand not fitted there
    pos = stream.positions.copy()
    pos[36:40] = np.nan                             # no body markers: invalid even where the hands are fitted
    stream = stream.replace(positions=pos, visible=np.isfinite(pos).all(-1))
    fit, _, _ = fit_body(model, layout, stream, fitted=_known_fit(truth), hand_joints=hands)
    assert not fit.valid[36:40].any() and np.isnan(fit.joints[36:40]).all()
    assert fit.valid[:36].all()
    d = np.linalg.norm(fit.joints[10:25, w["left"]] - truth["joints"][10:25, w["left"]], axis=-1)
    assert d.max() <= 0.003                         # markers on the arm and hand place the wrist anyway


def test_a_stronger_coupling_pulls_harder_against_disagreeing_markers(standin):
    model, layout, stream, truth, hands, w = standin
    off = {s: h + np.array([0.0, 0.0, 0.004]) for s, h in hands.items()}   # the hands' wrists 4 mm high
    known = _known_fit(truth)
    gaps = []
    for c in (4 * HAND_COUPLING, HAND_COUPLING / 4):
        fit, _, _ = fit_body(model, layout, stream, fitted=known, hand_joints=off, coupling=c)
        gaps.append(np.median(np.linalg.norm(fit.joints[:, w["right"]] - off["right"][:, 0], axis=-1)))
    assert gaps[1] < 0.5 * gaps[0]
    assert gaps[1] < 0.002


def test_open_body_fingers_agree_with_the_hands_joints():
    from articap.sim.bodies import segment_layout
    from articap.solvers.open_body import RIGHT_FINGERS, RIGHT_WRIST, open_body

    model = open_body()
    J = model.n_joints
    names = joint_names(model)
    upper = [j for j, n in enumerate(names) if not n.startswith(("left_hip", "left_knee", "left_ankle", "right_hip",
                                                                 "right_knee", "right_ankle"))]
    legs = [j for j in range(J) if j not in upper]
    # body markers on the trunk and left arm; nothing on the right forearm, hand or fingers
    marked = [j for j in upper if not names[j].startswith(("right_elbow", "right_wrist", "right_index", "right_middle",
                                                           "right_pinky", "right_ring", "right_thumb", "left_index",
                                                           "left_middle", "left_pinky", "left_ring", "left_thumb"))]
    layout = segment_layout(model, np.random.default_rng(2), joints=marked)
    stream, truth = _capture(model, layout, 4, 24, still=legs, gap_fraction=0.0)
    right = truth["joints"][:, np.r_[RIGHT_WRIST, RIGHT_FINGERS, J + 5:J + 10]]   # MANO order, tips appended
    ids, tgt = hand_targets(model, {"right": right})
    assert len(ids) == 21 and np.allclose(tgt, right)
    fit = fit_body_sequence(_brig(model, layout, truth), _obs(stream, layout), hand_joints={"right": right})
    assert fit.valid.all()
    d = np.linalg.norm(fit.joints[:, np.r_[RIGHT_WRIST, RIGHT_FINGERS]] - right[:, :16], axis=-1)
    assert d[:, 0].max() <= 0.002 and np.median(d[:, 1:]) <= 0.002


def _brig(model, layout, truth):
    from articap.solvers.body_fit import body_rig

    return body_rig(model, layout, shape=truth["shape"], offsets=truth["offsets"])


def _obs(stream, layout):
    from articap.solvers.rig_fit import observations

    return observations(stream, _brig_rig_labels(layout))


class _brig_rig_labels:   # observations() needs only the rig's labels and count
    def __init__(self, layout):
        self.labels = tuple(layout)
        self.n_markers = len(self.labels)


def test_bad_hand_joints_are_one_clear_error(standin):
    model, layout, stream, truth, hands, _ = standin
    with pytest.raises(LayoutError, match=r"\(T, 21, 3\)"):
        hand_targets(model, {"right": np.zeros((5, 16, 3))})
    with pytest.raises(LayoutError, match="frames"):
        fit_body(model, layout, stream, fitted=_known_fit(truth), hand_joints={"right": hands["right"][:10]})
