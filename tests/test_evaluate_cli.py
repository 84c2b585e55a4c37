"""`articap evaluate`: finding and pairing sequence folders, the frame-weighted report and its table, and
the command on solved-sequence folders built from simulated data with a known perturbation."""
import json

import numpy as np
import pytest

from articap.pipelines.cli import main
from articap.pipelines.evaluate import build_report, find_sequences, format_report, match_sequences
from articap.solvers.arctic_metrics import METRICS


def _metrics(frames, **per_frame):
    m = {k: np.full(frames, np.nan) for k in METRICS}
    m["mdev_mm"] = np.zeros(0)
    for k, v in per_frame.items():
        m[k] = np.asarray(v, float) if np.ndim(v) else np.full(frames, float(v))
    m.update(frames=frames, hand_frames={}, missing={"right": 0, "left": 0, "object": 0},
             mdev_windows=len(m["mdev_mm"]))
    return m


def test_find_sequences_takes_a_sequence_folder_or_the_folders_below(tmp_path):
    (tmp_path / "a" / "s1").mkdir(parents=True)
    (tmp_path / "a" / "s1" / "sequence.json").write_text("{}")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "sequence.json").write_text("{}")
    assert find_sequences(tmp_path) == {"a/s1": tmp_path / "a" / "s1", "b": tmp_path / "b"}
    assert find_sequences(tmp_path / "b") == {".": tmp_path / "b"}


def test_a_folder_without_sequence_json_is_a_one_line_error_exit_2(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["evaluate", str(tmp_path / "empty"), str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no sequence.json" in err and "empty" in err
    assert main(["evaluate", str(tmp_path / "nowhere"), str(tmp_path)]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_match_sequences_by_relative_path_then_by_a_unique_name():
    pred = {"s1": "box_grab", "run2/x": "laptop_use", "extra": "ketchup", "dup1": "d", "dup2": "d"}
    truth = {"s1": "box_grab", "y": "laptop_use", "only_truth": "mixer", "d": "d"}
    pairs, lone_p, lone_t = match_sequences(pred, truth)
    assert pairs == [("s1", "s1"), ("run2/x", "y")]
    assert lone_p == ["extra", "dup1", "dup2"] and lone_t == ["only_truth", "d"]   # "d" is not unique in pred
    assert match_sequences({".": "a"}, {".": "b"}) == ([(".", ".")], [], [])


def test_report_levels_are_frame_weighted_and_the_table_has_arctics_columns():
    scored = [("s1", "box", _metrics(10, mpjpe_mm=1.0, aae_deg=2.0, mdev_mm=[1.0, 3.0])),
              ("s2", "box", _metrics(30, mpjpe_mm=3.0, aae_deg=np.r_[np.full(10, np.nan), np.full(20, 4.0)])),
              ("s3", "laptop", _metrics(60, mpjpe_mm=0.5))]
    r = build_report(scored, ["lonely"], [])
    assert r["sequences"]["s1"]["mpjpe_mm"] == pytest.approx(1.0) and r["sequences"]["s1"]["mdev_mm"] == 2.0
    assert r["objects"]["box"]["mpjpe_mm"] == pytest.approx((10 + 90) / 40)           # not (1 + 3) / 2
    assert r["objects"]["box"]["aae_deg"] == pytest.approx((10 * 2 + 20 * 4) / 30)    # NaN frames skipped
    assert r["overall"]["mpjpe_mm"] == pytest.approx((10 + 90 + 30) / 100) and r["overall"]["frames"] == 100
    assert r["objects"]["laptop"]["aae_deg"] is None and r["overall"]["mdev_windows"] == 2
    json.dumps(r, allow_nan=False)                                                     # NaN -> null: valid JSON
    text = format_report(r)
    for col in ("MPJPE", "MRRPE rl", "MRRPE ro", "AAE", "SR", "CDev", "MDev", "ACC h", "ACC o",
                "field ho", "field oh", "fACC ho", "fACC oh"):
        assert col in text.splitlines()[0]
    assert "object box" in text and "overall" in text and "prediction without truth (not scored): lonely" in text
