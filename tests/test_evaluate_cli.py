"""`articap evaluate`: finding and pairing sequence folders, the frame-weighted report and its table, and
the command on solved-sequence folders built from simulated data with a known perturbation."""
import json

import numpy as np
import pytest

from articap.pipelines.cli import main
from articap.pipelines.operations.evaluate import build_report, find_sequences, format_report, match_sequences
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


# ------------------------------------------------------------------ the command on sequence folders

RATE, T = 120.0, 80


def _object_folder(root):
    """A 20 x 10 x 5 cm box with a 1 cm lid hinged along x at its back top edge; the axis declared."""
    import trimesh

    from articap.pipelines.files.project import save_object
    from articap.solvers.objects import ArticulatedObject

    lid = trimesh.creation.box(extents=(0.2, 0.1, 0.01))
    lid.apply_translation((0, 0, 0.03))
    obj = ArticulatedObject(name="box", meshes={"base": trimesh.creation.box(extents=(0.2, 0.1, 0.05)), "moving": lid},
                            marker_labels=(), marker_parts=(), marker_positions=np.zeros((0, 3)),
                            mesh_files={"base": "base.obj", "moving": "lid.obj"},
                            axis=(np.array([0.0, 0.05, 0.025]), np.array([1.0, 0.0, 0.0])))
    save_object(obj, root / "objects" / "box")
    return root / "objects" / "box", obj


def _truth_motion():
    """The object glides (accelerating) with its lid opening; the right hand's vertex 0 rests on the base's
    corner (-0.1, -0.05, -0.025) except for frames 40..44 where it lifts 2 cm away; the left hand is far."""
    from articap.solvers.hand_models import load_hand_model
    from articap.solvers.lbs import forward

    t = np.arange(T) / RATE
    obj_trans = np.c_[0.2 * t + 0.3 * t ** 2, 0.05 * t, np.zeros(T)] + [0.0, 0.0, 0.8]
    arti = 0.2 + 0.8 * t
    hands = {}
    for side, where in (("right", None), ("left", np.array([0.0, 0.5, 0.8]))):
        model = load_hand_model("open", side, flat_hand_mean=False)
        rot, pose, shape = np.array([0.1, -0.2, 0.3]), np.zeros(45), np.zeros(10)
        v0 = forward(model, np.r_[rot, pose], shape).vertices[0]
        if where is None:
            trans = obj_trans + (np.array([-0.1, -0.05, -0.025]) - v0)
            trans[40:45, 2] -= 0.02
        else:
            trans = np.tile(where, (T, 1)) + 0.02 * t[:, None]
        hands[side] = dict(rot=np.tile(rot, (T, 1)), pose=np.tile(pose, (T, 1)), trans=trans, shape=shape)
    return dict(arti=arti, rot=np.zeros((T, 3)), trans=obj_trans), hands


def _write_sequence(folder, object_dir, obj_motion, hands, name="take1"):
    from articap.pipelines.files.sequence_folder import write_sequence

    folder.mkdir(parents=True, exist_ok=True)
    write_sequence(folder, name=name, rate=RATE, first_frame=0, frames=T, object_dir=object_dir, hand_model="open")
    np.savez(folder / "object.npz", valid=np.ones(T, bool), residual_mm=np.zeros(T), **obj_motion)
    arrays = {}
    for side, h in hands.items():
        arrays.update({f"{side}_{k}": v for k, v in h.items()})
        arrays[f"{side}_valid"] = np.ones(T, bool)
    np.savez(folder / "hands.npz", **arrays)


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    object_dir, _ = _object_folder(root)
    obj_motion, hands = _truth_motion()
    _write_sequence(root / "truth" / "take1", object_dir, obj_motion, hands)
    moved = {s: {**h, "trans": h["trans"] + [0.0, 0.003, 0.004]} for s, h in hands.items()}   # 5 mm
    pred_obj = {**obj_motion, "arti": obj_motion["arti"] + np.radians(1.0)}
    _write_sequence(root / "pred" / "take1", object_dir, pred_obj, moved)
    _write_sequence(root / "pred" / "extra", object_dir, pred_obj, moved, name="extra")
    return root


