"""`articap hands` end to end on a simulated C3D capture, subject.json reading/writing, and bad input
(one line on stderr, exit 2)."""
import json
import warnings

import numpy as np
import pytest

from articap.capture.formats import write_markers
from articap.errors import LayoutError
from articap.pipelines.cli import main
from articap.pipelines.cli.hands import run_hands
from articap.pipelines.files.project import new_subject, read_subject, write_subject
from articap.sim.hands import arctic_hand_poses, grasp_release_motion, simulate_hands
from articap.solvers.evaluation import mpjpe
from articap.solvers.hand_layout import default_hand_layout
from articap.solvers.hand_models import load_hand_model
from articap.solvers.lbs import forward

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
    assert "stage I on 24 frames" in text
    z = np.load(out / "hands.npz")
    for s in ("left", "right"):
        assert z[f"{s}_rot"].shape == (240, 3) and z[f"{s}_pose"].shape == (240, 45)
        assert z[f"{s}_trans"].shape == (240, 3) and z[f"{s}_shape"].shape == (10,)
        assert z[f"{s}_joints"].shape == (240, 21, 3) and z[f"{s}_valid"].dtype == bool
        assert np.nanmean(z[f"{s}_fitting_err"]) < 1.0 * MM
        assert mpjpe(z[f"{s}_joints"], dataset["truth"][s]["joints"])[0] <= 3.0 * MM, s


def test_hands_npz_is_deflated_with_the_same_keys_and_mano_npy_is_not(first_run):
    import zipfile

    _, _, out = first_run
    with zipfile.ZipFile(out / "hands.npz") as z:
        infos = z.infolist()
        assert infos and all(i.compress_type == zipfile.ZIP_DEFLATED for i in infos)
        assert sum(i.compress_size for i in infos) < 0.97 * sum(i.file_size for i in infos)   # float64 fits: ~6 %
    keys = {f"{s}_{k}" for s in ("left", "right")
            for k in ("rot", "pose", "trans", "shape", "joints", "valid", "fitting_err")}
    with np.load(out / "hands.npz") as z:
        assert keys | {"capture"} <= set(z.files)
    mano = next(out.glob("*.mano.npy"))
    assert not zipfile.is_zipfile(mano)
    assert set(np.load(mano, allow_pickle=True).item()) == {"left", "right"}   # ARCTIC's pickled dict, as before


def test_mano_npy_is_arctic_compatible_and_reposes_the_joints(dataset, first_run):
    _, _, out = first_run
    d = np.load(out / "grasp_01.mano.npy", allow_pickle=True).item()
    assert set(d) == {"left", "right"}
    assert set(d["right"]) == {"rot", "pose", "trans", "shape", "fitting_err"}
    z = np.load(out / "hands.npz")
    for s in ("left", "right"):
        assert d[s]["rot"].shape == (240, 3) and d[s]["pose"].shape == (240, 45) and d[s]["trans"].shape == (240, 3)
        assert d[s]["shape"].shape == (10,) and d[s]["fitting_err"].shape == (240,)
        # ARCTIC's fitting_err is in millimetres (its files hold 2-3); hands.npz keeps metres
        np.testing.assert_allclose(d[s]["fitting_err"], z[f"{s}_fitting_err"] * 1e3)
    seq = arctic_hand_poses(out / "grasp_01.mano.npy")  # the reader of ARCTIC's files reads it
    z = np.load(out / "hands.npz")
    for s in ("left", "right"):
        j = forward(dataset["models"][s], seq[s]["pose"], seq[s]["shape"], seq[s]["trans"]).joints
        np.testing.assert_allclose(j, z[f"{s}_joints"], atol=1e-5)  # float32 storage: 10 micrometres


