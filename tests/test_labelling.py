"""Labelling raw captures (articap.solvers.labelling, label_rigid): anonymous pieces, swaps and ghosts made from
simulated and real labelled captures (articap.sim.raw_captures) get their true labels back."""
from __future__ import annotations

import numpy as np
import pytest

from articap.sim.raw_captures import make_raw, score_labels
from articap.solvers.label_rigid import best_unique, find_rigid, kabsch, layout_symmetries
from articap.solvers.labelling import Hinge, RigidPart, label_points


def _parts(obj, axis=None):
    parts = [RigidPart(f"{obj.name}:{p}", tuple(obj.labels_of(p)), obj.marker_positions[obj.part_mask(p)])
             for p in ("base", "moving") if obj.part_mask(p).any()]
    hinges = [Hinge(parts[0].name, parts[1].name, *axis)] if axis is not None else []
    return parts, hinges


def _truth_columns(lab, truth):
    names = list(truth["labels"])
    return truth["column"][:, [names.index(s) for s in lab.labels]]


def test_kabsch_agrees_with_fit_rigid(rng):
    from conftest import rigid_scene

    from articap.geometry.kabsch import fit_rigid

    src, tgt, R, t = rigid_scene(rng, T=5, M=5, noise=0.0005)
    for f in range(5):
        Rk, tk = kabsch(src, tgt[f])
        Rf, tf = fit_rigid(src, tgt[f:f + 1])
        np.testing.assert_allclose(Rk, Rf[0], atol=1e-9)
        np.testing.assert_allclose(tk, tf[0], atol=1e-9)   # metres


def test_part_found_among_other_points_by_its_geometry(rng):
    from scipy.spatial.transform import Rotation

    rest = rng.uniform(-0.06, 0.06, size=(6, 3))
    R = Rotation.random(random_state=3).as_matrix()
    pts = rest @ R.T + [0.3, -0.2, 0.9] + rng.normal(scale=0.0003, size=(6, 3))
    clutter = rng.uniform(-0.3, 0.3, size=(40, 3)) + [0.3, -0.2, 0.9]
    cloud = np.concatenate([clutter[:20], pts[[3, 1, 5, 0, 4]], clutter[20:]])   # marker 2 unseen
    hit = best_unique(find_rigid(rest, cloud, tol=0.004, fit_gate=0.003, min_found=4), margin=0.0015)
    assert hit is not None
    assert hit.points.tolist() == [23, 21, -1, 20, 24, 22]
    np.testing.assert_allclose(hit.R, R, atol=0.02)


def test_symmetric_layouts_are_named_with_the_markers_they_exchange():
    square = np.array([[0.05, 0.05, 0], [-0.05, 0.05, 0], [-0.05, -0.05, 0], [0.05, -0.05, 0]])
    sym = layout_symmetries(square, ["a", "b", "c", "d"])
    assert sym and any(("a", "c") in s["swaps"] for s in sym)
    skew = square + np.array([[0.0, 0, 0], [0.012, 0, 0.01], [0, -0.02, 0], [0, 0, 0.03]])
    assert layout_symmetries(skew, ["a", "b", "c", "d"]) == []
    # a symmetric part is left alone, never guessed
    assert best_unique(find_rigid(square, square + 0.5, tol=0.004, fit_gate=0.003, min_found=4), margin=0.0015) is None


def _object_capture(name, seed, frames=360):
    from articap.sim.captures import simulate_sequence
    from articap.sim.objects import procedural_objects

    sim = procedural_objects()[name]
    rng = np.random.default_rng(seed)
    stream, truth = simulate_sequence(sim, frames, 120.0, rng, noise=0.0003, gap_fraction=0.08)
    return sim, stream, rng


@pytest.mark.parametrize("name,seed,recall", [("laptop", 1, 0.995), ("box", 3, 0.995),
                                              # closed, its congruent halves overlap within 8 mm: some samples
                                              # of the two nearest markers are left out as ambiguous
                                              ("scissors", 2, 0.99)])
