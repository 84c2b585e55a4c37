"""One set of rules per verb: the same bad input through a per-file command and through `articap pipeline`
gets the same refusal (or, where a dataset may go on without it, the same line as a warning)."""
import json

import numpy as np
import pytest
from conftest import box_takes_dataset

from articap.pipelines.cli import main

KEY = "s01/box_use_01"


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A one-object dataset (one take of 1 s), nothing run yet; `ds` (conftest) is a fresh copy per test."""
    return box_takes_dataset(tmp_path_factory.mktemp("route") / "ds", seed=3)


def _error(capsys, argv) -> str:
    """The one line a failing command prints (exit 2)."""
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    lines = [line for line in err.splitlines() if ": error: " in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0].split(": error: ", 1)[1]


def _edit_capture(path, keep):
    """Rewrite a capture with only the markers keep(label) accepts seen."""
    from articap.capture.formats import read_markers, write_markers

    s = read_markers(path)
    hide = np.array([not keep(lab) for lab in s.labels])
    pos = s.positions.copy()
    pos[:, hide] = np.nan
    vis = s.visible & ~hide
    write_markers(s.replace(positions=pos, visible=vis), path)


def test_a_capture_with_no_solvable_frame_is_refused_alike(ds, tmp_path, capsys):
    from articap.pipelines.files.project import load_object

    obj = load_object(ds / "objects" / "box")
    base = obj.labels_of("base")
    cap = ds / "captures" / "s01" / "box_use_01.c3d"
    _edit_capture(cap, lambda lab: lab.rsplit(":", 1)[-1] not in base[2:])   # 2 base markers left
    assert main(["calibrate", "--dataset", str(ds), "box"]) == 0
    capsys.readouterr()
    cli = _error(capsys, ["object", str(ds / "objects" / "box"), str(cap), "--out", str(tmp_path / "o")])
    run = _error(capsys, ["pipeline", str(ds), KEY])
    why = "none of the 120 frames could be solved: at most 2 of the base markers"
    assert why in cli and why in run, (cli, run)


def test_a_moshpp_layout_on_the_open_hand_is_refused_alike(ds, tmp_path, capsys):
    sub = ds / "subjects" / "s01"
    (sub / "hand_layout.json").write_text(json.dumps(
        {"surface_model_type": "mano", "markersets": [
            {"type": "finger_right", "distance_from_skin": 0.004, "indices": {"RIDX3": 320, "RTHM3": 745}}]}))
    (sub / "subject.json").write_text(json.dumps({"model": "open", "layout": "hand_layout.json"}))
    cap = ds / "captures" / "s01" / "box_use_01.c3d"
    cli = _error(capsys, ["hands", str(sub), str(cap), "--out", str(tmp_path / "o")])
    run = _error(capsys, ["pipeline", str(ds), KEY])
    why = "holds mano vertex ids, which are not the open hand's"
    assert why in cli and why in run, (cli, run)


def test_a_refused_calibration_is_refused_alike(ds, capsys):
    obj, cal = ds / "objects" / "box", ds / "captures" / "s01" / "box_calib.c3d"
    cli = _error(capsys, ["calibrate", str(obj), str(cal), "--max-rms-mm", "0.001"])
    by_name = _error(capsys, ["calibrate", "--dataset", str(ds), "box", "--max-rms-mm", "0.001"])
    run = _error(capsys, ["pipeline", str(ds), KEY, "--set", "calibration_max_rms_mm=0.001"])
    assert "RMS" in cli and cli.split(": ", 1)[1] == by_name.split(": ", 1)[1], (cli, by_name)
    assert cli.split(": ", 1)[1] in run, (cli, run)
    assert not (obj / "calib.json").exists()


def test_a_capture_without_the_subjects_markers_is_refused_by_hands_and_skipped_with_the_same_line(ds, tmp_path, capsys):
    from articap.pipelines.files.project import load_object

    obj = load_object(ds / "objects" / "box")
    cap = ds / "captures" / "s01" / "box_use_01.c3d"
    _edit_capture(cap, lambda lab: lab.rsplit(":", 1)[-1] in obj.marker_labels)   # the object's markers only
    cli = _error(capsys, ["hands", str(ds / "subjects" / "s01"), str(cap), "--out", str(tmp_path / "o")])
    assert "none of the subject's" in cli
    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.prepare import prepare_object
    from articap.pipelines.runner.sequence import run_sequence

    dataset = load_dataset(ds)
    prepare_object(dataset, "box")
    # stage I is fitted from the ROM capture; this take is object-only: its hands stage says why, once
    from articap.pipelines.runner.prepare import prepare_subject

    prepare_subject(dataset, "s01")
    row = run_sequence(dataset, KEY)
    assert row["status"] == "done" and row["warnings"] >= 1, row
    log = (ds / "out" / KEY / "log.txt").read_text()
    assert cli.split(": ", 1)[1] in log, (cli, log)
    assert (ds / "out" / KEY / "object.npz").is_file() and not (ds / "out" / KEY / "hands.npz").exists()
