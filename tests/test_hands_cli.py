"""`articap hands` end to end on a simulated C3D capture, subject.json reading/writing, and bad input
(one line on stderr, exit 2)."""
import json

import numpy as np
import pytest

from capture.errors import LayoutError
from capture.io import write_markers
from capture.synth_hands import arctic_hand_poses, grasp_release_motion, simulate_hands
from pipelines.cli import main
from pipelines.subject import new_subject, read_subject, write_subject
from solvers.hand_layout import default_hand_layout
from solvers.hand_models import load_hand_model
from solvers.lbs import forward

MM = 1e-3


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    rng = np.random.default_rng(11)
    models = {s: load_hand_model("open", s, flat_hand_mean=False) for s in ("left", "right")}
    layout = {}
    for s, m in models.items():
        layout.update(default_hand_layout(m, s))
    pose, trans, shape = {}, {}, {}
    for s in models:
        pose[s], trans[s] = grasp_release_motion(240, 120.0, rng, side=s)
        shape[s] = rng.normal(size=10)
    stream, truth = simulate_hands(models, layout, pose, shape, trans, 120.0, rng)
    subject = root / "subjects" / "s01"
    write_subject(new_subject(subject, layout))
    capture = root / "captures" / "s01" / "grasp_01.c3d"
    write_markers(stream, capture)
    return {"root": root, "subject": subject, "capture": capture, "truth": truth, "shape": shape, "models": models,
            "layout": layout}


@pytest.fixture(scope="module")
def first_run(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["hands", str(dataset["subject"]), str(dataset["capture"]), "--out", str(out)])
    return rc, buf.getvalue(), out


def test_hands_command_writes_npz_and_mano_npy_and_reports_rms(dataset, first_run):
    rc, text, out = first_run
    assert rc == 0
    assert "left hand: marker RMS" in text and "right hand: marker RMS" in text and "valid frames 240/240" in text
    assert "stage I on 12 frames" in text
    z = np.load(out / "hands.npz")
    for s in ("left", "right"):
        assert z[f"{s}_rot"].shape == (240, 3) and z[f"{s}_pose"].shape == (240, 45)
        assert z[f"{s}_trans"].shape == (240, 3) and z[f"{s}_shape"].shape == (10,)
        assert z[f"{s}_joints"].shape == (240, 21, 3) and z[f"{s}_valid"].dtype == bool
        assert np.nanmean(z[f"{s}_fitting_err"]) < 1.0 * MM
        j, jt = z[f"{s}_joints"], dataset["truth"][s]["joints"]
        e = np.linalg.norm((j - j[:, :1]) - (jt - jt[:, :1]), axis=-1)
        assert e.mean() <= 3.0 * MM, s


def test_mano_npy_is_arctic_compatible_and_reposes_the_joints(dataset, first_run):
    _, _, out = first_run
    d = np.load(out / "grasp_01.mano.npy", allow_pickle=True).item()
    assert set(d) == {"left", "right"}
    assert set(d["right"]) == {"rot", "pose", "trans", "shape", "fitting_err"}
    seq = arctic_hand_poses(out / "grasp_01.mano.npy")  # the reader of ARCTIC's files reads it
    z = np.load(out / "hands.npz")
    for s in ("left", "right"):
        j = forward(dataset["models"][s], seq[s]["pose"], seq[s]["shape"], seq[s]["trans"]).joints
        np.testing.assert_allclose(j, z[f"{s}_joints"], atol=1e-5)  # float32 storage: 10 micrometres


def test_stage_one_is_stored_in_the_subject_and_reused(dataset, first_run, tmp_path, capsys):
    sub = read_subject(dataset["subject"])
    assert set(sub.shape) == {"left", "right"} and len(sub.offsets) == len(dataset["layout"])
    raw = json.loads((dataset["subject"] / "subject.json").read_text())
    assert raw["model"] == "open" and len(raw["shape"]["right"]) == 10 and len(raw["marker_offsets"]["R_IDX3"]) == 3
    rc = main(["hands", str(dataset["subject"]), str(dataset["capture"]), "--out", str(tmp_path)])
    text = capsys.readouterr().out
    assert rc == 0 and "stage I" not in text
    a = np.load(first_run[2] / "hands.npz")
    b = np.load(tmp_path / "hands.npz")
    np.testing.assert_array_equal(a["right_shape"], b["right_shape"])
    assert read_subject(dataset["subject"]).shape["left"].tolist() == sub.shape["left"].tolist()


def _one_line_error(capsys, argv, match):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert match in err, err
    return err


def test_missing_subject_json_is_one_line_and_exit_2(dataset, tmp_path, capsys):
    _one_line_error(capsys, ["hands", str(tmp_path / "nobody"), str(dataset["capture"]), "--out", str(tmp_path)],
                    "no subject.json")


def test_unknown_model_file_is_one_line_and_exit_2(dataset, tmp_path, capsys):
    _one_line_error(capsys, ["hands", str(dataset["subject"]), str(dataset["capture"]), "--out", str(tmp_path),
                             "--model", str(tmp_path / "MANO_RIGHT.pkl")], "MANO_RIGHT.pkl")