def test_evaluate_hands_translated_5_mm_json(folders, capsys):
    assert main(["evaluate", str(folders / "pred"), str(folders / "truth"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    s = r["sequences"]["take1"]
    assert s["object"] == "box" and s["frames"] == T - 20 and r["skip_frames"] == 10
    assert s["mpjpe_mm"] == pytest.approx(0, abs=1e-6) and s["mrrpe_rl_mm"] == pytest.approx(0, abs=1e-6)
    assert s["mrrpe_ro_mm"] == pytest.approx(5.0) and s["aae_deg"] == pytest.approx(1.0)
    assert s["success_rate_pct"] == pytest.approx(100.0)
    assert s["cdev_mm"] == pytest.approx(5.0)            # the one contact pair, 5 mm apart in the prediction
    assert s["mdev_windows"] == 1 and s["mdev_mm"] == pytest.approx(0, abs=1e-6)   # frames 10..39, moving together
    assert s["acc_h_ms2"] == pytest.approx(0, abs=1e-6) and s["acc_o_ms2"] < 0.01
    assert 0 < s["field_ho_mm"] <= 5.0 + 1e-9 and 0 < s["field_oh_mm"] <= 5.0 + 1e-9   # nearest distances move <= 5 mm
    assert r["overall"]["frames"] == T - 20 and r["objects"]["box"]["mrrpe_ro_mm"] == pytest.approx(5.0)
    assert r["unmatched"] == {"prediction": ["extra"], "truth": []}


def test_evaluate_prints_the_table_and_no_skip_scores_every_frame(folders, capsys):
    assert main(["evaluate", str(folders / "pred" / "take1"), str(folders / "truth" / "take1"), "--no-skip"]) == 0
    out = capsys.readouterr().out
    head, row = out.splitlines()[0], out.splitlines()[1]
    assert "MPJPE [mm]" in head and "MRRPE ro [mm]" in head and row.split()[:2] == ["take1", str(T)]
    assert main(["evaluate", str(folders / "pred" / "take1"), str(folders / "truth" / "take1"), "--json",
                 "--no-skip"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["overall"]["frames"] == T and r["overall"]["mrrpe_ro_mm"] == pytest.approx(5.0)


def test_a_hands_only_sequence_with_a_hand_missing_and_unsolved_frames(tmp_path, capsys):
    from articap.pipelines.files.sequence_folder import write_sequence

    _, hands = _truth_motion()
    for who in ("truth", "pred"):
        folder = tmp_path / who
        folder.mkdir()
        write_sequence(folder, name="take", rate=RATE, first_frame=0, frames=T, hand_model="open")
        sides = ("right", "left") if who == "truth" else ("right",)       # the prediction lost the left hand
        arrays = {}
        for side in sides:
            h = hands[side] if who == "truth" else {**hands[side], "trans": hands[side]["trans"] + [0.005, 0, 0]}
            arrays.update({f"{side}_{k}": v for k, v in h.items()})
            valid = np.ones(T, bool)
            if who == "pred":
                valid[20:30] = False                                         # 10 frames not solved
            arrays[f"{side}_valid"] = valid
        np.savez(folder / "hands.npz", **arrays)
    assert main(["evaluate", str(tmp_path / "pred"), str(tmp_path / "truth"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["sequences"]["take"]
    assert s["object"] == "-" and s["missing"] == {"right": 10, "left": 60}
    assert s["mpjpe_mm"] == pytest.approx(0, abs=1e-6) and s["acc_h_ms2"] == pytest.approx(0, abs=1e-6)
    assert s["mrrpe_rl_mm"] is None and s["mrrpe_ro_mm"] is None and s["cdev_mm"] is None and s["mdev_mm"] is None
    assert main(["evaluate", str(tmp_path / "pred"), str(tmp_path / "truth")]) == 0
    out = capsys.readouterr().out
    assert "take: frames valid in the truth but not in the prediction (not scored): left 60, right 10" in out


def test_the_truth_against_itself_has_cdev_and_mdev_above_0_and_the_table_says_why(tmp_path, capsys):
    """ARCTIC's CDev and MDev measure the contact of the prediction, not its distance to the truth: a hand vertex
    2 mm below the box's corner and circling 1 mm around that spot gives CDev sqrt(5) mm and MDev above 0 when the
    truth is scored against itself; every error column is 0, and the footnote says why these two are not."""
    from articap.pipelines.operations.evaluate import CONTACT_NOTE

    object_dir, _ = _object_folder(tmp_path)
    obj_motion, hands = _truth_motion()
    phase = 2 * np.pi * np.arange(T) / 20
    hands["right"]["trans"] = hands["right"]["trans"] + np.c_[0.001 * np.cos(phase), 0.001 * np.sin(phase),
                                                              np.full(T, -0.002)]
    _write_sequence(tmp_path / "truth" / "take1", object_dir, obj_motion, hands)
    assert main(["evaluate", str(tmp_path / "truth"), str(tmp_path / "truth"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["sequences"]["take1"]
    assert s["cdev_mm"] == pytest.approx(np.hypot(2.0, 1.0))      # the vertex's distance to the box corner
    assert s["mdev_windows"] >= 1 and s["mdev_mm"] > 0.1
    for k in ("mpjpe_mm", "mrrpe_rl_mm", "mrrpe_ro_mm", "aae_deg", "field_ho_mm", "field_oh_mm"):
        assert s[k] == pytest.approx(0, abs=1e-4), k     # float32 fields: 1e-6 mm
    assert main(["evaluate", str(tmp_path / "truth"), str(tmp_path / "truth")]) == 0
    out = capsys.readouterr().out
    assert CONTACT_NOTE in out and "not 0" in CONTACT_NOTE and "3 mm" in CONTACT_NOTE
