"""The demo's interaction step on a small seeded case: one capture of both hands and the box, solved by
object -> hands -> contact -> evaluate into one solved-sequence folder, scored against the simulated truth."""
import json

import numpy as np
import pytest

from articap.errors import ArticapError
from articap.pipelines.demo_dataset import write_dataset
from articap.pipelines.interaction_demo import contact_f1, demo_interaction
from articap.pipelines.object_demo import demo_objects

SEED, SECONDS, RATE = 3, 2.0, 30.0     # 60 frames: contact labels and the brute-force truth dominate the time
# measured on this case: left 0.908, right 0.937 (seeds 0..3 of this size: 0.84..0.94; the 4 s, 120 Hz demo
# capture: 0.84..0.92); the solved hands are
# ~1.5 mm off the truth, against a 3 mm contact threshold, so labels flip at the contact region's rim
F1_FLOOR = 0.8


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("interaction")
    data = root / "data"
    write_dataset(data, seed=SEED, seconds=1.0, calib_seconds=6.0, objects=["box"], formats=(".c3d",))
    demo_objects(data, root / "objects", out=lambda s: None)      # writes data/objects/box/calib.json
    lines = []
    result = demo_interaction(data, root / "seq", seconds=SECONDS, rate=RATE, seed=SEED, out=lines.append)
    return root, result, "\n".join(lines)


def test_the_step_writes_the_dataset_part_and_one_solved_sequence_folder(run):
    root, result, _ = run
    data, seq = root / "data", root / "seq"
    assert result["paths"]["capture"] == data / "captures" / "s01" / "box_use_01.c3d"
    assert result["paths"]["capture"].is_file()
    for name in ("sequence.json", "object.npz", "hands.npz", "contact.npz", "object", "subject"):
        assert (data / "truth" / "s01" / "box_use_01" / name).exists(), name
    for name in ("sequence.json", "object.npz", "box_use_01.object.npy", "hands.npz", "box_use_01.mano.npy",
                 "contact.npz", "contact_hands.png", "contact_object.png"):
        assert (seq / name).is_file(), name
    spec = json.loads((seq / "sequence.json").read_text())
    assert (seq / spec["object"]).resolve() == (data / "objects" / "box").resolve()     # the calibrated object
    assert (seq / spec["subject"]).resolve() == (data / "subjects" / "s01").resolve()
    assert spec["name"] == "box_use_01" and spec["frames"] == int(SECONDS * RATE) and spec["rate"] == RATE
    subject = json.loads((data / "subjects" / "s01" / "subject.json").read_text())
    assert set(subject["shape"]) == {"left", "right"}         # stage I stored both hands' shapes
    assert not list(seq.glob(".*.part"))


def test_errors_against_the_truth_are_small(run):
    _, result, text = run
    r = result["report"]["overall"]
    assert r["frames"] == int(SECONDS * RATE) - 20                       # ARCTIC's end skip
    assert r["mpjpe_mm"] < 5 and r["mrrpe_rl_mm"] < 5 and r["mrrpe_ro_mm"] < 5
    assert r["aae_deg"] < 1 and r["success_rate_pct"] > 99
    assert r["field_ho_mm"] < 2 and r["field_oh_mm"] < 2
    assert sum(result["report"]["sequences"]["box_use_01"]["missing"].values()) <= 2   # truth-valid, unsolved
    assert "MPJPE [mm]" in text and "box_use_01" in text and "contact.npz" in text and "contact_hands.png" in text


def test_contact_of_the_solve_agrees_with_the_brute_force_truth(run):
    _, result, text = run
    f1 = result["contact_f1"]
    for key in ("left_part", "right_part"):
        assert f1[key]["truth"] > 0 and f1[key]["f1"] >= F1_FLOOR, (key, f1[key])
    assert "F1" in text
    # the helper: identical files score 1, and a side without contact on either part is None
    seq = result["sequence"]
    same = contact_f1(seq / "contact.npz", seq / "contact.npz")
    assert same["left_part"]["f1"] == 1.0 and same["right_part"]["f1"] == 1.0


def test_contact_f1_counts_only_frames_valid_in_both(tmp_path):
    T, V = 4, 3
    d = np.zeros((T, V), np.float32)
    a = {"left_part": np.array([[1, 0, 0], [1, 1, 0], [0, 0, 0], [2, 2, 2]], np.int8), "left_distance": d.copy()}
    b = {"left_part": np.array([[1, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 0]], np.int8), "left_distance": d.copy()}
    a["left_distance"][3] = np.nan                              # the last frame is not solved: not scored
    np.savez(tmp_path / "a.npz", **a)
    np.savez(tmp_path / "b.npz", **b)
    got = contact_f1(tmp_path / "a.npz", tmp_path / "b.npz")["left_part"]
    assert (got["pred"], got["truth"], got["both"]) == (3, 2, 2) and got["f1"] == pytest.approx(0.8)
    np.savez(tmp_path / "c.npz", left_part=np.zeros((T, V), np.int8), left_distance=d)
    assert contact_f1(tmp_path / "c.npz", tmp_path / "c.npz")["left_part"]["f1"] is None


def test_without_the_object_steps_calibration_it_stops_before_simulating(tmp_path):
    data = tmp_path / "data"
    write_dataset(data, seed=1, seconds=0.5, calib_seconds=0.5, objects=["box"], formats=(".c3d",))
    with pytest.raises(ArticapError, match="calib.json"):
        demo_interaction(data, tmp_path / "seq", seconds=1.0, rate=30.0, out=lambda s: None)
    assert not (data / "captures" / "s01").exists()


def test_the_demo_command_runs_the_interaction_step_into_out_subject_capture(tmp_path, monkeypatch, capsys):
    """`articap demo DIR`'s wiring (the steps themselves stood in for): the interaction step runs last, on
    DIR/data, into DIR/out/s01/box_use_01, and the step times are printed."""
    import articap.pipelines.capture_demo as cd
    import articap.pipelines.demo_dataset as dd
    import articap.pipelines.hand_demo as hd
    import articap.pipelines.interaction_demo as idm
    import articap.pipelines.object_demo as od
    from articap.pipelines.cli import main

    calls = []
    monkeypatch.setattr(dd, "write_dataset", lambda folder, seed: calls.append(("dataset", folder, seed)) or {})
    monkeypatch.setattr(cd, "demo_captures", lambda data: calls.append(("captures", data)))
    monkeypatch.setattr(od, "demo_objects", lambda data, out: calls.append(("objects", data, out)))
    monkeypatch.setattr(hd, "demo_hands", lambda data, out: calls.append(("hands", data, out)))
    monkeypatch.setattr(idm, "demo_interaction", lambda data, out, seed: calls.append(("interaction", data, out, seed)))
    assert main(["demo", str(tmp_path), "--seed", "5"]) == 0
    assert [c[0] for c in calls] == ["dataset", "captures", "objects", "hands", "interaction"]
    assert calls[-1][1:] == (tmp_path / "data", tmp_path / "out" / "s01" / "box_use_01", 5)
    out = capsys.readouterr().out
    assert "== interaction" in out and "== time:" in out and "interaction" in out.split("== time:")[1]
