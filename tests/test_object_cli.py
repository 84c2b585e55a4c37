import json

import numpy as np
import pytest
from conftest import object_dataset

from articap.pipelines.cli import main


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ds")
    object_dataset(folder, seed=1, seconds=5.0, objects=["box"])
    return folder


def test_calibrate_then_object_writes_calib_npz_and_arctic_npy(dataset, tmp_path, capsys):
    obj = dataset / "objects" / "box"
    assert main(["calibrate", str(obj), str(dataset / "captures" / "sim" / "box_calib.c3d")]) == 0
    out = capsys.readouterr().out
    assert "axis through" in out and "RMS residual" in out and "box_m1" in out
    spec = json.loads((obj / "calib.json").read_text())
    assert abs(np.linalg.norm(spec["axis_direction"]) - 1) < 1e-9 and spec["range_deg"] > 10
    assert main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path),
                 "--truth", str(dataset / "truth" / "sim" / "box_use.npz")]) == 0
    out = capsys.readouterr().out
    assert "frames valid" in out and "against truth" in out
    with np.load(tmp_path / "object.npz") as z:
        assert {"arti", "rot", "trans", "valid", "residual_mm"} <= set(z.files)
        T = len(z["arti"])
        assert z["rot"].shape == (T, 3) and z["trans"].shape == (T, 3) and z["valid"].dtype == bool
    rows = np.load(tmp_path / "box_use.object.npy")
    assert rows.dtype == np.float32 and rows.shape == (T, 7)
    assert not list(tmp_path.glob(".*.part"))          # atomic writes leave no temporary file


def test_object_without_calibration_is_a_one_line_error(dataset, tmp_path, capsys):
    import shutil

    obj = tmp_path / "box"
    shutil.copytree(dataset / "objects" / "box", obj)
    (obj / "calib.json").unlink(missing_ok=True)
    code = main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "articap calibrate" in err and err.count("\n") == 1


def test_calibrate_with_a_bad_capture_or_rest_frame_exits_2(dataset, tmp_path, capsys):
    obj = dataset / "objects" / "box"
    assert main(["calibrate", str(obj), str(tmp_path / "nothing.c3d")]) == 2
    assert "no such file" in capsys.readouterr().err
    code = main(["calibrate", str(obj), str(dataset / "captures" / "sim" / "box_calib.c3d"), "--rest-frame", "99999"])
    assert code == 2 and "rest frame" in capsys.readouterr().err


def test_calibrate_a_rigid_object_exits_2(dataset, tmp_path, capsys):
    spec = json.loads((dataset / "objects" / "box" / "object.json").read_text())
    spec["parts"] = {"base": spec["parts"]["base"]}
    spec["markers"] = {k: v for k, v in spec["markers"].items() if v["part"] == "base"}
    import shutil

    rigid = tmp_path / "crate"
    rigid.mkdir()
    shutil.copy(dataset / "objects" / "box" / spec["parts"]["base"], rigid / spec["parts"]["base"])
    (rigid / "object.json").write_text(json.dumps(spec))
    assert main(["calibrate", str(rigid), str(dataset / "captures" / "sim" / "box_calib.c3d")]) == 2
    assert "rigid" in capsys.readouterr().err
    # ...and solves without calib.json, articulation 0
    assert main(["object", str(rigid), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "r")]) == 0
    with np.load(tmp_path / "r" / "object.npz") as z:
        assert (z["arti"][z["valid"]] == 0).all()


def test_object_with_truth_prints_errors_below_half_a_millimetre(dataset, tmp_path, capsys):
    import re

    obj = _calibrated_copy(dataset, tmp_path)
    rc = main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "o"),
               "--truth", str(dataset / "truth" / "sim" / "box_use.npz")])
    out = capsys.readouterr().out
    assert rc == 0
    vertices = float(re.search(r"vertices ([0-9.]+) mm", out).group(1))
    arti = float(re.search(r"articulation ([0-9.]+) deg", out).group(1))
    assert vertices < 0.5 and arti < 0.3, out