def test_stage_one_is_stored_in_the_subject_and_reused(dataset, first_run, tmp_path, capsys):
    sub = read_subject(dataset["subject"])
    assert set(sub.shape) == {"left", "right"} and len(sub.offsets) == len(dataset["layout"])
    assert sub.fit_model == {"left": "open", "right": "open"}
    raw = json.loads((dataset["subject"] / "subject.json").read_text())
    assert raw["model"] == "open" and len(raw["shape"]["right"]) == 10 and len(raw["marker_offsets"]["R_IDX3"]) == 3
    rc = main(["hands", str(dataset["subject"]), str(dataset["capture"]), "--out", str(tmp_path)])
    text = capsys.readouterr().out
    assert rc == 0 and "stage I on" not in text
    assert text.count("stage I skipped: shape and marker offsets from subject.json") == 2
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
    from articap.capture.stream import MarkerStream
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


def _short_capture(dataset, tmp_path, frames=24, drop=(), hide=(), rows=slice(None)):
    """The dataset's capture cut to `frames`, labels in `drop` removed, labels in `hide` unseen in `rows`."""
    from articap.capture.formats import read_markers
    from articap.capture.stream import MarkerStream
    s = read_markers(dataset["capture"])
    keep = [i for i, lab in enumerate(s.labels) if lab not in drop]
    pos = s.positions[:frames, keep].copy()
    labels = tuple(s.labels[i] for i in keep)
    pos[rows, [[labels.index(lab) for lab in hide]]] = np.nan
    path = tmp_path / "short.c3d"
    write_markers(MarkerStream(pos, labels=labels, rate=s.rate), path)
    return path


def _fresh_subject(dataset, tmp_path):
    sub = tmp_path / "subj"
    write_subject(new_subject(sub, dataset["layout"]))
    return sub


def _edit_subject(sub, **keys):
    """Set top-level keys of sub/subject.json (as a user editing it by hand would)."""
    raw = json.loads((sub / "subject.json").read_text())
    raw.update(keys)
    (sub / "subject.json").write_text(json.dumps(raw))


def test_out_that_is_an_existing_file_is_one_line_before_any_fitting(dataset, tmp_path, capsys):
    sub = _fresh_subject(dataset, tmp_path)
    before = (sub / "subject.json").read_text()
    (tmp_path / "taken").write_text("x")
    _one_line_error(capsys, ["hands", str(sub), str(dataset["capture"]), "--out", str(tmp_path / "taken")],
                    f"taken: cannot write there ({tmp_path / 'taken'} is a file, not a folder)")
    _one_line_error(capsys, ["hands", str(sub), str(dataset["capture"]), "--out", str(tmp_path / "taken" / "x")],
                    "is a file")
    assert (sub / "subject.json").read_text() == before  # nothing fitted, nothing written


