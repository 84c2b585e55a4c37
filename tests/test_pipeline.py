"""The per-sequence pipeline: stages, the manifest's caching, reruns when inputs change, kills, the commands."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from articap.pipelines.cli import main
from articap.pipelines.runner.dataset import load_dataset
from articap.pipelines.runner.prepare import prepare_object, prepare_subject
from articap.pipelines.runner.sequence import run_sequence
from articap.pipelines.runner.stages import STAGES

KEY = "s01/box_use_01"
RESULTS = ("object.npz", "hands.npz", "contact.npz")


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """A one-object dataset (two takes of 1 s) with the box calibrated and stage I fitted."""
    from articap.pipelines.demo.dataset import write_dataset

    folder = tmp_path_factory.mktemp("pipe") / "ds"
    write_dataset(folder, seed=5, seconds=1.0, calib_seconds=4.0, rom_seconds=3.0, objects=("box",), takes=2)
    ds = load_dataset(folder)
    assert prepare_object(ds, "box")["status"] == "done"
    assert prepare_subject(ds, "s01")["status"] == "done"
    return folder


@pytest.fixture(scope="module")
def solved(prepared, tmp_path_factory):
    """The prepared dataset copied, with KEY run once uninterrupted."""
    folder = tmp_path_factory.mktemp("solved") / "ds"
    shutil.copytree(prepared, folder)
    row = run_sequence(load_dataset(folder), KEY)
    assert row["status"] == "done", row
    return folder


def _copy(src, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(src, dst)
    return dst


def _arrays(folder):
    from articap.pipelines.files.contact_file import read_contact

    out = {}
    for name in RESULTS:
        z = read_contact(folder / name) if name == "contact.npz" else dict(np.load(folder / name))
        # a copy of the dataset is the same capture elsewhere: its path is the one thing allowed to differ
        out.update({f"{name}:{k}": v for k, v in z.items() if k not in ("articap_version", "source")})
    return out


def test_one_run_writes_every_artifact_and_a_manifest_of_every_stage(solved):
    seq = solved / "out" / "s01" / "box_use_01"
    for name in ("sequence.json", "markers.npz", "clean.json", *RESULTS, "box_use_01.object.npy",
                 "box_use_01.mano.npy", "contact_hands.png", "contact_object.png", "manifest.json", "log.txt", "report.html"):
        assert (seq / name).is_file(), name
    m = json.loads((seq / "manifest.json").read_text())
    assert list(m["stages"]) == list(STAGES) and m["sequence"] == KEY
    for stage, e in m["stages"].items():
        assert set(e) >= {"inputs", "settings", "version", "seconds", "stats", "outputs", "finished"}
    assert m["stages"]["contact"]["settings"] == {"contact_threshold_mm": 3.0, "penetration_cutoff_mm": 10.0}
    assert m["stages"]["object"]["stats"]["valid"] == 120
    log = (seq / "log.txt").read_text()
    assert all(f"{s}: ran" in log for s in STAGES)


def test_the_solve_meets_its_accuracy_against_the_simulated_truth(solved):
    from articap.pipelines.demo.run import contact_f1
    from articap.pipelines.operations.evaluate import evaluate

    report = evaluate(solved / "out" / "s01" / "box_use_01", solved / "truth" / "s01" / "box_use_01")
    overall = report["overall"]
    assert overall["mpjpe_mm"] < 4.0            # root-aligned, both hands
    assert overall["aae_deg"] < 0.3
    assert overall["cdev_mm"] < 8.0
    assert overall["success_rate_pct"] == 100.0
    f1 = contact_f1(solved / "out/s01/box_use_01/contact.npz", solved / "truth/s01/box_use_01/contact.npz")
    assert all(v["f1"] is None or v["f1"] > 0.75 for v in f1.values()), f1


def test_a_second_run_with_nothing_changed_reruns_nothing(solved):
    row = run_sequence(load_dataset(solved), KEY)
    assert row["status"] == "up to date" and set(row["stages"].values()) == {"up to date"}


def test_a_changed_threshold_reruns_contact_onwards_only(solved, tmp_path):
    folder = _copy(solved, tmp_path)
    before = _arrays(folder / "out" / "s01" / "box_use_01")
    row = run_sequence(load_dataset(folder).with_settings({"contact_threshold_mm": 1.0}), KEY)
    ran = [s for s, v in row["stages"].items() if v == "ran"]
    assert ran[0] == "contact" and set(ran) <= {"contact", "export", "report"}
    after = _arrays(folder / "out" / "s01" / "box_use_01")
    np.testing.assert_array_equal(after["object.npz:arti"], before["object.npz:arti"])
    # fewer vertices within 1 mm than within 3 mm
    assert (after["contact.npz:right_part"] > 0).sum() < (before["contact.npz:right_part"] > 0).sum()


def test_a_recalibrated_object_reruns_the_object_onwards(solved, tmp_path):
    from dataclasses import replace

    from articap.pipelines.files.project import load_calibration, save_calibration

    folder = _copy(solved, tmp_path)
    obj_dir = folder / "objects" / "box"
    cal = load_calibration(obj_dir)   # a recalibration that moved the axis by 1 mm
    save_calibration(obj_dir, replace(cal, axis_point=cal.axis_point + [0.0, 0.0, 0.001], arctic_rotation=None,
                                      arctic_translation=None))
    row = run_sequence(load_dataset(folder), KEY)
    assert row["stages"]["read"] == row["stages"]["clean"] == row["stages"]["hands"] == "up to date"
    assert row["stages"]["object"] == row["stages"]["contact"] == "ran"


def test_force_reruns_a_stage_and_an_unknown_stage_is_refused(solved, tmp_path, capsys):
    folder = _copy(solved, tmp_path)
    row = run_sequence(load_dataset(folder), KEY, force={"hands"})
    assert row["stages"]["hands"] == "ran" and row["stages"]["object"] == "up to date"
    assert main(["pipeline", str(folder), KEY, "--force", "hand"]) == 2
    assert "not a stage" in capsys.readouterr().err


def test_a_damaged_or_deleted_artifact_is_rebuilt(solved, tmp_path):
    folder = _copy(solved, tmp_path)
    seq = folder / "out" / "s01" / "box_use_01"
    (seq / "hands.npz").write_bytes(b"junk")
    (seq / "markers.npz").unlink()
    row = run_sequence(load_dataset(folder), KEY)
    assert row["status"] == "done" and row["stages"]["clean"] == row["stages"]["hands"] == "ran"
    np.testing.assert_array_equal(_arrays(seq)["hands.npz:right_pose"], _arrays(solved / "out/s01/box_use_01")[
        "hands.npz:right_pose"])


def test_killed_at_random_points_then_rerun_gives_the_uninterrupted_results(prepared, solved, tmp_path):
    folder = _copy(prepared, tmp_path)
    cmd = [sys.executable, "-m", "articap.pipelines.cli", "pipeline", str(folder), KEY]
    rng = np.random.default_rng(0)
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    for delay in rng.uniform(2.0, 9.0, size=3):     # imports take ~2 s; the run ~8-12 s on 2 shared cores
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
    assert subprocess.run(cmd, capture_output=True, env=env).returncode == 0
    seq = folder / "out" / "s01" / "box_use_01"
    assert not list(seq.rglob("*.part"))
    a, b = _arrays(seq), _arrays(solved / "out" / "s01" / "box_use_01")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_pipeline_command_prints_each_stage_and_contact_reruns_from_the_cached_fits(solved, tmp_path, capsys):
    folder = _copy(solved, tmp_path)
    assert main(["pipeline", str(folder), KEY, "--set", "contact_threshold_mm=2"]) == 0
    out = capsys.readouterr().out
    assert "contact: ran" in out and "object: up to date" in out and "outputs in" in out
    assert main(["contact", "--dataset", str(folder), KEY, "--threshold-mm", "4"]) == 0
    out = capsys.readouterr().out
    assert "threshold 4 mm" in out and "contact.npz" in out
    m = json.loads((folder / "out/s01/box_use_01/manifest.json").read_text())
    assert m["stages"]["contact"]["settings"]["contact_threshold_mm"] == 4.0
    # a sequence not run yet: say to run the pipeline first
    assert main(["contact", "--dataset", str(folder), "s01/box_use_02"]) == 2
    assert "articap pipeline" in capsys.readouterr().err


def test_a_capture_holding_neither_the_objects_nor_the_subjects_markers_fails_naming_it(prepared, tmp_path):
    from articap.capture.formats import read_markers, write_markers

    folder = _copy(prepared, tmp_path)
    cap = folder / "captures" / "s01" / "box_use_02.c3d"
    s = read_markers(cap)
    write_markers(s.replace(labels=tuple(f"X{i}" for i in range(s.n_markers))), cap)
    row = run_sequence(load_dataset(folder), "s01/box_use_02")
    assert row["status"] == "failed" and "box_use_02.c3d" in row["reason"] and "is it this sequence's capture" \
        in row["reason"]
    assert "\n" not in row["reason"]


def test_exports_asked_for_are_written_and_kept_by_later_runs_that_did_not_ask(solved, tmp_path):
    import trimesh

    folder = _copy(solved, tmp_path)
    seq = folder / "out" / "s01" / "box_use_01"
    ds = load_dataset(folder)
    row = run_sequence(ds.with_settings({"export_glb": True, "export_ply": True}), KEY)
    assert row["stages"]["export"] == "ran" and row["stages"]["object"] == "up to date"
    assert len(list((seq / "meshes").glob("box_use_01_*.ply"))) == 120
    scene = trimesh.load(seq / "box_use_01.glb")
    assert len(scene.geometry) >= 4          # both hands, both parts (+ markers)
    glb = (seq / "box_use_01.glb").read_bytes()
    row = run_sequence(ds, KEY)                       # a run that does not ask for them: nothing to do
    assert row["stages"]["export"] == "ran" and row["warnings"] == 0
    assert (seq / "box_use_01.glb").read_bytes() == glb and len(list((seq / "meshes").glob("*.ply"))) == 120
    row = run_sequence(ds, KEY, force=["all"])        # the fits are made again: the exports stay, with a warning
    assert (seq / "box_use_01.glb").read_bytes() == glb and len(list((seq / "meshes").glob("*.ply"))) == 120
    said = [w for w in row["warning_lines"] if w.startswith("export: ")]
    assert len(said) == 2 and "kept from an earlier run" in said[0] and "export_glb is off" in said[0], said


def test_batch_command_prints_the_table_and_writes_the_index(solved, tmp_path, capsys):
    folder = _copy(solved, tmp_path)
    assert main(["batch", str(folder), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "s01/box_use_01  up to date" in out and "s01/box_use_02  done" in out
    assert "2 sequences: 1 done, 1 up to date, 0 failed" in out
    index = (folder / "out" / "index.html").read_text()
    assert "s01/box_use_01/report.html" in index and "s01/box_use_02/report.html" in index


def test_evaluate_takes_the_fields_contact_npz_holds_and_they_equal_computed_ones(solved, tmp_path):
    from articap.pipelines.operations.evaluate import evaluate

    folder = _copy(solved, tmp_path)
    seq, truth = folder / "out/s01/box_use_01", folder / "truth/s01/box_use_01"
    stored = evaluate(seq, truth)["overall"]
    (seq / "contact.npz").unlink()
    (truth / "contact.npz").unlink()
    computed = evaluate(seq, truth)["overall"]
    # contact.npz keeps the fields to a micrometre (both the prediction's and the truth's): an error moves by
    # at most a step, an acceleration (a second difference at 120 Hz) by at most 4 half steps * 120**2
    from articap.pipelines.files.contact_file import FIELD_STEP_M

    for k in ("field_ho_mm", "field_oh_mm"):
        assert stored[k] == pytest.approx(computed[k], abs=FIELD_STEP_M * 1e3), k
    for k in ("field_acc_ho_ms2", "field_acc_oh_ms2"):
        assert stored[k] == pytest.approx(computed[k], abs=2 * FIELD_STEP_M * 120.0 ** 2), k


def test_calibrate_command_on_a_dataset_object_recalibrates_from_its_capture(solved, tmp_path, capsys):
    folder = _copy(solved, tmp_path)
    cal = folder / "objects" / "box" / "calib.json"
    cal.unlink()
    assert main(["calibrate", "--dataset", str(folder), "box"]) == 0
    out = capsys.readouterr().out
    assert "object box: done (axis from box_calib.c3d" in out and cal.is_file()
    assert main(["calibrate", "--dataset", str(folder), "mixer"]) == 2
    assert "no object 'mixer'" in capsys.readouterr().err


def test_export_rate_resamples_the_arctic_files_and_missing_markers_are_named(solved, tmp_path):
    from articap.capture.formats import read_markers, write_markers

    folder = _copy(solved, tmp_path)
    seq = folder / "out" / "s01" / "box_use_01"
    row = run_sequence(load_dataset(folder).with_settings({"export_rate": 30.0}), KEY)
    assert row["stages"]["object"] == row["stages"]["hands"] == "ran" and row["stages"]["clean"] == "up to date"
    assert np.load(seq / "box_use_01.object.npy").shape == (30, 7)           # 1 s at 30 Hz
    assert np.load(seq / "box_use_01.mano.npy", allow_pickle=True).item()["right"]["pose"].shape[0] == 30
    cap = folder / "captures" / "s01" / "box_use_02.c3d"
    s = read_markers(cap)
    write_markers(s.select([lab for lab in s.labels if lab != "box_b2"]), cap)
    row = run_sequence(load_dataset(folder), "s01/box_use_02")
    assert row["status"] == "failed" and "box_b2" in row["reason"] and "allow_missing_markers" in row["reason"]
    row = run_sequence(load_dataset(folder).with_settings({"allow_missing_markers": True}), "s01/box_use_02")
    assert row["status"] == "done" and row["warnings"] >= 1
    assert "box_b2" in (folder / "out/s01/box_use_02/log.txt").read_text()


def test_progress_bars_show_the_stages_and_the_contact_frames_only_when_asked(solved, tmp_path, capsys):
    folder = _copy(solved, tmp_path)
    run_sequence(load_dataset(folder), KEY, force={"contact"}, progress=True)
    err = capsys.readouterr().err
    # the contact bar counts both hands x 120 frames ("0/240" when it opens: a stage this short can end
    # before tqdm's first refresh, so the final "240/240" is not always drawn before the bar is cleared)
    assert "s01/box_use_01 contact" in err and "0/240" in err
    run_sequence(load_dataset(folder), KEY, force={"contact"}, progress=False)
    assert capsys.readouterr().err == ""