def _calibrated_copy(dataset, tmp_path):
    import shutil

    obj = tmp_path / "box"
    shutil.copytree(dataset / "objects" / "box", obj)
    if not (obj / "calib.json").exists():
        assert main(["calibrate", str(obj), str(dataset / "captures" / "sim" / "box_calib.c3d")]) == 0
    return obj


def test_object_with_output_folder_that_is_a_file_exits_2_and_writes_nothing(dataset, tmp_path, capsys):
    obj = _calibrated_copy(dataset, tmp_path)
    capsys.readouterr()
    (tmp_path / "out").write_text("a file")
    code = main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "out is a file, not a folder" in err
    assert (tmp_path / "out").read_text() == "a file"


def test_calibration_of_another_object_is_refused(dataset, tmp_path, capsys):
    obj = _calibrated_copy(dataset, tmp_path)
    spec = json.loads((obj / "calib.json").read_text())
    spec["moving_rest"] = {"lid_" + k: v for k, v in spec["moving_rest"].items()}   # written for other markers
    (obj / "calib.json").write_text(json.dumps(spec))
    capsys.readouterr()
    code = main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "calibrated for moving markers" in err and "recalibrate" in err
    assert not (tmp_path / "o").exists()
    (obj / "calib.json").unlink()
    (obj / "calib.json").mkdir()
    code = main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "o")])
    assert code == 2 and "calib.json: cannot read the calibration" in capsys.readouterr().err


def test_object_with_no_solvable_frame_exits_2_and_writes_nothing(dataset, tmp_path, capsys):
    from articap.capture.formats import read_markers, write_markers

    obj = _calibrated_copy(dataset, tmp_path)
    s = read_markers(dataset / "captures" / "sim" / "box_use.c3d")
    pos = s.positions.copy()
    pos[:, s.index(["box_b3", "box_b4", "box_b5"])] = np.nan          # labelled but never seen: 2 base markers left
    write_markers(s.replace(positions=pos, visible=None, filled=None, residual=None), tmp_path / "two_base.c3d")
    capsys.readouterr()
    code = main(["object", str(obj), str(tmp_path / "two_base.c3d"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "none of the" in err[-1] and "at most 2 of the base markers" in err[-1]
    assert not (tmp_path / "o").exists()


def test_truth_of_another_capture_is_refused_before_solving(dataset, tmp_path, capsys):
    obj = _calibrated_copy(dataset, tmp_path)
    capsys.readouterr()
    code = main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "o"),
                 "--truth", str(dataset / "truth" / "sim" / "box_calib.npz")])      # the calibration take's truth
    captured = capsys.readouterr()
    assert code == 2 and "truth is not of this capture" in captured.err
    assert captured.out == "" and not (tmp_path / "o").exists()
    code = main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "o"),
                 "--truth", str(tmp_path / "missing.npz")])
    assert code == 2 and "missing.npz: not a readable truth npz" in capsys.readouterr().err


def test_output_name_keeps_the_dots_of_a_dated_take():
    from articap.pipelines.files.solutions import capture_stem

    assert capture_stem("caps/box_use_01.c3d") == "box_use_01"
    assert capture_stem("caps/2024.05.01_take.c3d") != capture_stem("caps/2024.05.02_take.c3d")
    assert capture_stem("caps/2024.05.01_take.mcap") == "2024.05.01_take"


def test_second_capture_into_the_same_output_folder_is_refused(dataset, tmp_path, capsys):
    import shutil

    obj = _calibrated_copy(dataset, tmp_path)
    use = dataset / "captures" / "sim" / "box_use.c3d"
    other = tmp_path / "box_use_02.c3d"
    shutil.copy(use, other)
    out = tmp_path / "o"
    assert main(["object", str(obj), str(use), "--out", str(out)]) == 0
    assert main(["object", str(obj), str(use), "--out", str(out)]) == 0          # the same take again: fine
    before = (out / "object.npz").read_bytes()
    capsys.readouterr()
    assert main(["object", str(obj), str(other), "--out", str(out)]) == 2
    assert "holds the solution of capture box_use; give box_use_02 its own output folder" in capsys.readouterr().err
    assert (out / "object.npz").read_bytes() == before and not (out / "box_use_02.object.npy").exists()
    with np.load(out / "object.npz") as z:
        assert str(z["capture"]) == "box_use"


