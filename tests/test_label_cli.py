"""`articap label` on files, the pipeline's label stage on a raw simulated take, and a real Vicon capture made raw."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_data

from articap.pipelines.cli import main
from articap.sim.raw_captures import make_raw, score_labels


def _hands_take(root, frames=180, seed=1):
    from articap.capture.formats import write_markers
    from articap.pipelines.files.project import new_subject, save_object, write_subject
    from articap.sim.interaction import hand_models, simulate_interaction
    from articap.sim.objects import procedural_objects

    sim = procedural_objects()["box"]
    rng = np.random.default_rng(seed)
    shapes = {k: rng.normal(scale=0.5, size=10) for k in hand_models()}
    stream, truth = simulate_interaction(sim, frames, 120.0, rng, shapes=shapes, noise=0.0003, gap_fraction=0.05,
                                         name="take")
    save_object(truth["object"], root / "box")
    write_subject(new_subject(root / "s01", truth["layout"]))
    raw, raw_truth = make_raw(stream, rng)
    write_markers(raw, root / "raw.c3d")
    return stream, raw_truth


def test_label_cli_writes_a_capture_whose_samples_are_the_true_markers(tmp_path, capsys):
    from articap.capture.formats import read_markers

    stream, _ = _hands_take(tmp_path)
    out = tmp_path / "labelled.c3d"
    assert main(["label", str(tmp_path / "raw.c3d"), "--object", str(tmp_path / "box"), "--subject",
                 str(tmp_path / "s01"), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "box:base: found in" in said and "labels.json" in said
    got = read_markers(out)
    ours = [s for s in stream.labels if s in got.labels]
    assert len(ours) == stream.n_markers
    a = got.select(ours).positions
    b = np.where(stream.visible[..., None], stream.positions, np.nan)
    d = np.linalg.norm(a - b, axis=-1)
    labelled = np.isfinite(a[..., 0])
    wrong = labelled & ~(d < 1e-5)           # C3D float32 mm: a right sample is within 0.01 mm
    obj = slice(0, 10)
    assert wrong[:, obj].sum() == 0 and labelled[:, obj].sum() >= 0.995 * stream.visible[:, obj].sum()
    # the hands (both, stage I absent: the layout's mean shape): measured, not yet at the objects' rates
    assert labelled.sum() >= 0.95 * stream.visible.sum()
    assert wrong.sum() <= 0.01 * labelled.sum()


def test_label_refuses_writing_over_its_input(tmp_path):
    _hands_take(tmp_path, frames=30)
    assert main(["label", str(tmp_path / "raw.c3d"), "--object", str(tmp_path / "box"),
                 "--out", str(tmp_path / "raw.c3d")]) == 2


def test_label_body_without_a_body_in_subject_json_is_one_line(tmp_path, capsys):
    _hands_take(tmp_path, frames=30)
    assert main(["label", str(tmp_path / "raw.c3d"), "--object", str(tmp_path / "box"), "--subject",
                 str(tmp_path / "s01"), "--body", "--out", str(tmp_path / "out.c3d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--body" in err[0] and "no body markers" in err[0], err
    assert not (tmp_path / "out.c3d").exists()


def test_real_vicon_box_made_raw_gets_its_labels_back(tmp_path):
    """Vicon.c3d's box (8 markers, rigid) beside Daphnee's 43 body markers: every label removed, trajectories cut
    into anonymous pieces with swaps and ghosts; the box's labels come back, none taken from her markers."""
    import warnings

    from articap.capture.formats import read_markers
    from articap.pipelines.operations.label import label_capture
    from articap.pipelines.operations.new_object import run_new_object

    path = shared_data("c3d", "Vicon.c3d")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stream = read_markers(path)
        box = [s for s in stream.labels if s.startswith("boite:")]
        made = run_new_object(tmp_path / "boite", path, base=box)
    obj = made["object"]
    rng = np.random.default_rng(7)
    raw, truth = make_raw(stream, rng, swaps=6, ghosts_per_s=4.0)
    assert not any(s.startswith(("boite:", "Daphnee:")) for s in raw.labels)
    labelled, report = label_capture(raw, obj, None, None)
    names = list(truth["labels"])
    # our labels are the new object's (object.json names them as given: the capture's)
    tc = truth["column"][:, [names.index(s) for s in obj.marker_labels]]
    cand = [raw.labels.index(s) for s in raw.labels]
    assert cand == list(range(raw.n_markers))
    from articap.capture.layout import match_labels

    got = labelled.select(list(match_labels(obj.marker_labels, labelled.labels)))
    raw_pos = np.where(raw.visible[..., None], raw.positions, np.nan)
    col = np.full(tc.shape, -1)
    for k in range(len(obj.marker_labels)):
        for t in np.flatnonzero(np.isfinite(got.positions[:, k, 0])):
            hit = np.flatnonzero(np.all(raw_pos[t] == got.positions[t, k], axis=1))
            col[t, k] = hit[0]
    score = score_labels(col, tc)
    assert score["recall"] >= 0.995, score
    assert score["wrong_rate"] <= 0.0005, score


