"""Simulated two-hand interactions: the hands really touch the parts while grasping (a few mm in and
out) and are far on approach, the moving hand rides the articulation, one stream holds both hands and
the object, a seed repeats the capture, and ARCTIC's files replay to their own poses."""
import numpy as np
import pytest
from conftest import shared_data

from articap.errors import ArticapError
from articap.sim.grasps import FINGERS, signed_distance
from articap.sim.interaction import PHASES, part_poses, replay_arctic, simulate_interaction
from articap.sim.objects import procedural_objects
from articap.solvers.lbs import forward

T, RATE = 240, 60.0
DISTAL = {"thumb": 15, "index": 3, "middle": 6, "ring": 12, "pinky": 9}


@pytest.fixture(scope="module")
def sims():
    return procedural_objects()


@pytest.fixture(scope="module")
def small_box(sims):
    return simulate_interaction(sims["box"], 24, 30.0, np.random.default_rng(5))


@pytest.fixture(scope="module")
def box_run(sims):
    return simulate_interaction(sims["box"], T, RATE, np.random.default_rng(7))


def _hand_vertices(truth, side):
    h = truth["hands_npz"]
    pose = np.concatenate([h[f"{side}_rot"], h[f"{side}_pose"]], axis=1)
    return forward(truth["models"][side], pose, h[f"{side}_shape"], h[f"{side}_trans"])


def _poses(truth):
    o = truth["object_npz"]
    return part_poses(o["arti"], o["rot"], o["trans"], truth["axis_point"], truth["axis_direction"])


def _to_part(points, R, t):
    """World (T, N, 3) -> the part's canonical frame."""
    return np.einsum("tji,tnj->tni", R, points - t[:, None])