def test_a_hand_never_seen_is_skipped_and_stage_one_on_few_frames_warns(dataset, tmp_path, capsys):
    right = [lab for lab in dataset["layout"] if lab.startswith("R_")]
    cap = _short_capture(dataset, tmp_path, frames=5, hide=right)
    sub = _fresh_subject(dataset, tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("always")  # whatever filters other tests left behind
        assert main(["hands", str(sub), str(cap), "--out", str(tmp_path / "o")]) == 0
    out, err = capsys.readouterr()
    assert "right hand: none of its markers is seen in the capture; not fitted" in out
    assert "left hand: stage I had only 5 usable frames (12 wanted)" in err and "--refit" in err
    d = np.load(tmp_path / "o" / "short.mano.npy", allow_pickle=True).item()
    assert set(d) == {"left"} and set(read_subject(sub).shape) == {"left"}


def test_a_hand_vanishing_for_a_stretch_gives_invalid_nan_frames_and_says_which(dataset, first_run, tmp_path, capsys):
    right = [lab for lab in dataset["layout"] if lab.startswith("R_")]
    cap = _short_capture(dataset, tmp_path, hide=right, rows=slice(10, 18))
    # no bridging: the 8 frames are invalid and NaN
    assert main(["hands", str(dataset["subject"]), str(cap), "--out", str(tmp_path / "o"), "--bridge-s", "0"]) == 0
    text = capsys.readouterr().out
    assert "right hand: invalid frames (fewer than 6 markers seen; NaN in the outputs): 11-18 (rows 10-17)" in text, text
    z = np.load(tmp_path / "o" / "hands.npz")
    assert np.flatnonzero(~z["right_valid"]).tolist() == list(range(10, 18)) and z["left_valid"].all()
    assert not z["right_bridged"].any()
    for key in ("rot", "pose", "trans", "joints", "fitting_err"):
        assert np.isnan(z[f"right_{key}"][10:18]).all() and np.isfinite(z[f"right_{key}"][:10]).all(), key
    # by default (0.25 s) the sequence estimate bridges them: flagged, not valid, posed, with an uncertainty
    assert main(["hands", str(dataset["subject"]), str(cap), "--out", str(tmp_path / "o")]) == 0
    text = capsys.readouterr().out
    assert "right hand: bridged frames (too few markers, estimated by the sequence; uncertainty up to" in text, text
    assert "11-18 (rows 10-17)" in text and "right hand: invalid frames" not in text
    z = np.load(tmp_path / "o" / "hands.npz")
    assert np.flatnonzero(z["right_bridged"]).tolist() == list(range(10, 18)) and not z["right_valid"][10:18].any()
    assert np.isfinite(z["right_joints"][10:18]).all() and np.isfinite(z["right_uncertainty_mm"][10:18]).all()


def test_vicon_subject_prefixed_labels_are_matched_to_the_layout(dataset, first_run, tmp_path, capsys):
    from articap.capture.formats import read_markers
    cap = _short_capture(dataset, tmp_path, frames=12)
    s = read_markers(cap)
    write_markers(s.replace(labels=tuple(f"s01:{lab}" for lab in s.labels)), tmp_path / "prefixed.c3d")
    assert main(["hands", str(dataset["subject"]), str(tmp_path / "prefixed.c3d"), "--out", str(tmp_path / "o")]) == 0
    z = np.load(tmp_path / "o" / "hands.npz")
    assert z["right_valid"].all() and z["left_valid"].all() and np.nanmax(z["right_fitting_err"]) < 1.0 * MM


def test_a_poor_fit_from_a_wrong_stored_shape_is_warned_about(dataset, tmp_path, capsys):
    sub = _fresh_subject(dataset, tmp_path)
    _edit_subject(sub, shape={"left": [4.0] * 10, "right": [-4.0] * 10})  # another person's hands
    with warnings.catch_warnings():
        warnings.simplefilter("always")  # whatever filters other tests left behind
        assert main(["hands", str(sub), str(_short_capture(dataset, tmp_path, frames=12)), "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert err.count("is far above marker noise; the stored stage I fit may be another person's (--refit)") == 2


def test_stage_two_failing_after_stage_one_keeps_the_subject_fit_and_writes_no_outputs(dataset, tmp_path, monkeypatch):
    import articap.solvers.hand_fit
    sub = _fresh_subject(dataset, tmp_path)

    def broken(*a, **k):
        raise RuntimeError("stage II died")

    monkeypatch.setattr(articap.solvers.hand_fit, "fit_sequence", broken)
    right = [lab for lab in dataset["layout"] if lab.startswith("R_")]
    with pytest.raises(RuntimeError, match="stage II died"):
        run_hands(sub, _short_capture(dataset, tmp_path, frames=12, drop=right), tmp_path / "o")
    r = read_subject(sub)  # still valid JSON, layout intact, stage I stored
    assert set(r.shape) == {"left"} and len(r.markers) == len(dataset["layout"]) and r.fit_model == {"left": "open"}
    assert not (tmp_path / "o").exists()


def test_a_stored_fit_is_not_reused_after_the_layout_changed(dataset, first_run, tmp_path, capsys):
    import shutil
    sub = tmp_path / "moved"
    shutil.copytree(dataset["subject"], sub)
    raw = json.loads((sub / "subject.json").read_text())
    assert set(raw["fit_layout"]) == {"left", "right"}
    raw["markers"]["L_IDX1"]["vertex"] += 1  # a marker moved after stage I
    (sub / "subject.json").write_text(json.dumps(raw))
    _one_line_error(capsys, ["hands", str(sub), str(dataset["capture"]), "--out", str(tmp_path / "o")],
                    "the left hand's markers (vertex ids, offsets or labels) changed since its stored stage I fit")


def test_a_stored_fit_for_another_model_is_not_reused(dataset, tmp_path, capsys):
    sub = _fresh_subject(dataset, tmp_path)
    _edit_subject(sub, shape={"left": [0.0] * 10}, fit_model={"left": "mano:MANO_LEFT.pkl"})
    _one_line_error(capsys, ["hands", str(sub), str(dataset["capture"]), "--out", str(tmp_path / "o")],
                    "stored stage I fit is for model mano:MANO_LEFT.pkl, this run uses open; add --refit")


def test_stage_one_on_a_hand_with_half_its_labels_recorded_still_fits(dataset, tmp_path, capsys):
    """7 of the 23 right-hand labels in the capture: stage I needs half of what is recorded, not of the layout."""
    keep = {"R_WRR", "R_WRU", "R_DOR1", "R_DOR2", "R_IDX1", "R_MID1", "R_MID2"}
    drop = [lab for lab in dataset["layout"] if lab.startswith("R_") and lab not in keep]
    cap = _short_capture(dataset, tmp_path, drop=drop)
    res = run_hands(_fresh_subject(dataset, tmp_path), cap, tmp_path / "o", allow_missing=True)
    assert res["stage1"]["right"] is not None and res["fits"]["right"].valid.sum() >= 12
    assert res["fits"]["right"].marker_rms < 1.0 * MM


def test_stage_one_impossible_names_capture_and_hand_and_keeps_the_other_hands_fit(dataset, tmp_path, capsys):
    drop = [lab for lab in dataset["layout"] if lab.startswith("R_") and lab not in ("R_WRR", "R_WRU", "R_DOR1")]
    cap = _short_capture(dataset, tmp_path, drop=drop)
    sub = _fresh_subject(dataset, tmp_path)
    _one_line_error(capsys, ["hands", str(sub), str(cap), "--out", str(tmp_path / "o"), "--allow-missing"],
                    "short.c3d: right hand: stage I: only 3 of the 23 markers of the right hand")
    assert set(read_subject(sub).shape) == {"left"}  # left's stage I ran first and is stored
    assert not (tmp_path / "o").exists()


def test_a_stored_shape_of_the_wrong_length_names_the_subject_file(dataset, tmp_path, capsys):
    sub = _fresh_subject(dataset, tmp_path)
    _edit_subject(sub, shape={"left": [0.0, 0.0, 0.0]})
    _one_line_error(capsys, ["hands", str(sub), str(_short_capture(dataset, tmp_path)), "--out", str(tmp_path / "o")],
                    "subject.json: model open: 3 shape coefficients given, the model has 10")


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


def test_subject_model_may_mix_a_mano_file_and_the_open_hand(tmp_path):
    (tmp_path / "subject.json").write_text(json.dumps(
        {"model": {"right": "MANO_RIGHT.pkl", "left": "open"},
         "markers": {"L_A": {"side": "left", "vertex": 3, "offset": 0.002}}}))
    r = read_subject(tmp_path)
    assert r.model == {"right": str(tmp_path / "MANO_RIGHT.pkl"), "left": "open"}
    assert load_hand_model(r.model, "left").name == "open"


def test_subject_reads_a_moshpp_layout_file(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "hand_layout.json").write_text(json.dumps(
        {"surface_model_type": "mano", "markersets": [
            {"type": "finger_right", "distance_from_skin": 0.004, "indices": {"RIDX3": 320, "RTHM3": 745}}]}))
    (tmp_path / "s" / "subject.json").write_text(json.dumps({"model": "open", "layout": "hand_layout.json"}))
    r = read_subject(tmp_path / "s")
    assert r.markers == {"RIDX3": {"side": "right", "vertex": 320, "offset": 0.004},
                         "RTHM3": {"side": "right", "vertex": 745, "offset": 0.004}}


def test_a_moshpp_layout_of_mano_vertex_ids_is_refused_on_the_open_hand(tmp_path, capsys):
    """MANO's vertex 320 is the index tip; the open hand's vertex 320 is elsewhere: never fit silently."""
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "hand_layout.json").write_text(json.dumps(
        {"surface_model_type": "mano", "markersets": [
            {"type": "finger_right", "distance_from_skin": 0.004, "indices": {"RIDX3": 320, "RTHM3": 745}}]}))
    (tmp_path / "s" / "subject.json").write_text(json.dumps({"model": "open", "layout": "hand_layout.json"}))
    assert read_subject(tmp_path / "s").layout_model == "mano"
    _one_line_error(capsys, ["hands", str(tmp_path / "s"), str(tmp_path / "none.c3d"), "--out", str(tmp_path / "o")],
                    "holds mano vertex ids, which are not the open hand's")


def test_a_marker_label_given_twice_in_subject_json_is_refused(tmp_path):
    m = '{"side": "right", "vertex": 3, "offset": 0.002}'
    (tmp_path / "subject.json").write_text('{"model": "open", "markers": {"R_A": %s, "R_A": %s}}' % (m, m))
    with pytest.raises(LayoutError, match="subject.json: key 'R_A' appears twice"):
        read_subject(tmp_path)


@pytest.mark.parametrize("spec, match", [
    ({"model": "open", "markers": {"R_A": {"side": "up", "vertex": 3, "offset": 0.002}}}, "marker R_A needs 'side'"),
    ({"model": "open", "markers": {"R_A": {"side": "right", "vertex": "x", "offset": 0.002}}}, "R_A"),
    ({"model": "open"}, "no 'markers' and no 'layout'"),
    ({"model": "open", "markers": {}, "layout": "x.json"}, "either 'markers' or 'layout'"),
    ({"model": {"right": "MANO_RIGHT.pkl"}, "markers": {"L_A": {"side": "left", "vertex": 3, "offset": 0.002}}}, "no left model"),
    ({"model": "open", "markers": {"R_A": {"side": "right", "vertex": 3, "offset": 0.002}}, "shape": {"right": [1, "a"]}}, "shape of the right hand"),
    ({"model": "open", "markers": {"R_A": {"side": "right", "vertex": 3, "offset": 0.002}}, "marker_offsets": {"R_Z": [0, 0, 0]}}, "marker R_Z"),
    ({"model": {"right": 3}, "markers": {"R_A": {"side": "right", "vertex": 3, "offset": 0.002}}}, "must be a file path"),
])
def test_bad_subject_json_names_the_file_and_what_is_wrong(tmp_path, spec, match):
    (tmp_path / "subject.json").write_text(json.dumps(spec))
    with pytest.raises(LayoutError, match=match) as e:
        read_subject(tmp_path)
    assert "subject.json" in str(e.value)


# ----------------------------------------------------------------------------- issue 11
def test_hands_npz_says_what_it_is(dataset, first_run):
    import hashlib

    from articap.pipelines.files.provenance import read_provenance

    _, _, out = first_run
    p = read_provenance(out / "hands.npz")
    assert p["source_sha256"] == hashlib.sha256(dataset["capture"].read_bytes()).hexdigest()
    assert (p["rate"], p["first_frame"], p["frames"], p["entity"]) == (120.0, 1, 240, "subject:s01")


def test_hands_refuses_an_out_of_another_capture_by_digest_not_name(dataset, tmp_path, capsys):
    from articap.capture.formats import read_markers

    sub = _fresh_subject(dataset, tmp_path)
    cap = _short_capture(dataset, tmp_path)
    out = tmp_path / "o"
    assert main(["hands", str(sub), str(cap), "--out", str(out)]) == 0
    s = read_markers(cap)
    other = tmp_path / "session2" / "short.c3d"                        # the same trial name, another session
    other.parent.mkdir()
    write_markers(s.replace(positions=s.positions + 2e-4), other)
    before = (out / "hands.npz").read_bytes()
    capsys.readouterr()
    assert main(["hands", str(sub), str(other), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "hands.npz: holds the solution of another capture" in err and err.count("\n") == 1
    assert (out / "hands.npz").read_bytes() == before


def test_a_hand_with_some_markers_absent_is_an_error_naming_them(dataset, tmp_path, capsys):
    sub = _fresh_subject(dataset, tmp_path)
    cap = _short_capture(dataset, tmp_path, drop=["R_IDX3", "R_MID3"])
    capsys.readouterr()
    assert main(["hands", str(sub), str(cap), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "markers of subject subj (subject.json) absent from the capture: R_IDX3 (closest: R_IDX2, R_IDX1, L_IDX3)" in err
    assert "R_MID3 (closest:" in err and "--allow-missing" in err and not (tmp_path / "o").exists()


def test_hands_rate_30_resamples_the_mano_npy(dataset, tmp_path):
    sub = _fresh_subject(dataset, tmp_path)
    cap = _short_capture(dataset, tmp_path, frames=48)
    assert main(["hands", str(sub), str(cap), "--out", str(tmp_path / "o"), "--rate", "30"]) == 0
    d = np.load(tmp_path / "o" / "short.mano.npy", allow_pickle=True).item()
    z = np.load(tmp_path / "o" / "hands.npz")
    assert d["right"]["pose"].shape == (12, 45) and len(z["right_valid"]) == 48
    np.testing.assert_allclose(d["right"]["trans"], z["right_trans"][::4], atol=1e-6)   # on every 4th row


def test_a_mano_left_hand_under_other_names_is_fitted_and_recorded_with_the_right_models_decision(tmp_path, capsys,
                                                                                                  monkeypatch):
    """subject.json names lh.npz (basis already mirrored) and rh.npz: the run compares them once (no flip), fits
    with that basis, says so, records it in sequence.json, and contact's reader poses the same joints."""
    from test_model_files import FLIP, _save_npz, fake_mano_arrays

    from articap.pipelines.files.sequence_folder import load_hand_tracks, read_sequence

    rng = np.random.default_rng(5)
    left_a = fake_mano_arrays(np.random.default_rng(6), side="left")
    left_a["shapedirs"] = left_a["shapedirs"] * FLIP[None, :, None]
    spec = {"left": str(_save_npz(tmp_path / "m" / "lh.npz", left_a)),
            "right": str(_save_npz(tmp_path / "m" / "rh.npz", fake_mano_arrays(rng)))}
    model = load_hand_model(spec, "left", flat_hand_mean=False, fix_left_shapedirs=False)
    layout = default_hand_layout(model, "left")
    pose, trans = grasp_release_motion(24, 120.0, rng, side="left")
    stream, _ = simulate_hands({"left": model}, layout, {"left": pose}, {"left": rng.normal(size=10)},
                               {"left": trans}, 120.0, rng)
    write_subject(new_subject(tmp_path / "s", layout, model=spec))
    write_markers(stream, tmp_path / "c.c3d")
    import articap.solvers.hand_models as hm
    import articap.solvers.model_files as mf

    decided = []   # the decision reads both model files: once a run, handed to every step after it
    for module in (hm, mf):
        monkeypatch.setattr(module, "mano_left_fix",
                            lambda *a, _real=module.mano_left_fix, **k: decided.append(a) or _real(*a, **k))
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)   # compared: nothing to warn about
        assert main(["hands", str(tmp_path / "s"), str(tmp_path / "c.c3d"), "--out", str(tmp_path / "o")]) == 0
    assert f"left hand: shapedirs x rows kept (compared with {spec['right']})" in capsys.readouterr().out
    assert len(decided) == 1, decided
    monkeypatch.undo()
    seq = json.loads((tmp_path / "o" / "sequence.json").read_text())
    assert seq["left_shapedirs_fix"] == {"applied": False, "why": f"compared with {spec['right']}"}
    with np.load(tmp_path / "o" / "hands.npz") as z:
        assert z["left_fitting_err"].max() < 1.0 * MM
        reposed = load_hand_tracks(read_sequence(tmp_path / "o"))["left"].joints()
        assert np.abs(reposed - z["left_joints"]).max() < 1e-9   # the same basis, to 1e-6 mm
