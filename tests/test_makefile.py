"""The Makefile's verbs pass a path with spaces (DATASET, OUT, SEQ, OBJ, CAL) to articap as ONE argument, and
`make clean OUT="my out"` removes that folder only. The recipes run as make runs them, in a copy of the
Makefile with a stand-in `articap` (ARTICAP=...) that records its arguments, and a stamp that is up to date
(so nothing is installed)."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

MAKEFILE = Path(__file__).resolve().parents[1] / "Makefile"
SPACED = "my data/lab 2026"

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")


@pytest.fixture
def make(tmp_path):
    """-> run(target, **variables): the argv lists the stand-in articap was called with."""
    shutil.copy(MAKEFILE, tmp_path / "Makefile")
    (tmp_path / "pyproject.toml").write_text("")
    stamp = tmp_path / "venv" / ".installed"
    stamp.parent.mkdir()
    stamp.write_text("")
    os.utime(tmp_path / "pyproject.toml", (1, 1))     # older than the stamp: `setup` has nothing to do
    calls = tmp_path / "calls.jsonl"
    stub = tmp_path / "stub_articap"
    stub.write_text(f"#!{sys.executable}\nimport json, sys\n"
                    f"open({str(calls)!r}, 'a').write(json.dumps(sys.argv[1:]) + '\\n')\n")
    stub.chmod(0o755)

    def run(target, **variables):
        calls.unlink(missing_ok=True)
        argv = ["make", "-s", "-C", str(tmp_path), target, "VENV=venv", f"ARTICAP={stub}",
                *(f"{k}={v}" for k, v in variables.items())]
        r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        return [json.loads(line) for line in calls.read_text().splitlines()] if calls.exists() else []

    run.dir = tmp_path
    return run


def test_dataset_verbs_pass_a_spaced_dataset_as_one_argument(make):
    assert make("pipeline", DATASET=SPACED, SEQ="s01/box_use_01") == [["pipeline", SPACED, "s01/box_use_01"]]
    assert make("batch", DATASET=SPACED) == [["batch", SPACED]]
    assert make("calibrate", DATASET=SPACED, OBJ="box") == [["calibrate", "--dataset", SPACED, "box"]]
    assert make("contact", DATASET=SPACED, SEQ="s01/box_use_01", THRESHOLD_MM="2") == [
        ["contact", "--dataset", SPACED, "s01/box_use_01", "--threshold-mm", "2"]]


def test_folder_and_file_verbs_pass_spaced_paths_as_one_argument(make):
    seq = make.dir / "solved seq"
    seq.mkdir()
    assert make("contact", SEQ=str(seq)) == [["contact", str(seq)]]
    assert make("calibrate", OBJ="objects/my box", CAL="captures/s 01/box calib.c3d") == [
        ["calibrate", "objects/my box", "captures/s 01/box calib.c3d"]]


def test_demo_writes_into_a_spaced_out_folder(make):
    assert make("demo", OUT="my out") == [["demo", "my out/demo"]]
    # and the dataset verbs default to it
    assert make("batch", OUT="my out") == [["batch", "my out/demo"]]


def test_clean_removes_the_spaced_out_folder_only(make):
    for d in ("my out", "my", "out"):
        (make.dir / d).mkdir()
    make("clean", OUT="my out")
    assert not (make.dir / "my out").exists() and not (make.dir / "venv").exists()
    assert (make.dir / "my").is_dir() and (make.dir / "out").is_dir()