def test_articulated_object_labelled_from_pieces_swaps_and_ghosts(name, seed, recall):
    sim, stream, rng = _object_capture(name, seed)
    raw, truth = make_raw(stream, rng, swaps=6, ghosts_per_s=6.0, ghost_distance=(0.005, 0.03))
    assert raw.n_markers > stream.n_markers and truth["ghosts"].sum() > 100
    parts, hinges = _parts(sim.object, (sim.axis_point, sim.axis_direction, tuple(sim.range)))
    lab = label_points(raw.positions, parts, hinges)
    score = score_labels(lab.column, _truth_columns(lab, truth))
    assert score["recall"] >= recall, score
    assert score["wrong_rate"] <= 0.0005, score


def test_existing_labels_kept_and_a_contradicting_one_swapped_back():
    sim, stream, rng = _object_capture("box", 4, frames=240)
    parts, hinges = _parts(sim.object, (sim.axis_point, sim.axis_direction))
    pos = np.where(stream.visible[..., None], stream.positions, np.nan)
    prior = np.tile(np.arange(stream.n_markers), (stream.n_frames, 1))
    a, b = stream.labels.index("box_b1"), stream.labels.index("box_b3")
    prior[100:150, [a, b]] = prior[100:150, [b, a]]    # the input's labels swapped for 50 frames
    prior[~stream.visible] = -1
    lab = label_points(pos, parts, hinges, prior=prior)
    truth = np.where(stream.visible, np.arange(stream.n_markers), -1)
    score = score_labels(lab.column, truth)
    assert score["wrong"] == 0 and score["recall"] >= 0.999, score


def test_ghost_and_another_copy_of_the_object_are_never_taken(rng):
    """A second box (another take's, labelled as another subject's) beside ours, and ghosts: none of its
    points is taken for ours."""
    from articap.capture.stream import MarkerStream
    from articap.pipelines.files.project import declared_calibration
    from articap.pipelines.operations.label import label_capture

    sim, stream, rng = _object_capture("box", 5, frames=200)
    raw, truth = make_raw(stream, rng)
    other = stream.positions + np.array([0.25, 0.0, 0.0])
    joined = MarkerStream(np.concatenate([raw.positions, other], axis=1),
                          labels=raw.labels + tuple(f"S2:{s}x" for s in stream.labels), rate=120.0)
    out, report = label_capture(joined, sim.object, declared_calibration(sim.axis_point, sim.axis_direction), None)
    ours = out.select(sim.object.marker_labels)
    d = np.linalg.norm(ours.positions - stream.positions, axis=-1)
    assert np.nanmax(d) < 1e-9   # every labelled sample is the true marker's, metres
    assert np.isfinite(d).sum() >= 0.995 * stream.visible.sum()
    assert report["totals"]["labelled"] == int(np.isfinite(d).sum())


