"""A lab's everyday faults in a dataset: a re-exported capture, warnings, a read-only folder, two runs at once,
a contact threshold given once, a partial contact run."""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import box_takes_dataset

from articap.pipelines.cli import main
from articap.pipelines.runner.dataset import load_dataset
from articap.pipelines.runner.sequence import run_sequence

KEY = "s01/box_use_01"


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A one-object dataset (one take of 1 s), calibrated, stage I fitted and KEY run once; `ds` (conftest) is
    a fresh copy per test."""
    return box_takes_dataset(tmp_path_factory.mktemp("faults") / "ds", seed=7, solve=KEY)


def _rewrite_capture(path, edit):
    from articap.capture.formats import read_markers, write_markers

    s = read_markers(path)
    pos, vis = edit(s.positions.copy(), s.visible.copy())
    write_markers(s.replace(positions=pos, visible=vis), path)


def test_the_left_hand_fix_is_decided_once_a_run_and_handed_to_the_hands_stage(ds, monkeypatch):
    """The read stage records the left hand's shapedirs fix and the hands stage fits with it: one decision (it
    reads the model files), not one per stage."""
    import articap.solvers.hand_models as hm

    calls, decide = [], hm.left_shapedirs_fix
    monkeypatch.setattr(hm, "left_shapedirs_fix", lambda *a, **k: calls.append(a) or decide(*a, **k))
    row = run_sequence(load_dataset(ds), KEY, force=("read", "hands"))
    assert row["status"] == "done" and row["stages"]["read"] == row["stages"]["hands"] == "ran", row
    assert len(calls) == 1, calls


def test_a_re_exported_capture_reruns_its_sequence(ds, capsys):
    seq = ds / "out" / KEY
    before = np.load(seq / "object.npz")["trans"].copy()

    def nudge(pos, vis):   # one sample 0.5 mm off: another file, the same take
        m = int(np.argmax(vis[10]))
        pos[10, m, 0] += 0.0005
        return pos, vis

    _rewrite_capture(ds / "captures" / "s01" / "box_use_01.c3d", nudge)
    assert main(["pipeline", str(ds), KEY]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "  read: ran" in out and "  object: ran" in out and "  hands: ran" in out
    after = np.load(seq / "object.npz")["trans"]
    assert after.shape == before.shape and np.nanmax(np.abs(after - before)) < 0.001   # metres: the same take
    # the guard against mixing captures stays for the per-file verb
    other = ds / "captures" / "s01" / "box_use_01.c3d"
    assert main(["object", str(ds / "objects" / "box"), str(ds / "captures" / "s01" / "box_calib.c3d"),
                 "--out", str(seq)]) == 2
    assert "box_use_01" in capsys.readouterr().err and other.is_file()


def test_a_short_capture_warns_on_the_console_in_the_table_and_in_the_report(ds, capsys):
    from articap.capture.formats import read_markers, write_markers

    cap = ds / "captures" / "s01" / "box_use_01.c3d"
    write_markers(read_markers(cap).frames(0, 80), cap)
    with open(cap, "r+b") as f:   # cut the file itself: the reader warns that it ends early
        f.truncate(os.path.getsize(cap) - 2000)
    assert main(["pipeline", str(ds), KEY]) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith(f"warning: {KEY}: read: ")]
    assert len(lines) == 1, err
    report = (ds / "out" / KEY / "report.html").read_text()
    assert 'id="warnings">1 warning' in report or 'id="warnings">2 warnings' in report
    manifest = json.loads((ds / "out" / KEY / "manifest.json").read_text())
    assert manifest["stages"]["read"]["warnings"], manifest["stages"]["read"]
    from articap.pipelines.runner.batch import format_table, run_batch, summary_line, write_batch_index

    rows = run_batch(ds, KEY, workers=1, force=["read"], echo=lambda s: None, warn=lambda s: None)["rows"]
    assert rows[0]["warnings"] >= 1 and "warning" in summary_line(rows) and "warnings" in format_table(rows)
    assert "<th>warnings</th>" in write_batch_index(ds, rows).read_text()


def test_missing_markers_allowed_are_a_warning_on_the_console(ds, capsys):
    from articap.pipelines.files.project import load_object

    lab = load_object(ds / "objects" / "box").labels_of("moving")[0]
    from articap.capture.formats import read_markers, write_markers

    cap = ds / "captures" / "s01" / "box_use_01.c3d"
    s = read_markers(cap)
    write_markers(s.select([name for name in s.labels if name.rsplit(":", 1)[-1] != lab]), cap)
    assert main(["pipeline", str(ds), KEY]) == 2
    assert lab in capsys.readouterr().err
    assert main(["pipeline", str(ds), KEY, "--set", "allow_missing_markers=true"]) == 0
    err = capsys.readouterr().err
    assert f"warning: {KEY}: object: " in err and lab in err


def test_a_read_only_output_folder_is_one_line_and_exit_2(ds, capsys):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    seq = ds / "out" / KEY
    os.chmod(seq, 0o555)
    try:
        assert main(["pipeline", str(ds), KEY, "--force", "report"]) == 2
    finally:
        os.chmod(seq, 0o755)
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and str(seq) in err and "cannot write" in err


def test_an_unwritable_output_folder_is_one_line_and_exit_2(ds, capsys):
    """As root a read-only folder is still writable: a file where the folder should be cannot be."""
    seq = ds / "out" / KEY
    shutil.rmtree(seq)
    seq.write_text("not a folder")
    assert main(["pipeline", str(ds), KEY]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1 and str(seq) in err, err


def test_two_runs_of_one_sequence_at_once_the_second_says_who_holds_it(ds, capsys):
    import fcntl

    seq = ds / "out" / KEY
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, sys, time\n"
        f"f = open({str(seq / '.lock')!r}, 'a+'); fcntl.flock(f, fcntl.LOCK_EX); f.seek(0); f.truncate()\n"
        "f.write('4242'); f.flush(); print('held', flush=True); time.sleep(30)\n")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main(["pipeline", str(ds), KEY, "--force", "report"]) == 2
        err = capsys.readouterr().err
        assert "being run by process 4242" in err and KEY in err
    finally:
        holder.kill()
        holder.wait()
    # a killed holder releases it
    with open(seq / ".lock", "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(f, fcntl.LOCK_UN)
    assert main(["pipeline", str(ds), KEY, "--force", "report"]) == 0


def test_a_contact_threshold_given_once_stays_until_given_again(ds, capsys):
    seq = ds / "out" / KEY
    assert main(["contact", "--dataset", str(ds), KEY, "--threshold-mm", "2"]) == 0
    assert "kept for" in capsys.readouterr().out
    m = json.loads((seq / "manifest.json").read_text())
    assert m["stages"]["contact"]["settings"]["contact_threshold_mm"] == 2.0
    assert "report" in m["stages"] and m["stages"]["report"]["finished"] >= m["stages"]["contact"]["finished"]
    from articap.pipelines.files.contact_file import read_contact

    labels = read_contact(seq / "contact.npz")["right_part"]
    assert main(["pipeline", str(ds), KEY]) == 0           # does not silently undo it
    out = capsys.readouterr().out
    assert "contact_threshold_mm = 2.0" in out and "  contact: up to date" in out
    assert np.array_equal(read_contact(seq / "contact.npz")["right_part"], labels)
    assert main(["pipeline", str(ds), KEY, "--set", "contact_threshold_mm=3"]) == 0   # one run may say otherwise
    capsys.readouterr()
    assert json.loads((seq / "manifest.json").read_text())["stages"]["contact"]["settings"]["contact_threshold_mm"] == 3
    assert main(["contact", "--dataset", str(ds), KEY, "--threshold-mm", "3"]) == 0   # articap.toml's: unpinned
    assert "follow articap.toml again" in capsys.readouterr().out and not (seq / "settings.json").exists()


def test_a_pose_only_object_runs_every_stage_that_needs_no_mesh(ds, capsys):
    """object.json as `articap new-object` writes it without --mesh: parts null."""
    spec_path = ds / "objects" / "box" / "object.json"
    spec = json.loads(spec_path.read_text())
    spec["parts"] = {part: None for part in spec["parts"]}
    spec_path.write_text(json.dumps(spec))
    assert main(["pipeline", str(ds), KEY, "--set", "export_glb=true"]) == 0, capsys.readouterr().err
    captured = capsys.readouterr()
    seq = ds / "out" / KEY
    said = [line for line in captured.err.splitlines() if line.startswith("warning: ")]
    assert any("contact and interaction fields skipped" in line and "no mesh for part" in line for line in said), said
    assert any("mesh exports skipped" in line for line in said), said
    assert (seq / "object.npz").is_file() and (seq / "hands.npz").is_file() and (seq / "report.html").is_file()
    assert not (seq / "contact.npz").exists() and not (seq / "box_use_01.glb").exists()
    with np.load(seq / "object.npz") as z:
        assert z["valid"].mean() > 0.9


def test_a_subject_without_hand_markers_makes_object_only_sequences(ds, capsys):
    """A capture of the object and a subject's arm markers, no hand layout: the hand stages say why they skip."""
    (ds / "subjects" / "s01" / "subject.json").write_text(json.dumps({"model": "open", "markers": {}}))
    assert main(["pipeline", str(ds), KEY]) == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    assert f"warning: {KEY}: hands: hands skipped" in err and "has no hand markers" in err, err
    seq = ds / "out" / KEY
    assert (seq / "object.npz").is_file() and not (seq / "hands.npz").exists() and not (seq / "contact.npz").exists()
    assert (seq / "report.html").is_file()


def test_a_sequence_naming_no_subject_is_object_only(ds, capsys):
    """The real Vicon box capture's case: a box and a subject's arm markers, no hand layout, no subject."""
    toml = ds / "articap.toml"
    toml.write_text(toml.read_text() + '\n[[sequences]]\nname = "box_take"\nobject = "box"\n'
                                       'capture = "captures/s01/box_use_01.c3d"\n')
    assert main(["pipeline", str(ds), "box_take"]) == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    assert "warning: box_take: hands: hands skipped: the sequence names no subject" in err, err
    seq = ds / "out" / "box_take"
    assert (seq / "object.npz").is_file() and not (seq / "hands.npz").exists() and (seq / "report.html").is_file()
    assert json.loads((seq / "sequence.json").read_text())["subject"] is None
    from articap.pipelines.runner.batch import run_batch

    rows = run_batch(ds, "box_take", workers=1, echo=lambda s: None, warn=lambda s: None)["rows"]
    assert [r["status"] for r in rows] == ["up to date"], rows