def test_hands_touch_their_parts_while_grasping_and_are_far_on_approach(box_run):
    _, truth = box_run
    poses = _poses(truth)
    phase = truth["phase"]
    grasping = np.flatnonzero(phase == PHASES.index("articulate"))
    assert len(grasping) > 60
    for side, part in truth["holds"].items():
        model = truth["models"][side]
        V = _hand_vertices(truth, side).vertices
        mesh = truth["object"].meshes[part]
        main = np.argmax(model.weights, axis=1)
        tips = np.flatnonzero(np.isin(main, list(DISTAL.values())))
        local = _to_part(V, *poses[part])
        for f in grasping[::10]:
            d = signed_distance(local[f, tips], mesh)
            assert np.sum(np.abs(d) <= 0.003) >= 3, f"{side}: few fingertip vertices within 3 mm at frame {f}"
        # each digit reaches exactly the signed distance its grasp was solved to, frame after frame
        g = truth["grasps"][side]
        f = grasping[len(grasping) // 2]
        for k, name in enumerate(FINGERS):
            ids = np.flatnonzero(np.isin(main, [DISTAL[name] - 2, DISTAL[name] - 1, DISTAL[name]]))
            assert signed_distance(local[f, ids], mesh).min() == pytest.approx(g.distance[k], abs=1e-6)
        assert g.touching.all()
        assert np.abs(g.distance - g.target).max() < 3e-4
        # both contact modes: some digits a few mm inside, some a few mm short
        assert (g.distance < -0.0005).any() or (g.distance > 0.0005).any()
        # on approach the whole hand is far from both parts
        for p in ("base", "moving"):
            start = _to_part(V[:3], poses[p][0][:3], poses[p][1][:3]).reshape(-1, 3)
            assert signed_distance(start, truth["object"].meshes[p], reach=0.5).min() > 0.1


def test_both_contact_modes_appear_over_seeds(sims):
    from articap.sim.grasps import plan_grasp
    from articap.sim.interaction import hand_models

    obj = sims["laptop"].object
    models = hand_models()
    d = np.concatenate([plan_grasp(models[side], None, side, obj.meshes[part], part, np.random.default_rng(s),
                                   other=obj.meshes[other]).distance
                        for s in range(3) for side, part, other in (("left", "base", "moving"),
                                                                   ("right", "moving", "base"))])
    assert (d < -0.001).any() and (d > 0.001).any()  # penetrating and short digits
    assert np.abs(d).max() < 0.003


def test_moving_hand_follows_the_articulation(box_run):
    _, truth = box_run
    poses = _poses(truth)
    held = truth["phase"] == PHASES.index("articulate")
    arti = truth["object_npz"]["arti"][held]
    assert np.ptp(arti) > np.radians(30)
    for side, part in truth["holds"].items():
        wrist = _hand_vertices(truth, side).joints[:, :1]
        own = _to_part(wrist, *poses[part])[held, 0]
        assert np.abs(own - own[0]).max() < 1e-9  # rigidly attached to its part
        if part == "moving":
            in_base = _to_part(wrist, *poses["base"])[held, 0]
            assert np.linalg.norm(in_base - in_base[0], axis=1).max() > 0.03  # it swings with the part
    # the joints written for hands.npz are the model's
    for side in ("left", "right"):
        assert np.allclose(truth["hands_npz"][f"{side}_joints"], _hand_vertices(truth, side).joints)


def test_one_stream_holds_the_object_and_both_hands(box_run):
    stream, truth = box_run
    labels = list(stream.labels)
    assert len(set(labels)) == len(labels)
    obj_labels = list(truth["object"].marker_labels)
    assert labels[:len(obj_labels)] == obj_labels
    assert set(truth["layout"]) == set(labels[len(obj_labels):])
    assert sum(lab.startswith("R_") for lab in labels) == 23 and sum(lab.startswith("L_") for lab in labels) == 23
    assert stream.positions.shape == (T, len(labels), 3) and stream.rate == RATE
    vis = stream.visible
    assert 0.8 < vis.mean() < 0.97
    err = np.linalg.norm(stream.positions[vis] - truth["markers"][vis], axis=1)
    assert err.max() < 0.003  # 0.3 mm noise
    # hand markers sit on their layout vertices (2 mm offset, 0.5 mm jitter)
    for side in ("left", "right"):
        V = _hand_vertices(truth, side).vertices
        for lab, m in truth["layout"].items():
            if m["side"] == side:
                d = np.linalg.norm(truth["markers"][:, labels.index(lab)] - V[:, m["vertex"]], axis=1)
                assert d.max() < 0.005
    # object markers follow the object's pose
    poses = _poses(truth)
    X = truth["object"].marker_positions
    for part in ("base", "moving"):
        mask = truth["object"].part_mask(part)
        R, t = poses[part]
        want = np.einsum("tij,mj->tmi", R, X[mask]) + t[:, None]
        assert np.abs(truth["markers"][:, :len(obj_labels)][:, mask] - want).max() < 1e-9


def test_a_seed_repeats_the_capture(sims):
    a, ta = simulate_interaction(sims["laptop"], 60, 30.0, np.random.default_rng(3))
    b, tb = simulate_interaction(sims["laptop"], 60, 30.0, np.random.default_rng(3))
    c, _ = simulate_interaction(sims["laptop"], 60, 30.0, np.random.default_rng(4))
    assert np.array_equal(a.positions, b.positions, equal_nan=True) and a.labels == b.labels
    for k in ta["hands_npz"]:
        assert np.array_equal(ta["hands_npz"][k], tb["hands_npz"][k], equal_nan=True)
    assert not np.array_equal(a.positions, c.positions, equal_nan=True)


def test_bad_requests_say_so(sims):
    with pytest.raises(ArticapError, match="moving_hand"):
        simulate_interaction(sims["box"], 40, 30.0, np.random.default_rng(0), moving_hand="middle")
    with pytest.raises(ArticapError, match="phase_fractions"):
        simulate_interaction(sims["box"], 40, 30.0, np.random.default_rng(0), phase_fractions=(1, 1))


def test_arctic_replay_reproduces_its_poses():
    from articap.capture.formats.arctic import pose_arctic
    from articap.sim.hands import arctic_hand_poses
    from articap.solvers.hand_models import load_hand_model

    seq = shared_data("arctic", "sequences", "s1")
    obj_npy, mano_npy = seq / "box_use_01.object.npy", seq / "box_use_01.mano.npy"
    stream, truth = replay_arctic(obj_npy, mano_npy, shared_data("arctic", "objects", "box"),
                                  np.random.default_rng(0), frames=(200, 260))
    rows = np.load(obj_npy)[200:260].astype(np.float64)
    poses = _poses(truth)
    for part in ("base", "moving"):
        v = np.asarray(truth["object"].meshes[part].vertices)
        R, t = poses[part]
        mine = np.einsum("tij,vj->tvi", R, v) + t[:, None]
        assert np.abs(mine - pose_arctic(rows, v, part)).max() < 1e-9
    hands = arctic_hand_poses(mano_npy)
    for side in ("left", "right"):
        h = truth["hands_npz"]
        assert np.array_equal(h[f"{side}_rot"], hands[side]["pose"][200:260, :3])
        assert np.array_equal(h[f"{side}_pose"], hands[side]["pose"][200:260, 3:])
        model = load_hand_model("open", side, flat_hand_mean=False)
        want = forward(model, hands[side]["pose"][200:260], hands[side]["shape"], hands[side]["trans"][200:260])
        assert np.abs(h[f"{side}_joints"] - want.joints).max() < 1e-12
        assert h[f"{side}_fitting_err"].shape == (60,)
    assert stream.n_frames == 60 and stream.rate == 30.0
    assert len(stream.labels) == 10 + 46 and truth["name"] == "box_use_01"
    # a capture at 120 Hz passes through the 30 Hz poses
    _, fast = replay_arctic(obj_npy, mano_npy, shared_data("arctic", "objects", "box"),
                            np.random.default_rng(0), frames=(200, 260), rate=120.0)
    o = fast["object_npz"]
    assert fast["frames"] == 237
    assert np.abs(o["trans"][::4] - rows[:, 4:7] / 1000.0).max() < 1e-9
    assert np.abs(o["arti"][::4] - rows[:, 0]).max() < 1e-6


def test_arctic_replay_truth_folder_poses_as_arctic(tmp_path):
    from articap.capture.formats.arctic import pose_arctic
    from articap.pipelines.demo.truth import write_truth_sequence
    from articap.pipelines.files.sequence_folder import load_object_track, read_sequence

    seq_dir = shared_data("arctic", "sequences", "s1")
    obj_npy = seq_dir / "laptop_use_01.object.npy"
    _, truth = replay_arctic(obj_npy, seq_dir / "laptop_use_01.mano.npy", shared_data("arctic", "objects", "laptop"),
                             np.random.default_rng(1), frames=(0, 30))
    write_truth_sequence(tmp_path / "seq", truth, contact=False)
    track = load_object_track(read_sequence(tmp_path / "seq"))
    rows = np.load(obj_npy)[:30].astype(np.float64)
    for part in ("base", "moving"):
        v = np.asarray(truth["object"].meshes[part].vertices)
        assert np.abs(track.vertices(part) - pose_arctic(rows, v, part)).max() < 1e-6


def test_written_truth_reads_back_as_a_solved_sequence(tmp_path, small_box):
    from articap.capture.formats import read_markers
    from articap.pipelines.demo.truth import write_truth_sequence
    from articap.pipelines.files.project import read_subject
    from articap.pipelines.files.sequence_folder import load_hand_tracks, load_object_track, read_sequence

    stream, truth = small_box
    written = write_truth_sequence(tmp_path / "seq", truth, stream=stream, contact=False)
    assert "contact.npz" not in written
    seq = read_sequence(tmp_path / "seq")
    assert (seq.name, seq.rate, seq.first_frame, seq.frames) == (truth["name"], 30.0, 1, 24)
    track = load_object_track(seq)
    poses = _poses(truth)
    for part in ("base", "moving"):
        v = np.asarray(truth["object"].meshes[part].vertices)
        R, t = poses[part]
        assert np.abs(track.vertices(part) - (np.einsum("tij,vj->tvi", R, v) + t[:, None])).max() < 1e-6
    hands = load_hand_tracks(seq)
    assert set(hands) == {"left", "right"}
    for side, h in hands.items():
        assert np.abs(h.joints() - truth["hands_npz"][f"{side}_joints"]).max() < 1e-9
    assert set(read_subject(seq.subject_dir).markers) == set(truth["layout"])
    got = read_markers(written["capture"])
    assert got.labels == stream.labels and got.n_frames == 24



@pytest.mark.slow
def test_brute_force_contact_truth_sees_the_grasps(tmp_path, small_box):
    """contact.npz of the truth folder: each hand touches its own part while held, nothing on approach."""
    from articap.pipelines.demo.truth import write_truth_sequence
    from articap.pipelines.files.contact_file import read_contact

    _, truth = small_box
    written = write_truth_sequence(tmp_path / "seq", truth)
    c = read_contact(written["contact.npz"])
    held = truth["phase"] == PHASES.index("articulate")
    for side, part in truth["holds"].items():
        code = 1 if part == "base" else 2
        labels = c[f"{side}_part"]
        assert (labels[held] == code).sum(axis=1).min() >= 3
        assert not labels[0].any()
        d = c[f"{side}_distance"][held]
        assert np.abs(np.nanmin(d, axis=1) - truth["grasps"][side].distance.min()).max() < 1e-5


@pytest.mark.slow
def test_contact_sequence_agrees_with_the_brute_force_truth_on_a_simulated_interaction(sims):
    """The issue's accuracy bar on a simulated sequence: labels F1 >= 0.99, signed distances within 1e-5 m."""
    from articap.pipelines.demo.truth import truth_tracks
    from articap.sim.contact_truth import brute_force_contact
    from articap.solvers.contact import contact_sequence

    _, truth = simulate_interaction(sims["laptop"], 20, 30.0, np.random.default_rng(11))
    hands, parts = truth_tracks(truth)
    fast, slow = contact_sequence(hands, parts), brute_force_contact(hands, parts)
    for side in ("left", "right"):
        a, b = fast[f"{side}_part"] > 0, slow[f"{side}_part"] > 0
        tp = (a & b).sum()
        assert b.sum() > 0 and 2 * tp / (a.sum() + b.sum()) >= 0.99
        d_fast, d_slow = fast[f"{side}_distance"], slow[f"{side}_distance"]
        near = np.abs(d_slow) < 0.02
        assert np.abs(d_fast[near] - d_slow[near]).max() < 1e-5