def test_a_hands_thumb_tip_markers_taken_for_each_other_are_exchanged_by_the_rig():
    """The rig fitted to a thumb tip's marker on its twin's point explains it as well as the truth (its twin then
    left out): the exchange's fit gathers both, and wins. (With the layout's mean shape instead of the subject's,
    the exchange and the labels as they were gather as many: that pair is left out, never guessed.)"""
    from articap.sim.interaction import hand_models, simulate_interaction
    from articap.sim.objects import procedural_objects
    from articap.solvers.hand_fit import hand_rig
    from articap.solvers.label_assign import Frame, LabelConfig
    from articap.solvers.label_hands import HandTracker, hand_entity
    from articap.solvers.marker_solve import FitConfig
    from articap.solvers.tracking import init_frames

    rng = np.random.default_rng(3)
    models = hand_models()
    shapes = {k: rng.normal(scale=0.5, size=10) for k in models}
    stream, tr = simulate_interaction(procedural_objects()["box"], 12, 120.0, rng, shapes=shapes, noise=0.0003,
                                      gap_fraction=0.0, hand_gap_fraction=0.0, name="t")
    hand = hand_entity(hand_rig(models["left"], tr["layout"], "left", shape=shapes["left"]), "hand:left")  # stage I
    x = stream.positions[10, stream.index(list(hand.labels))]
    tracker = HandTracker(hand, np.arange(len(hand.labels)), LabelConfig(), 12)
    frame = Frame(x, np.ones(len(x), bool))
    frame.pred = np.full((len(x), 3), np.nan)
    a, b = hand.labels.index("L_THM3"), hand.labels.index("L_THM3R")
    assert [a, b] in tracker.pairs.tolist()
    obs = x.copy()
    obs[a], obs[b] = x[b], np.nan          # THM3 on THM3R's point, THM3R left out
    tracker.rig_fit = init_frames(None, obs[None], FitConfig(), kin=tracker._kinematics())
    got, rms, pred, changed = tracker._unswap(frame, np.full(len(x), -1), obs)
    assert changed and got == len(x)
    assert np.linalg.norm(pred[a] - x[a]) < 0.003 and np.linalg.norm(pred[b] - x[b]) < 0.003   # metres
    mean = HandTracker(hand_entity(hand_rig(models["left"], tr["layout"], "left"), "hand:left"),
                       np.arange(len(hand.labels)), LabelConfig(), 12)
    mean.rig_fit = init_frames(None, obs[None], FitConfig(), kin=mean._kinematics())
    pred = mean._unswap(frame, np.full(len(x), -1), obs)[2]
    for m in (a, b):
        assert not np.isfinite(pred[m, 0]) or np.linalg.norm(pred[m] - x[m]) < 0.003


def test_second_principal_spread_in_closed_form_agrees_with_lapack(rng):
    from articap.solvers.label_rigid import spread

    for i in range(300):
        n = int(rng.integers(3, 8))
        pts = rng.normal(scale=0.03, size=(n, 3))
        if i % 2:   # nearly collinear, the spread near the labellers' 1-2 mm thresholds
            pts = np.outer(rng.normal(size=n), rng.normal(size=3)) * 0.03 + rng.normal(scale=0.002, size=(n, 3))
        c = pts - pts.mean(0)
        ref = np.sqrt(max(np.linalg.eigvalsh(c.T @ c / n)[1], 0.0))
        assert abs(spread(pts) - ref) < 1e-9   # metres


def test_a_body_rig_is_found_by_its_head_markers_a_hand_by_its_wrist_and_back():
    """The core that finds a lost rig by geometry: a hand's markers skinned to its root alone; a body's (its pelvis
    markers blend with the spine and hips) the head's four, the joint with the most markers skinned to it alone."""
    from articap.sim.bodies import body_model
    from articap.sim.interaction import hand_models, simulate_interaction
    from articap.sim.objects import procedural_objects
    from articap.solvers.body_fit import body_rig
    from articap.solvers.hand_fit import hand_rig
    from articap.solvers.label_hands import BODY_SETTINGS, hand_entity, rig_entity

    model, layout = body_model()
    body = rig_entity(body_rig(model, layout).rig, "body", BODY_SETTINGS)
    assert set(np.array(body.labels)[body.core]) == {"LFHD", "RFHD", "LBHD", "RBHD"}
    _, tr = simulate_interaction(procedural_objects()["box"], 12, 120.0, np.random.default_rng(0), name="t")
    rig = hand_rig(hand_models()["left"], tr["layout"], "left")
    hand = hand_entity(rig, "hand:left")
    assert hand.core.sum() >= 3 and np.array_equal(hand.core, rig.kinematics().W[:, 0] > 0.99)