def test_real_vicon_body_made_raw_is_labelled_where_its_rig_pins_it():
    """Daphnee of Vicon.c3d made raw, labelled by her body rig (stage I fitted on the labelled capture). The arm is
    found first (the core); the thorax, which nothing the arm pins brings back, by its rest geometry near where the
    rig's fit puts it; the pelvis, whose spacing her seated hips' blend narrows by 3.6 cm, by loose matches of its
    geometry each fitted with the rig; the rig's pass predicts every marker, so neighbours compete for their points,
    from a fit that explains the labelled markers (a warm start left far off once the thorax was found put the
    shoulder blade's SCAPl on SCAP_AA's point), and a marker the fit leaves beyond 25 mm is disowned only when its
    residual jumped since the last pass (the upper arm's soft-tissue markers drift 2-3 cm off in fast turns). One
    pass forward: recall 97.2-98.3 % with none wrong over four draws (47 % and 3.5-4.3 % wrong before); what it
    leaves out is mostly what is lost before it is found, never guessed. Both ways in time (`articap label --body`,
    the next test): 99.71-99.95 %, none wrong."""
    import warnings

    from conftest import vicon_body

    from articap.capture.formats import read_markers
    from articap.pipelines.operations.body import body_labelled
    from articap.solvers.body_landmarks import open_layout
    from articap.solvers.label_hands import BODY_SETTINGS, rig_entity
    from articap.solvers.labelling import label_points

    path = shared_data("c3d", "Vicon.c3d")
    _, brig, _, _ = vicon_body(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stream = body_labelled(read_markers(path), open_layout("daphnee-vicon"))
    raw, truth = make_raw(stream, np.random.default_rng(7), swaps=6, ghosts_per_s=4.0)
    lab = label_points(raw.positions, [], [], [rig_entity(brig.rig, "body", BODY_SETTINGS)])
    names = list(truth["labels"])
    score = score_labels(lab.column, truth["column"][:, [names.index(s) for s in lab.labels]])
    assert score["recall"] >= 0.95 and score["wrong_rate"] <= 0.0005, score


def _cluster_object(stream, labels):
    """A rigid object of a near-rigid cluster that moves throughout the take (new-object wants a still frame): each
    frame that sees every marker Kabsch-aligned to the first and the median taken, the rest geometry over the take."""
    import trimesh

    from articap.solvers.label_rigid import kabsch
    from articap.solvers.objects import ArticulatedObject

    x = np.where(stream.visible[..., None], stream.positions, np.nan)[:, stream.index(list(labels))]
    full = np.flatnonzero(np.isfinite(x[..., 0]).all(1))
    ref = x[full[0]] - x[full[0]].mean(0)
    aligned = []
    for f in full:
        R, t = kabsch(x[f], ref)
        aligned.append(x[f] @ R.T + t)
    return ArticulatedObject(name="cluster", meshes={"base": trimesh.Trimesh()}, marker_labels=tuple(labels),
                             marker_parts=("base",) * len(labels), marker_positions=np.median(aligned, 0),
                             mesh_files={})


@pytest.mark.parametrize("name,labels", [
    # NDI Optotrak, 30 Hz, 29 frames: two of its 8-marker rigid bodies (inter-distances within 2 mm over the take),
    # each labelled among the other 46 markers
    ("Optotrak.c3d", [f"Marker_{i}" for i in range(5, 13)]),
    ("Optotrak.c3d", [f"Marker_{i}" for i in range(25, 33)]),
    # Qualisys, 200 Hz, 340 frames, a gait subject's skin markers: the head's four are the most rigid set (within
    # 5 mm; no three markers stay within 2 mm), labelled among the other 51
    ("Qualisys.c3d", ["L_HDF", "L_HDB", "R_HDB", "R_HDF"]),
])
def test_real_rigid_clusters_of_other_systems_made_raw_get_their_labels_back(name, labels):
    """Another system's labelled C3D made raw (every label removed, pieces, swaps, ghosts): a near-rigid cluster of
    its markers, made an object, gets its labels back among the others as distractors. (BTS.c3d, 22 skin markers
    with 52 % gaps, has no three markers within 8 mm of rigid: nothing there to label by geometry.)"""
    import warnings

    from articap.capture.formats import read_markers
    from articap.capture.layout import match_labels
    from articap.pipelines.operations.label import label_capture

    path = shared_data("c3d", name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stream = read_markers(path)
    obj = _cluster_object(stream, labels)
    raw, truth = make_raw(stream, np.random.default_rng(7), swaps=6, ghosts_per_s=4.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # a hand-made object with no meshes
        labelled, _ = label_capture(raw, obj, None, None)
    names = list(truth["labels"])
    tc = truth["column"][:, [names.index(s) for s in labels]]
    got = labelled.select(list(match_labels(labels, labelled.labels)))
    raw_pos = np.where(raw.visible[..., None], raw.positions, np.nan)
    col = np.full(tc.shape, -1)
    for k in range(len(labels)):
        for t in np.flatnonzero(np.isfinite(got.positions[:, k, 0])):
            col[t, k] = np.flatnonzero(np.all(raw_pos[t] == got.positions[t, k], axis=1))[0]
    score = score_labels(col, tc)
    assert score["recall"] >= 0.995, score
    assert score["wrong_rate"] <= 0.0005, score


@pytest.fixture(scope="module")
def raw_dataset(tmp_path_factory):
    """A box dataset as `articap synth --raw` writes it (a 1 s take), box calibrated and stage I fitted."""
    from articap.pipelines.demo.dataset import write_dataset
    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.prepare import prepare_object, prepare_subject

    folder = tmp_path_factory.mktemp("raw") / "ds"
    write_dataset(folder, seed=3, seconds=1.0, calib_seconds=4.0, rom_seconds=3.0, objects=("box",), raw=True,
                  truth_contact=False)
    ds = load_dataset(folder)
    prepare_object(ds, "box")
    prepare_subject(ds, "s01")
    return folder


def test_pipeline_labels_a_raw_take_and_solves_the_object_within_noise(raw_dataset):
    import json

    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.sequence import run_sequence
    from articap.sim.raw_captures import load_raw_truth

    row = run_sequence(load_dataset(raw_dataset), "s01/box_use_01")
    assert row["status"] == "done", row
    assert row["stages"]["label"] == "ran"
    out = raw_dataset / "out" / "s01" / "box_use_01"
    report = json.loads((out / "labels.json").read_text())
    assert report["parts"]["box:base"] == report["frames"]
    assert "label: labelled" in (out / "log.txt").read_text()
    assert "<h2>Labelling</h2>" in (out / "report.html").read_text()
    truth = load_raw_truth(raw_dataset / "truth" / "s01" / "box_use_01" / "raw_labels.npz")
    assert truth["column"].shape[0] == report["frames"]
    with np.load(out / "object.npz") as z, np.load(raw_dataset / "truth" / "s01" / "box_use_01" / "object.npz") as t:
        ok = z["valid"]
        assert ok.mean() > 0.99
        d = np.linalg.norm(z["trans"][ok] - t["trans"][ok], axis=1)
        assert np.median(d) < 0.0005          # metres: within the 0.3 mm marker noise's effect on the pose
        assert np.degrees(np.abs(z["arti"][ok] - t["arti"][ok])).max() < 1.0


def _raw_laptop_frames():
    """A raw laptop take (anonymous pieces, ghosts near it) as a streaming driver sends it: (sim, the labelled stream,
    the raw stream, rng, [(stamp ns, the frame's seen points (n, 3) metres)])."""
    from articap.sim.captures import simulate_sequence
    from articap.sim.objects import procedural_objects

    sim = procedural_objects()["laptop"]
    rng = np.random.default_rng(6)
    stream, _ = simulate_sequence(sim, 240, 120.0, rng, noise=0.0003, gap_fraction=0.08)
    raw, _ = make_raw(stream, rng, ghosts_per_s=6.0, ghost_distance=(0.005, 0.03))
    frames = [(10**9 + round(f * 1e9 / 120.0), raw.positions[f][np.isfinite(raw.positions[f, :, 0])])
              for f in range(raw.n_frames)]
    return sim, stream, raw, rng, frames


def test_a_raw_take_gives_the_labelled_takes_results(raw_dataset, tmp_path):
    """The issue's "within the per-frame noise of the labelled capture's": the same take (the same seed, so the same
    markers) written raw and labelled, each through the whole pipeline, scored against the truth: within 5 % (+ a
    little) of each other (measured, raw vs labelled: MPJPE 2.15 vs 2.21 mm, MRRPE 1.047 vs 1.047 and 1.065 vs 1.064
    mm, CDev 4.57 vs 4.67 mm, AAE 0.0530 vs 0.0527 deg; the few samples labelling leaves out move the fits that
    much)."""
    from articap.pipelines.demo.dataset import write_dataset
    from articap.pipelines.operations.evaluate import evaluate
    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.prepare import prepare_object, prepare_subject
    from articap.pipelines.runner.sequence import run_sequence

    twin = tmp_path / "labelled"
    write_dataset(twin, seed=3, seconds=1.0, calib_seconds=4.0, rom_seconds=3.0, objects=("box",), raw=False,
                  truth_contact=False)
    ds = load_dataset(twin)
    prepare_object(ds, "box")
    prepare_subject(ds, "s01")
    scores = {}
    for name, root in (("raw", raw_dataset), ("labelled", twin)):
        row = run_sequence(load_dataset(root), "s01/box_use_01")
        assert row["status"] in ("done", "up to date"), row
        scores[name] = evaluate(root / "out", root / "truth")["overall"]
    raw, ref = scores["raw"], scores["labelled"]
    assert ref["mpjpe_mm"] < 4.0 and ref["aae_deg"] < 0.2, ref         # the labelled take is solved as usual
    for key in ("mpjpe_mm", "mrrpe_rl_mm", "mrrpe_ro_mm", "cdev_mm", "aae_deg"):
        assert abs(raw[key] - ref[key]) <= 0.05 * ref[key] + 0.01, (key, raw[key], ref[key])


def test_point_cloud_mcap_of_a_raw_take_is_labelled_back(tmp_path):
    """A raw take as a ROS 2 Vicon bridge records it (sensor_msgs/PointCloud2, points in no order, float32): read
    as anonymous trajectories and labelled, every labelled sample the true marker's."""
    from test_mcap import POINTCLOUD2_MSGDEF, cloud_points_msg, ros_file

    from articap.capture.formats import read_markers
    from articap.pipelines.files.project import declared_calibration
    from articap.pipelines.operations.label import label_capture

    sim, stream, raw, rng, frames = _raw_laptop_frames()
    msgs = [(t, cloud_points_msg(t, pts, shuffle=rng)) for t, pts in frames]
    p = ros_file(tmp_path / "raw.mcap", "sensor_msgs/msg/PointCloud2", POINTCLOUD2_MSGDEF, msgs,
                 topic="/vicon/markers")
    cloud = read_markers(p)
    assert cloud.n_frames == stream.n_frames and cloud.rate == 120.0
    out, report = label_capture(cloud, sim.object, declared_calibration(sim.axis_point, sim.axis_direction), None)
    ours = out.select(sim.object.marker_labels)
    d = np.linalg.norm(ours.positions - stream.positions, axis=-1)
    assert np.nanmax(d) < 1e-6   # every labelled sample is the true marker's (float32 in the file), metres
    assert np.isfinite(d).sum() >= 0.995 * stream.visible.sum()


def test_vicon_bridge_unlabeled_markers_are_read_as_anonymous_points_and_labelled_back(tmp_path):
    """A ROS 2 Vicon bridge's Markers message carries the DataStream's unlabeled markers beside the named ones, with
    no subject and no name (millimetres): read as `*N` trajectories after the named columns, and labelled back."""
    from test_mcap import ros_file

    from articap.capture.formats import read_markers
    from articap.capture.formats.ros2_schemas import VICON_BRIDGE_MARKERS, VICON_BRIDGE_MARKERS_MSGDEF
    from articap.pipelines.files.project import declared_calibration
    from articap.pipelines.operations.label import label_capture

    sim, stream, raw, rng, frames = _raw_laptop_frames()
    msgs = []
    for f, (t, pts) in enumerate(frames):
        mk = [{"marker_name": "", "subject_name": "", "segment_name": "", "occluded": False,
               "translation": dict(zip("xyz", 1000.0 * p))} for p in pts[rng.permutation(len(pts))]]
        mk.append({"marker_name": "tip", "subject_name": "wand", "segment_name": "root", "occluded": f % 50 == 7,
                   "translation": {"x": 10.0, "y": 20.0, "z": 30.0 + f}})
        msgs.append((t, {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "world"},
                         "frame_number": f, "markers": mk}))
    capture = read_markers(ros_file(tmp_path / "raw.mcap", VICON_BRIDGE_MARKERS, VICON_BRIDGE_MARKERS_MSGDEF, msgs,
                                    topic="/vicon/markers"))
    assert capture.labels[0] == "tip" and all(lab.startswith("*") for lab in capture.labels[1:])
    assert capture.visible[:, 0].sum() == raw.n_frames - 5 and capture.visible[:, 1:].sum() == raw.visible.sum()
    out, report = label_capture(capture, sim.object, declared_calibration(sim.axis_point, sim.axis_direction), None)
    assert "tip" in out.labels           # another subject's named marker kept as it was
    ours = out.select(sim.object.marker_labels)
    d = np.linalg.norm(ours.positions - stream.positions, axis=-1)
    assert np.nanmax(d) < 1e-9           # metres: every labelled sample is the true marker's (float64 millimetres)
    assert np.isfinite(d).sum() >= 0.995 * stream.visible.sum()


def test_a_raw_calibration_capture_is_labelled_before_its_axis_is_fitted():
    """The calibration verb on a raw capture (anonymous pieces, swaps, ghosts): its markers are named first and the
    axis comes out as from the labelled capture."""
    from articap.pipelines.operations.calibrate import calibrate
    from articap.sim.captures import simulate_calibration
    from articap.sim.objects import procedural_objects

    sim = procedural_objects()["laptop"]
    rng = np.random.default_rng(7)
    stream, _ = simulate_calibration(sim, 480, 120.0, rng, noise=0.0003, gap_fraction=0.05)
    raw, _ = make_raw(stream, rng, ghosts_per_s=4.0)
    assert sim.object.axis is None   # nothing tells the labeller where the hinge is
    cal = calibrate(sim.object, raw)
    ref = calibrate(sim.object, stream)
    d = np.asarray(sim.axis_direction)
    angle = np.degrees(np.arccos(min(1.0, abs(float(cal.axis_direction @ d)))))
    assert angle < 0.5 and abs(cal.rms_mm - ref.rms_mm) < 0.1, (angle, cal.rms_mm, ref.rms_mm)


def test_a_raw_range_of_motion_capture_is_labelled_for_stage_one():
    """A hands-only take (the subject's range of motion) made raw: labelled with no object and no stage I yet (the
    layout's mean shape); a capture whose hand markers are all named is left as it is."""
    from articap.pipelines.files.project import new_subject
    from articap.pipelines.operations.label import label_if_raw
    from articap.sim.interaction import hand_models, simulate_interaction
    from articap.sim.objects import procedural_objects

    rng = np.random.default_rng(8)
    shapes = {k: rng.normal(scale=0.5, size=10) for k in hand_models()}
    take, tr = simulate_interaction(procedural_objects()["box"], 180, 120.0, rng, shapes=shapes, noise=0.0003,
                                    gap_fraction=0.05, name="rom")
    subject = new_subject("s01", tr["layout"])
    hands = take.select([s for s in take.labels if s in subject.markers])
    assert label_if_raw(hands, None, subject, wanted=list(subject.markers))[1] is None
    raw, _ = make_raw(hands, rng)
    got, report = label_if_raw(raw, None, subject, wanted=list(subject.markers))
    a = got.select(hands.labels).positions
    b = np.where(hands.visible[..., None], hands.positions, np.nan)
    labelled = np.isfinite(a[..., 0])
    wrong = labelled & ~(np.linalg.norm(a - b, axis=-1) < 1e-9)
    assert report["totals"]["labelled"] == labelled.sum()
    # the mean shape's rates (stage I, robust and on its best-seen frames, fits them as well as the true labels:
    # 0.27-0.32 mm rms against 0.27-0.30 measured on two seeds)
    assert labelled.sum() - wrong.sum() >= 0.85 * hands.visible.sum() and wrong.sum() <= 0.03 * labelled.sum()


def test_label_cli_body_on_a_real_vicon_capture_made_raw(tmp_path, capsys):
    """A lab's own route on Vicon.c3d: the box made an object (new-object), Daphnee a subject with her body (the
    daphnee-vicon layout, body stage I on the labelled capture), the capture written raw (every label removed,
    pieces, swaps, ghosts) and labelled by `articap label --body`: her samples in the written C3D are the true
    markers' (recall >= 99.5 %, none wrong: 99.71-99.95 % over four draws), the box's too (99.9 %)."""
    import warnings
    from dataclasses import replace

    from articap.capture.formats import read_markers, write_markers
    from articap.pipelines.files.project import new_subject, read_subject, write_subject
    from articap.pipelines.operations.body import stage_one
    from articap.pipelines.operations.new_object import run_new_object

    path = shared_data("c3d", "Vicon.c3d")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the file's own quirks (tests/test_c3d.py checks them)
        stream = read_markers(path)
        run_new_object(tmp_path / "boite", path, base=[s for s in stream.labels if s.startswith("boite:")])
        sub = new_subject(tmp_path / "daphnee", {})
        write_subject(replace(sub, raw={**sub.raw, "body": {"model": "open", "layout": "daphnee-vicon"}}))
        fitted, info = stage_one(read_subject(tmp_path / "daphnee", hands_optional=True), stream)
    write_subject(fitted)
    raw, truth = make_raw(stream, np.random.default_rng(7), swaps=6, ghosts_per_s=4.0)
    write_markers(raw, tmp_path / "raw.c3d")
    out = tmp_path / "labelled.c3d"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["label", str(tmp_path / "raw.c3d"), "--object", str(tmp_path / "boite"), "--subject",
                     str(tmp_path / "daphnee"), "--body", "--out", str(out)]) == 0
    assert "boite:base: found in" in capsys.readouterr().out
    got = read_markers(out)
    true_pos = np.where(raw.visible[..., None], raw.positions, np.nan)
    labels = list(truth["labels"])
    for prefix, least in (("Daphnee:", 0.995), ("boite:", 0.995)):
        # the written capture names her markers as her layout does (no prefix), the box's as object.json does
        pairs = [(i, n) for i, s in enumerate(labels) if s.startswith(prefix)
                 for n in [next((n for n in (s[len(prefix):], s) if n in got.labels), None)] if n]
        assert len(pairs) >= 0.8 * sum(s.startswith(prefix) for s in labels), (prefix, pairs)
        cols = truth["column"][:, [i for i, _ in pairs]]
        T = np.arange(len(cols))[:, None]
        want = np.where((cols >= 0)[..., None], true_pos[T, np.maximum(cols, 0)], np.nan)
        a = got.select([n for _, n in pairs]).positions
        labelled = np.isfinite(a[..., 0])
        right = labelled & (np.linalg.norm(a - want, axis=-1) < 1e-5)   # C3D float32 mm
        assert (labelled & ~right).sum() == 0, prefix
        assert right.sum() >= least * (cols >= 0).sum(), (prefix, right.sum() / (cols >= 0).sum())