def test_unknown_model_name_in_subject_is_one_line_and_exit_2(dataset, tmp_path, capsys):
    sub = tmp_path / "subj"
    sub.mkdir()
    (sub / "subject.json").write_text(json.dumps({"model": "closed", "markers": {"R_A": {"side": "right", "vertex": 1, "offset": 0.002}}}))
    _one_line_error(capsys, ["hands", str(sub), str(dataset["capture"]), "--out", str(tmp_path)], "model must be")


def test_capture_without_the_layouts_markers_is_one_line_and_exit_2(dataset, tmp_path, capsys):
    from capture.stream import MarkerStream
    other = MarkerStream(np.zeros((10, 2, 3)), labels=("box_1", "box_2"), rate=100.0)
    path = tmp_path / "objects_only.c3d"
    write_markers(other, path)
    _one_line_error(capsys, ["hands", str(dataset["subject"]), str(path), "--out", str(tmp_path)],
                    "none of the subject's")


def test_vertex_outside_the_model_names_the_file_and_label(dataset, tmp_path, capsys):
    sub = tmp_path / "subj"
    sub.mkdir()
    (sub / "subject.json").write_text(json.dumps({"model": "open", "markers": {"R_BAD": {"side": "right", "vertex": 99999, "offset": 0.002}}}))
    err = _one_line_error(capsys, ["hands", str(sub), str(dataset["capture"]), "--out", str(tmp_path)], "R_BAD")
    assert "subject.json" in err


# ----------------------------------------------------------------------------- subject.json
def test_subject_round_trip_keeps_layout_and_fit(tmp_path):
    lay = {"R_A": {"side": "right", "vertex": 3, "offset": 0.002}, "L_B": {"side": "left", "vertex": 4, "offset": 0.003}}
    s = new_subject(tmp_path / "s", lay)
    s = s.with_fit("right", np.arange(10.0), {"R_A": [0.001, 0.0, 0.002]})
    write_subject(s)
    r = read_subject(tmp_path / "s")
    assert r.model == "open" and r.markers == lay
    np.testing.assert_array_equal(r.shape["right"], np.arange(10.0))
    np.testing.assert_array_equal(r.offsets["R_A"], [0.001, 0.0, 0.002])
    assert set(r.fitted()) == {"right"} and set(r.fitted()["right"]["offsets"]) == {"R_A"}
    assert not r.has_fit("left")
    assert not list((tmp_path / "s").glob("*.part"))  # written atomically


def test_subject_with_mano_files_resolves_paths_relative_to_its_folder(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "subject.json").write_text(json.dumps(
        {"model": {"left": "MANO_LEFT.pkl", "right": "/abs/MANO_RIGHT.pkl"},
         "markers": {"R_A": {"side": "right", "vertex": 3, "offset": 0.002}}}))
    r = read_subject(tmp_path / "s")
    assert r.model == {"left": str(tmp_path / "s" / "MANO_LEFT.pkl"), "right": "/abs/MANO_RIGHT.pkl"}


def test_subject_reads_a_moshpp_layout_file(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "hand_layout.json").write_text(json.dumps(
        {"surface_model_type": "mano", "markersets": [
            {"type": "finger_right", "distance_from_skin": 0.004, "indices": {"RIDX3": 320, "RTHM3": 745}}]}))
    (tmp_path / "s" / "subject.json").write_text(json.dumps({"model": "open", "layout": "hand_layout.json"}))
    r = read_subject(tmp_path / "s")
    assert r.markers == {"RIDX3": {"side": "right", "vertex": 320, "offset": 0.004},
                         "RTHM3": {"side": "right", "vertex": 745, "offset": 0.004}}


@pytest.mark.parametrize("spec, match", [
    ({"model": "open", "markers": {"R_A": {"side": "up", "vertex": 3, "offset": 0.002}}}, "marker R_A needs 'side'"),
    ({"model": "open", "markers": {"R_A": {"side": "right", "vertex": "x", "offset": 0.002}}}, "R_A"),
    ({"model": "open"}, "no 'markers' and no 'layout'"),
    ({"model": "open", "markers": {}, "layout": "x.json"}, "either 'markers' or 'layout'"),
    ({"model": {"right": "MANO_RIGHT.pkl"}, "markers": {"L_A": {"side": "left", "vertex": 3, "offset": 0.002}}}, "no left model"),
    ({"model": "open", "markers": {"R_A": {"side": "right", "vertex": 3, "offset": 0.002}}, "shape": {"right": [1, "a"]}}, "shape of the right hand"),
    ({"model": "open", "markers": {"R_A": {"side": "right", "vertex": 3, "offset": 0.002}}, "marker_offsets": {"R_Z": [0, 0, 0]}}, "marker R_Z"),
])
def test_bad_subject_json_names_the_file_and_what_is_wrong(tmp_path, spec, match):
    (tmp_path / "subject.json").write_text(json.dumps(spec))
    with pytest.raises(LayoutError, match=match) as e:
        read_subject(tmp_path)
    assert "subject.json" in str(e.value)