@pytest.mark.parametrize("seed,hands_recall", [(0, 0.97), (3, 0.98)])
def test_body_markers_beside_the_hands_and_the_object_are_never_taken_for_theirs(seed, hands_recall):
    """`synth --body --raw` as a 2 s take: the open body reaching (Plug-in Gait: wrist bars 5-15 mm from a hand's
    wrist markers, a finger marker 13-18 mm from the index's, a forearm passing through the box's markers) left
    unlabelled among the anonymous points. Its runs are not taken when the hand's or box's marker is hidden
    (before trajectory identity: seed 3 gave 61 hand samples to the wrist bar)."""
    from articap.pipelines.demo.dataset import SimBody
    from articap.sim.interaction import hand_models, simulate_interaction
    from articap.sim.objects import procedural_objects
    from articap.solvers.hand_fit import hand_rig
    from articap.solvers.label_hands import hand_entity

    sim = procedural_objects()["box"]
    body = SimBody(seed, "s01", 0.0003, 120.0)
    models = hand_models()
    shapes = body.hand_shapes(models)
    rng = np.random.default_rng(seed)
    stream, tr = simulate_interaction(sim, 240, 120.0, rng, shapes=shapes, noise=0.0003, gap_fraction=0.05, name="t")
    stream, _ = body.add_to_interaction(stream, "t", tr)
    raw, truth = make_raw(stream, rng)
    parts, hinges = _parts(sim.object, (sim.axis_point, sim.axis_direction, tuple(sim.range)))
    hands = [hand_entity(hand_rig(models[s], tr["layout"], s, shape=shapes[s]), f"hand:{s}") for s in ("left", "right")]
    lab = label_points(raw.positions, parts, hinges, hands)
    truth_col = _truth_columns(lab, truth)
    n_obj = sum(len(p.labels) for p in parts)
    obj = score_labels(lab.column[:, :n_obj], truth_col[:, :n_obj])
    hand = score_labels(lab.column[:, n_obj:], truth_col[:, n_obj:])
    assert obj["recall"] >= 0.995 and obj["wrong"] == 0, obj
    # measured 97.4 % and 98.8 %, none wrong; what is missed is fingers the carried predictions lose
    assert hand["recall"] >= hands_recall and hand["wrong_rate"] <= 0.0005, hand


@pytest.mark.parametrize("seed", [0, 2])
def test_a_fingertip_under_a_bent_last_joint_is_looked_for_wider(seed):
    """The stage-I rig fitted to a hand's labelled markers leaves a fingertip's last joint near the mean pose: its
    tip predicted 8-34 mm off in synth's grasps, beyond the rig gate (12 mm). A marker that hangs from a joint the
    segment above pins is looked for within free_gate (20 mm): 3 s box takes, recall 98.6-98.9 % -> 99.9 %, none
    wrong (seeds 0-5: 98.4-99.7 % -> 99.6-100 %)."""
    from articap.sim.interaction import hand_models, simulate_interaction
    from articap.sim.objects import procedural_objects
    from articap.solvers.hand_fit import hand_rig
    from articap.solvers.label_hands import RigSettings, rig_entity

    models = hand_models()
    sim = procedural_objects()["box"]
    scores = {}
    for gate in (0.0, RigSettings().free_gate):
        rng = np.random.default_rng(seed)
        shapes = {k: rng.normal(scale=0.5, size=10) for k in models}
        stream, tr = simulate_interaction(sim, 360, 120.0, rng, shapes=shapes, noise=0.0003, gap_fraction=0.05,
                                          name="t")
        raw, truth = make_raw(stream, rng)
        parts, _ = _parts(sim.object)
        hands = [rig_entity(hand_rig(models[s], tr["layout"], s, shape=shapes[s]), f"hand:{s}",
                            RigSettings(free_gate=gate)) for s in ("left", "right")]
        lab = label_points(raw.positions, parts, [], hands)
        n_obj = sum(len(p.labels) for p in parts)
        scores[gate] = score_labels(lab.column[:, n_obj:], _truth_columns(lab, truth)[:, n_obj:])
    narrow, wide = scores[0.0], scores[RigSettings().free_gate]
    assert narrow["recall"] < 0.992 and wide["recall"] >= 0.998, (narrow, wide)
    assert wide["wrong"] == 0 and narrow["wrong"] == 0