def test_calibrate_with_object_json_in_mm_exits_2_and_writes_no_calibration(dataset, tmp_path, capsys):
    import shutil
    import warnings

    obj = tmp_path / "box"
    shutil.copytree(dataset / "objects" / "box", obj)
    (obj / "calib.json").unlink(missing_ok=True)
    spec = json.loads((obj / "object.json").read_text())
    for m in spec["markers"].values():
        m["position"] = [1000 * x for x in m["position"]]
    (obj / "object.json").write_text(json.dumps(spec))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                 # "markers lie more than 2 cm from the mesh"
        code = main(["calibrate", str(obj), str(dataset / "captures" / "sim" / "box_calib.c3d")])
    assert code == 2 and "unit mix-up" in capsys.readouterr().err
    assert not (obj / "calib.json").exists()


def test_rest_frame_given_as_a_file_frame_number_says_which_row_it_is(dataset, tmp_path, capsys):
    from articap.capture.formats import read_markers, write_markers

    obj = _calibrated_copy(dataset, tmp_path)
    s = read_markers(dataset / "captures" / "sim" / "box_calib.c3d")
    write_markers(s.replace(first_frame=705), tmp_path / "qtm.c3d")            # Qualisys numbers from 705
    capsys.readouterr()
    code = main(["calibrate", str(obj), str(tmp_path / "qtm.c3d"), "--rest-frame", "710"])
    assert code == 2 and "numbers its frames from 705, so its frame 710 is --rest-frame 5" in capsys.readouterr().err


