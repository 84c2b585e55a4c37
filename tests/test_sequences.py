"""The solved-sequence folder (articap.pipelines.files.sequence_folder): sequence.json written and read, refusals naming
the file, object and hands runs writing it, and tracks posed from it matching the solver's own numbers."""
import json
import shutil

import numpy as np
import pytest
from conftest import calibrated_box, hands_capture

from articap.errors import ArticapError
from articap.pipelines.cli import main
from articap.pipelines.files.sequence_folder import (
    KEEP,
    SEQUENCE_FILE,
    _stored_path,
    check_sequence_output,
    load_hand_tracks,
    load_object_track,
    read_sequence,
    update_sequence,
    write_sequence,
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ds")
    calibrated_box(folder, seed=3, seconds=3.0)
    return folder


@pytest.fixture(scope="module")
def solved(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    cap = dataset / "captures" / "sim" / "box_use.c3d"
    assert main(["object", str(dataset / "objects" / "box"), str(cap), "--out", str(out)]) == 0
    return out


def _folder(tmp_path, **kw):
    (tmp_path / "objects" / "box").mkdir(parents=True, exist_ok=True)
    seq = tmp_path / "out" / "seq"
    spec = dict(name="take", rate=120.0, first_frame=5, frames=10, object_dir=tmp_path / "objects" / "box")
    spec.update(kw)
    write_sequence(seq, **spec)
    return seq


def test_write_then_read_gives_back_the_fields_with_relative_paths(tmp_path):
    seq = _folder(tmp_path, hand_model="open")
    spec = json.loads((seq / SEQUENCE_FILE).read_text())
    assert spec == {"name": "take", "rate": 120.0, "first_frame": 5, "frames": 10,
                    "object": "../../objects/box", "subject": None, "hand_model": "open"}
    s = read_sequence(seq)
    assert (s.name, s.rate, s.first_frame, s.frames) == ("take", 120.0, 5, 10)
    assert s.object_dir == tmp_path / "objects" / "box" and s.subject_dir is None and s.hand_model == "open"
    assert s.object_npz is None and s.hands_npz is None
    assert load_object_track(s) is None and load_hand_tracks(s) == {}
    assert read_sequence(seq / SEQUENCE_FILE).folder == seq      # the file itself is accepted too
    assert not list(seq.glob(".*.part"))
    # the dataset moves as a whole: relative paths still resolve
    shutil.move(tmp_path / "out", tmp_path / "moved" / "out")
    shutil.move(tmp_path / "objects", tmp_path / "moved" / "objects")
    assert read_sequence(tmp_path / "moved" / "out" / "seq").object_dir == tmp_path / "moved" / "objects" / "box"


def test_paths_sharing_only_the_root_are_stored_absolute():
    assert _stored_path("/a/b", "/c/d") == "/c/d"
    assert _stored_path("/a/b/c", "/a/x") == "../../x"


@pytest.mark.parametrize("text, message", [
    (None, "no sequence.json"),
    ("{not json", "not valid JSON"),
    ("[1, 2]", "expected a JSON object"),
    ('{"name": "x", "rate": 30}', "missing keys ['first_frame', 'frames']"),
    ('{"name": "x", "rate": -1, "first_frame": 0, "frames": 3}', "'rate' must be a positive number"),
    ('{"name": "x", "rate": 30, "first_frame": 0, "frames": 2.5}', "'frames' must be a whole number"),
    ('{"name": "x", "rate": 30, "first_frame": 0, "frames": 3, "object": "nowhere"}', "object folder"),
    ('{"name": "x", "rate": 30, "first_frame": 0, "frames": 3, "hand_model": 7}', "'hand_model' must be"),
])
def test_bad_sequence_json_is_a_one_line_error_naming_it(tmp_path, text, message):
    if text is not None:
        (tmp_path / SEQUENCE_FILE).write_text(text)
    with pytest.raises(ArticapError, match="sequence.json") as e:
        read_sequence(tmp_path)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_npz_frames_must_agree_with_sequence_json(tmp_path):
    seq = _folder(tmp_path)
    np.savez(seq / "object.npz", arti=np.zeros(9), rot=np.zeros((9, 3)), trans=np.zeros((9, 3)), valid=np.ones(9, bool))
    with pytest.raises(ArticapError, match=r"object.npz: holds 9 frames, sequence.json says 10"):
        read_sequence(seq)
    (seq / "object.npz").unlink()
    np.savez(seq / "hands.npz", right_valid=np.ones(11, bool))
    with pytest.raises(ArticapError, match="names no subject folder"):
        read_sequence(seq)
    write_sequence(seq, name="take", rate=120.0, first_frame=5, frames=10, hand_model="open")
    with pytest.raises(ArticapError, match=r"hands.npz: right_valid holds 11 frames"):
        read_sequence(seq)
    (seq / "hands.npz").write_bytes(b"PK\x03\x04 damaged")
    with pytest.raises(ArticapError, match="hands.npz: cannot read"):
        read_sequence(seq)


def test_object_npz_without_an_object_folder_is_refused(tmp_path):
    seq = _folder(tmp_path, object_dir=None)
    np.savez(seq / "object.npz", arti=np.zeros(10), valid=np.ones(10, bool))
    with pytest.raises(ArticapError, match="names no object folder"):
        read_sequence(seq)


def test_update_keeps_the_other_runs_entries_and_refuses_another_capture(tmp_path):
    seq = _folder(tmp_path)
    (tmp_path / "subjects" / "s1").mkdir(parents=True)
    update_sequence(seq, name="take", rate=120.0, first_frame=5, frames=10, subject_dir=tmp_path / "subjects" / "s1",
                    hand_model="subject", object_dir=KEEP)
    s = read_sequence(seq)
    assert s.object_dir == tmp_path / "objects" / "box" and s.subject_dir == tmp_path / "subjects" / "s1"
    update_sequence(seq, name="take", rate=120.0, first_frame=5, frames=10, object_dir=tmp_path / "objects" / "box")
    s = read_sequence(seq)
    assert s.subject_dir == tmp_path / "subjects" / "s1" and s.hand_model == "subject"
    before = (seq / SEQUENCE_FILE).read_text()
    for name, frames in (("other", 10), ("take", 11)):
        with pytest.raises(ArticapError, match="describes capture take") as e:
            update_sequence(seq, name=name, rate=120.0, first_frame=5, frames=frames, object_dir=None)
        assert "\n" not in str(e.value)
    assert (seq / SEQUENCE_FILE).read_text() == before
    check_sequence_output(seq, "take")          # same capture: fine
    check_sequence_output(tmp_path / "empty", "anything")


def test_object_run_writes_a_sequence_whose_vertices_are_the_solutions(dataset, solved):
    from articap.capture.formats import read_markers
    from articap.pipelines.files.project import load_calibration, load_object
    from articap.pipelines.operations.object import solve
    from articap.solvers.object_solve import posed_vertices

    s = read_sequence(solved)
    cap = dataset / "captures" / "sim" / "box_use.c3d"
    obj = load_object(dataset / "objects" / "box")
    cal = load_calibration(dataset / "objects" / "box", obj)
    stream = read_markers(cap)
    assert (s.name, s.rate, s.first_frame, s.frames) == ("box_use", stream.rate, stream.first_frame, stream.n_frames)
    assert s.object_dir.resolve() == (dataset / "objects" / "box").resolve() and s.subject_dir is None
    sol, _ = solve(obj, cal, stream)                       # the sequence estimate, as `articap object` runs it
    track = load_object_track(s)
    assert np.array_equal(track.valid, sol.valid | sol.bridged) and track.valid.sum() > 0.9 * s.frames
    for part in ("base", "moving"):
        mine, theirs = track.vertices(part), posed_vertices(obj, sol, cal, part)
        assert np.array_equal(np.isnan(mine), np.isnan(theirs))
        assert np.nanmax(np.abs(mine - theirs)) < 1e-9       # metres
        R, t = track.part_pose(part)
        assert np.allclose(R[track.valid] @ np.swapaxes(R[track.valid], 1, 2), np.eye(3), atol=1e-9)
    root = track.root()
    assert np.nanmax(np.abs(root - np.nanmean(track.vertices("base"), axis=1))) < 1e-12


def test_object_run_refuses_a_folder_of_another_capture(dataset, solved, tmp_path, capsys):
    out = tmp_path / "o"
    shutil.copytree(solved, out)
    (out / "object.npz").unlink()           # only sequence.json tells the owner
    spec = json.loads((out / SEQUENCE_FILE).read_text())
    spec["frames"] += 1
    (out / SEQUENCE_FILE).write_text(json.dumps(spec))
    code = main(["object", str(dataset / "objects" / "box"), str(dataset / "captures" / "sim" / "box_use.c3d"),
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "describes capture box_use" in err and err.count("\n") == 1
    assert not (out / "object.npz").exists()


def test_object_without_markers_cannot_be_solved_but_can_be_posed(dataset, tmp_path, capsys):
    obj = tmp_path / "box"
    shutil.copytree(dataset / "objects" / "box", obj)
    spec = json.loads((obj / "object.json").read_text())
    del spec["markers"]
    (obj / "object.json").write_text(json.dumps(spec))
    code = main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "has no markers" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_declared_axis_stands_in_for_calib_json(dataset, tmp_path):
    from articap.pipelines.files.project import load_calibration, load_object, save_object

    obj = load_object(dataset / "objects" / "box")
    cal = load_calibration(dataset / "objects" / "box", obj)
    from dataclasses import replace
    declared = replace(obj, axis=(cal.axis_point, cal.axis_direction))
    save_object(declared, tmp_path / "box")
    back = load_object(tmp_path / "box")
    assert np.allclose(back.axis[0], cal.axis_point) and np.allclose(back.axis[1], cal.axis_direction)
    c2 = load_calibration(tmp_path / "box", back)
    assert np.allclose(c2.arctic_rotation, cal.arctic_rotation) and np.allclose(c2.arctic_translation, cal.arctic_translation)
    assert load_calibration(tmp_path / "box") is not None      # without the object given, object.json is read
    arctic = load_calibration(tmp_path / "x", replace(obj, axis=(np.zeros(3), np.array([0, 0, -1.0]))))
    assert np.array_equal(arctic.arctic_rotation, np.eye(3)) and np.array_equal(arctic.arctic_translation, np.zeros(3))


@pytest.mark.parametrize("axis, message", [
    ({"point": [0, 0], "direction": [0, 0, 1]}, "3 finite numbers"),
    ({"point": [0, 0, 0], "direction": [0, 0, 0]}, "zero vector"),
    ([0, 0, 1], "'axis' must be"),
])
def test_bad_declared_axis_names_object_json(dataset, tmp_path, axis, message):
    from articap.errors import LayoutError
    from articap.pipelines.files.project import load_object

    obj = tmp_path / "box"
    shutil.copytree(dataset / "objects" / "box", obj)
    spec = json.loads((obj / "object.json").read_text())
    spec["axis"] = axis
    (obj / "object.json").write_text(json.dumps(spec))
    with pytest.raises(LayoutError, match="object.json") as e:
        load_object(obj)
    assert message in str(e.value)


def test_hands_tracks_pose_like_the_fitter(tmp_path):
    """A hands run's sequence: HandTrackData joints equal the fitter's _joints in hands.npz."""
    subject, capture = hands_capture(tmp_path, ("right",), 60, np.random.default_rng(5), "take")
    out = tmp_path / "out"
    assert main(["hands", str(subject), str(capture), "--out", str(out)]) == 0
    s = read_sequence(out)
    assert (s.name, s.frames, s.hand_model, s.object_dir) == ("take", 60, "subject", None)
    assert s.subject_dir == subject
    tracks = load_hand_tracks(s)
    assert set(tracks) == {"right"}
    with np.load(out / "hands.npz") as z:
        joints = z["right_joints"]
    h = tracks["right"]
    assert h.joints().shape == (60, 21, 3) and h.vertices().shape == (60, h.model.n_vertices, 3)
    assert np.nanmax(np.abs(h.joints() - joints)) < 1e-9
    assert np.array_equal(np.isnan(h.joints()[:, 0, 0]), ~h.valid)


def test_object_with_a_declared_axis_solves_without_calib_json(dataset, solved, tmp_path):
    """The declared axis is the calibration's here, so the solve is the calibrated one."""
    obj = tmp_path / "box"
    shutil.copytree(dataset / "objects" / "box", obj)
    cal = json.loads((obj / "calib.json").read_text())
    (obj / "calib.json").unlink()
    spec = json.loads((obj / "object.json").read_text())
    spec["axis"] = {"point": cal["axis_point"], "direction": cal["axis_direction"]}
    (obj / "object.json").write_text(json.dumps(spec))
    out = tmp_path / "o"
    assert main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(out)]) == 0
    with np.load(out / "object.npz") as a, np.load(solved / "object.npz") as b:
        assert np.array_equal(a["valid"], b["valid"])
        assert np.nanmax(np.abs(a["arti"] - b["arti"])) < 1e-9 and np.nanmax(np.abs(a["trans"] - b["trans"])) < 1e-9
    assert np.allclose(np.load(out / "box_use.object.npy"), np.load(solved / "box_use.object.npy"), atol=1e-5)