def test_a_marker_coming_back_takes_its_label_from_a_foreign_point_holding_it(monkeypatch):
    """`synth --body --raw` as an 8 s box take (seed 2): Plug-in Gait's LFIN, on the back of the hand 16 mm from
    the left index's base marker, is taken for L_IDX1 while that is hidden (frames 99-115). When L_IDX1 comes back
    (a run beginning beside the label's point) the rig fitted to the hand's other markers predicts it and the
    returning point takes its label back: L_IDX1's wrong samples 467 -> 17 (the frames before it came back); the
    hands' wrong labels 1.14 % -> 0.18 %, recall 96.5 % -> 99.7 %."""
    import articap.solvers.label_hands as lh
    from articap.pipelines.demo.dataset import SimBody
    from articap.sim.interaction import hand_models, simulate_interaction
    from articap.sim.objects import procedural_objects
    from articap.solvers.hand_fit import hand_rig
    from articap.solvers.label_hands import hand_entity

    sim = procedural_objects()["box"]
    body = SimBody(2, "s01", 0.0003, 120.0)
    models = hand_models()
    shapes = body.hand_shapes(models)
    rng = np.random.default_rng(2)
    stream, tr = simulate_interaction(sim, 960, 120.0, rng, shapes=shapes, noise=0.0003, gap_fraction=0.05, name="t")
    stream, _ = body.add_to_interaction(stream, "t", tr)
    raw, truth = make_raw(stream, rng)
    parts, _ = _parts(sim.object)
    hands = [hand_entity(hand_rig(models[s], tr["layout"], s, shape=shapes[s]), f"hand:{s}") for s in ("left", "right")]
    n_obj = sum(len(p.labels) for p in parts)
    out = {}
    for near in (0.0, lh.CHALLENGE_NEAR):
        monkeypatch.setattr(lh, "CHALLENGE_NEAR", near)
        lab = label_points(raw.positions, parts, [], hands)
        col = _truth_columns(lab, truth)
        k = list(lab.labels).index("L_IDX1")
        out[near] = (int(((lab.column[:, k] >= 0) & (lab.column[:, k] != col[:, k])).sum()),
                     score_labels(lab.column[:, n_obj:], col[:, n_obj:]))
    (idx_off, off), (idx_on, on) = out[0.0], out[lh.CHALLENGE_NEAR]
    assert idx_off > 400 and idx_on <= 20, (idx_off, idx_on)
    assert on["wrong_rate"] <= 0.003 and on["recall"] >= 0.995 and on["wrong"] < off["wrong"] / 4, (off, on)