def test_a_damaged_object_npz_in_out_is_replaced_but_another_captures_is_refused(tmp_path):
    from articap.errors import ArticapError
    from articap.pipelines.files.solutions import check_output

    np.savez(tmp_path / "object.npz", capture=np.array("box_use_01"), arti=np.zeros(3))
    with pytest.raises(ArticapError, match="holds the solution of capture box_use_01"):
        check_output(tmp_path, "box_use_02")
    raw = (tmp_path / "object.npz").read_bytes()
    for damaged in (b"", b"not a zip file", raw[: len(raw) // 2]):
        (tmp_path / "object.npz").write_bytes(damaged)
        check_output(tmp_path, "box_use_02")  # unreadable: replaced like a half-written file


# ----------------------------------------------------------------------------- issue 11
def test_object_npz_says_what_it_is(dataset, tmp_path):
    import hashlib

    from articap import __version__
    from articap.pipelines.files.provenance import read_provenance

    obj = _calibrated_copy(dataset, tmp_path)
    use = dataset / "captures" / "sim" / "box_use.c3d"
    assert main(["object", str(obj), str(use), "--out", str(tmp_path / "o")]) == 0
    p = read_provenance(tmp_path / "o" / "object.npz")
    assert p["source_sha256"] == hashlib.sha256(use.read_bytes()).hexdigest()
    assert (p["rate"], p["first_frame"], p["frames"]) == (120.0, 1, 600)
    assert (p["entity"], p["articap_version"], p["source"]) == ("object:box", __version__, str(use))


def test_a_moved_marker_makes_the_calibration_stale(dataset, tmp_path, capsys):
    obj = _calibrated_copy(dataset, tmp_path)
    spec = json.loads((obj / "object.json").read_text())
    spec["markers"]["box_m2"]["position"][0] += 0.010                  # 10 mm along x
    (obj / "object.json").write_text(json.dumps(spec))
    capsys.readouterr()
    code = main(["object", str(obj), str(dataset / "captures" / "sim" / "box_use.c3d"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "stale, object.json changed since this calibration (box_m2 moved 10.0 mm)" in err and "articap calibrate" in err
    assert not (tmp_path / "o").exists()


def test_an_absent_object_marker_is_an_error_with_suggestions_unless_allowed(dataset, tmp_path, capsys):
    from articap.capture.formats import read_markers, write_markers

    obj = _calibrated_copy(dataset, tmp_path)
    s = read_markers(dataset / "captures" / "sim" / "box_use.c3d")
    labels = ["Box:" + lab.upper() if lab == "box_b3" else lab for lab in s.labels]      # case and a Vicon prefix
    write_markers(s.replace(labels=tuple(labels)), tmp_path / "renamed.c3d")
    capsys.readouterr()
    code = main(["object", str(obj), str(tmp_path / "renamed.c3d"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "markers of object box (object.json) absent from the capture: box_b3 (closest: Box:BOX_B3" in err
    assert "--allow-missing" in err and not (tmp_path / "o").exists()
    assert main(["object", str(obj), str(tmp_path / "renamed.c3d"), "--out", str(tmp_path / "o"), "--allow-missing"]) == 0


def test_the_same_trial_name_from_another_session_is_refused_by_digest(dataset, tmp_path, capsys):
    from articap.capture.formats import read_markers, write_markers

    obj = _calibrated_copy(dataset, tmp_path)
    use = dataset / "captures" / "sim" / "box_use.c3d"
    other = tmp_path / "session2" / "box_use.c3d"                       # same name, other bytes
    other.parent.mkdir()
    s = read_markers(use)
    write_markers(s.replace(positions=s.positions + 1e-4), other)
    out = tmp_path / "o"
    assert main(["object", str(obj), str(use), "--out", str(out)]) == 0
    before = (out / "object.npz").read_bytes()
    capsys.readouterr()
    assert main(["object", str(obj), str(other), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "object.npz: holds the solution of another capture" in err and "sha256" in err
    assert (out / "object.npz").read_bytes() == before


def test_another_objects_results_are_not_overwritten(dataset, tmp_path, capsys):
    import shutil

    obj = _calibrated_copy(dataset, tmp_path)
    use = dataset / "captures" / "sim" / "box_use.c3d"
    assert main(["object", str(obj), str(use), "--out", str(tmp_path / "o")]) == 0
    mug = tmp_path / "mug"
    shutil.copytree(obj, mug)
    spec = json.loads((mug / "object.json").read_text())
    spec["name"] = "mug"
    (mug / "object.json").write_text(json.dumps(spec))
    capsys.readouterr()
    assert main(["object", str(mug), str(use), "--out", str(tmp_path / "o")]) == 2
    assert "holds the results of object:box, not object:mug" in capsys.readouterr().err


def test_invalid_frames_are_printed_in_the_captures_numbers_with_rows(dataset, tmp_path, capsys):
    from articap.capture.formats import read_markers, write_markers

    obj = _calibrated_copy(dataset, tmp_path)
    s = read_markers(dataset / "captures" / "sim" / "box_use.c3d")
    vis = s.visible.copy()
    vis[40:50] = False                                                  # rows 40-49 see nothing
    write_markers(s.replace(visible=vis, first_frame=1001), tmp_path / "qtm.c3d")
    capsys.readouterr()
    assert main(["object", str(obj), str(tmp_path / "qtm.c3d"), "--out", str(tmp_path / "o"), "--per-frame"]) == 0
    assert "invalid frames: 1041-1050 (rows 40-49)" in capsys.readouterr().out
    # the sequence estimate bridges the 10 frames (83 ms, under --bridge-s) and says so; a shorter limit does not
    assert main(["object", str(obj), str(tmp_path / "qtm.c3d"), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "bridged frames" in out and "1041-1050 (rows 40-49)" in out and "invalid frames" not in out
    with np.load(tmp_path / "o" / "object.npz") as z:
        assert z["bridged"][40:50].all() and not z["valid"][40:50].any() and np.isfinite(z["uncertainty_mm"][40:50]).all()
        assert np.isfinite(z["trans"][40:50]).all() and np.isnan(z["uncertainty_mm"][:40]).all()
    rows = np.load(tmp_path / "o" / "qtm.object.npy")
    assert np.isfinite(rows[40:50]).all()                              # exported: object.npz flags them
    assert main(["object", str(obj), str(tmp_path / "qtm.c3d"), "--out", str(tmp_path / "o"), "--bridge-s", "0.05"]) == 0
    assert "invalid frames: 1041-1050 (rows 40-49)" in capsys.readouterr().out


def test_rate_30_resamples_the_arctic_rows_and_keeps_the_npz_at_the_capture_rate(dataset, tmp_path):
    obj = _calibrated_copy(dataset, tmp_path)
    use = dataset / "captures" / "sim" / "box_use.c3d"
    assert main(["object", str(obj), str(use), "--out", str(tmp_path / "a")]) == 0
    assert main(["object", str(obj), str(use), "--out", str(tmp_path / "b"), "--rate", "30"]) == 0
    full = np.load(tmp_path / "a" / "box_use.object.npy")
    low = np.load(tmp_path / "b" / "box_use.object.npy")
    assert full.shape == (600, 7) and low.shape == (150, 7) and low.dtype == np.float32
    both = np.isfinite(low).all(axis=1) & np.isfinite(full[::4]).all(axis=1)
    assert both.sum() > 140 and np.abs(low[both] - full[::4][both]).max() < 1e-5   # every 4th row exactly
    with np.load(tmp_path / "b" / "object.npz") as z:
        assert len(z["arti"]) == 600
    with pytest.raises(SystemExit) as e:                                 # argparse: usage, status 2
        main(["object", str(obj), str(use), "--out", str(tmp_path / "c"), "--rate", "0"])
    assert e.value.code == 2


def test_a_pose_only_object_solves_and_contact_says_it_needs_a_mesh(dataset, tmp_path, capsys):
    from articap.pipelines.files.sequence_folder import load_object_track, read_sequence

    obj = _calibrated_copy(dataset, tmp_path)
    spec = json.loads((obj / "object.json").read_text())
    spec["parts"] = {"base": None, "moving": None}
    (obj / "object.json").write_text(json.dumps(spec))
    use = dataset / "captures" / "sim" / "box_use.c3d"
    assert main(["calibrate", str(obj), str(dataset / "captures" / "sim" / "box_calib.c3d")]) == 0
    assert main(["object", str(obj), str(use), "--out", str(tmp_path / "o")]) == 0
    with np.load(tmp_path / "o" / "object.npz") as z:
        assert z["valid"].mean() > 0.9
    track = load_object_track(read_sequence(tmp_path / "o"))
    from articap.errors import LayoutError
    with pytest.raises(LayoutError, match="has no mesh for part base, moving; posing its vertices needs the part meshes"):
        track.vertices("base")
    capsys.readouterr()
    code = main(["object", str(obj), str(use), "--out", str(tmp_path / "o2"), "--truth",
                 str(dataset / "truth" / "sim" / "box_use.npz")])
    assert code == 2 and "--truth (vertex errors) needs the part meshes" in capsys.readouterr().err


def test_the_truth_path_in_the_help_is_one_synth_writes_and_object_scores_against(tmp_path, capsys):
    """`object --truth`'s help names a file of `articap synth`'s truth/ folder; given it, the object of that
    capture prints its errors against the truth."""
    import re

    from articap.pipelines.cli import build_parser
    from articap.pipelines.demo.dataset import write_dataset

    sub = next(a for a in build_parser()._actions if a.choices and isinstance(a.choices, dict))
    help_text = next(a.help for a in sub.choices["object"]._actions if "--truth" in a.option_strings)
    named = re.findall(r"truth/[^\s,;)]+\.npz", help_text)
    assert named, help_text
    ds = tmp_path / "ds"
    write_dataset(ds, seed=2, seconds=1.0, calib_seconds=4.0, rom_seconds=3.0, objects=("box",),
                  truth_contact=False)
    fill = {"<object>": "box", "<subject>": "s01", "<capture>": "box_calib"}
    for pattern in named:
        path = ds / re.sub(r"<[a-z]+>", lambda m: fill[m.group(0)], pattern)
        assert path.is_file(), (pattern, sorted(p.relative_to(ds).as_posix() for p in (ds / "truth").rglob("*")))
    truth = ds / re.sub(r"<[a-z]+>", lambda m: fill[m.group(0)], named[0])
    obj, capture = ds / "objects" / "box", ds / "captures" / "s01" / f"{truth.stem}.c3d"
    assert main(["calibrate", str(obj), str(capture)]) == 0
    capsys.readouterr()
    assert main(["object", str(obj), str(capture), "--out", str(tmp_path / "o"), "--truth", str(truth)]) == 0
    assert "against truth" in capsys.readouterr().out