def test_a_foreign_trajectory_lost_for_a_few_frames_stays_foreign_in_a_new_slot():
    """Trajectory identity across a gap: a foreign marker's run (a body's finger marker beside our hidden one) lost
    for 7 frames and back in another slot, near where it was heading, is still not ours (in bench_label's body take,
    seed 2, that took the hands' wrong labels 0.18 -> 0.05 %); the run of one of our markers is linked across a
    tracker's cut only, so a neighbour of ours coming back after a gap is not locked out by it; beyond LINK_FRAMES
    nothing is linked."""
    from articap.solvers.label_identity import LINK_FRAMES, TrajectoryIdentity

    T, P = 30, 5
    v = np.array([0.001, 0.0, 0.0])                      # metres a frame
    points = np.full((T, P, 3), np.nan)
    t = np.arange(T)[:, None]
    points[:10, 0] = [0.0, 0.0, 0.0] + t[:10] * v        # ours (marker 0), hidden from frame 10
    points[:13, 1] = [0.0, 0.015, 0.0] + t[:13] * v      # a foreign marker 15 mm beside it: gone at 13 ...
    points[20:, 2] = [0.0, 0.015, 0.0] + t[20:] * v + 0.002   # ... back at 20 in slot 2, 2 mm off its line
    points[:12, 3] = [0.0, 0.0, 0.030] + t[:12] * v      # ours (marker 1), gone at 12 ...
    points[19:, 4] = [0.0, 0.0, 0.030] + t[19:] * v + 0.002   # ... back at 19 in slot 4
    present = np.isfinite(points[..., 0])
    begun = present & ~np.vstack([np.zeros((1, P), bool), present[:-1]])
    column = np.full((T, 2), -1)
    ident = TrajectoryIdentity(present, begun, column, points)
    said = {}
    for f in range(T):
        ident.begin(f)
        if f in (19, 20):
            said[f] = ident.foreign(np.array([0, 0]), np.array([2, 4]))
        column[f, 0] = 0 if f < 10 else -1
        column[f, 1] = 3 if f < 12 else -1
        ident.end(f)
    assert said[20][0]            # slot 2 goes on from slot 1's run, which held a point while marker 0 was on slot 0
    assert not said[19][1]        # slot 4 goes on from marker 1's run: not linked across the gap, not foreign
    # the same gap longer than LINK_FRAMES: nothing linked
    late = np.full_like(points, np.nan)
    late[:, :2] = points[:, :2]
    back = 13 + LINK_FRAMES + 1
    late[back:, 2] = [0.0, 0.015, 0.0] + t[back:] * v     # on its line, but too late
    present = np.isfinite(late[..., 0])
    begun = present & ~np.vstack([np.zeros((1, P), bool), present[:-1]])
    column = np.full((T, 2), -1)
    ident = TrajectoryIdentity(present, begun, column, late)
    for f in range(T):
        ident.begin(f)
        if f == back:
            assert not ident.foreign(np.array([0]), np.array([2]))[0]
        column[f, 0] = 0 if f < 10 else -1
        ident.end(f)


def test_merging_the_two_passes_adds_only_backward_stretches_that_run_into_agreement():
    """merge_passes: for the markers it merges, two passes putting a marker on two points leave it out (DISAGREE); a
    stretch only the backward pass labels is added where it runs on into a frame both label alike and its points are
    nobody else's; the other markers keep the forward pass's labels."""
    from articap.solvers.label_assign import DISAGREE, LABELLED, NONE_NEAR
    from articap.solvers.labelling import Labelling, merge_passes

    fwd = np.array([[-1, -1, 3, 7],    # a: found by the forward pass at frame 2, held by the backward one before
                    [-1, 1, 4, -1],    # b: frame 0 backward only, on the point c holds (refused)
                    [0, 1, -1, -1],    # c: agreed at 0, the passes disagree at 1, backward alone at 3 (an island)
                    [0, -1, -1, -1]])  # d: not merged, the forward pass's
    back = np.array([[5, 3, 3, 8],
                     [5, 1, 5, 9],
                     [0, 1, -1, -1],
                     [0, -1, 6, -1]])
    why = np.where(fwd >= 0, LABELLED, NONE_NEAR).astype(np.int8)
    R, t = np.tile(np.eye(3), (4, 1, 1)), np.array([[0.0, 0, 0], [np.nan] * 3, [0.0, 0, 0], [0.0, 0, 0]])
    a = Labelling(("a", "b", "c", "d"), fwd, why, {"p": (R, t)})
    b = Labelling(a.labels, back[::-1], why[::-1], {"p": (R, np.arange(12.0).reshape(4, 3))})
    m = merge_passes(a, b, np.array([True, True, True, False]))
    assert m.column.T.tolist() == [[5, 5, 0, 0], [-1, 1, 1, -1], [3, -1, -1, -1], [7, -1, -1, -1]]
    assert m.why[0, 1] == DISAGREE and m.why[1, 2] == DISAGREE and m.why[3, 2] == DISAGREE
    assert (m.why[m.column >= 0] == LABELLED).all() and m.why[1, 3] == NONE_NEAR
    # the forward pass's pose kept, the backward one's (frames reversed) where it has none
    assert m.poses["p"][1][1].tolist() == [6.0, 7.0, 8.0]
