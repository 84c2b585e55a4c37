"""`articap import-arctic`: ARCTIC's object.npy / mano.npy -> a solved-sequence folder. Round trips (articap's
exporters then the importer give back the same meshes to 1e-6 m) on simulated data always and on ARCTIC's
released sequences when ../shared/data is present; bad input is one line, exit 2, nothing written."""
import json
import shutil

import numpy as np
import pytest
from conftest import calibrated_box, hands_capture, shared_data

from articap.errors import ArticapError
from articap.pipelines.cli import main
from articap.pipelines.files.sequence_folder import load_hand_tracks, load_object_track, read_sequence

TOL = 1e-6   # metres


@pytest.fixture(scope="module")
def sim_object(tmp_path_factory):
    """A calibrated simulated box (its ARCTIC transform is not the identity) and `articap object`'s output."""
    folder = tmp_path_factory.mktemp("ds")
    obj = calibrated_box(folder, seed=4, seconds=2.0)
    out = folder / "out"
    assert main(["object", str(obj), str(folder / "captures" / "sim" / "box_use.c3d"), "--out", str(out)]) == 0
    return {"object": obj, "out": out, "npy": out / "box_use.object.npy"}


@pytest.fixture(scope="module")
def sim_hands(tmp_path_factory):
    root = tmp_path_factory.mktemp("hands")
    subject, capture = hands_capture(root, ("left", "right"), 48, np.random.default_rng(8), "grasp_01")
    out = root / "out"
    assert main(["hands", str(subject), str(capture), "--out", str(out)]) == 0
    return {"subject": subject, "out": out, "npy": out / "grasp_01.mano.npy"}


def _object_vertices(folder):
    track = load_object_track(read_sequence(folder))
    return track, {part: track.vertices(part) for part in track.obj.meshes}


def test_sim_object_export_then_import_gives_the_same_meshes(sim_object, tmp_path, capsys):
    out = tmp_path / "imp"
    assert main(["import-arctic", str(sim_object["npy"]), "--object", str(sim_object["object"]), "--out", str(out)]) == 0
    said = capsys.readouterr()
    assert "wrote" in said.out and "open hand" not in said.err    # no hand, no open-hand warning
    s = read_sequence(out)
    assert s.name == "box_use" and s.rate == 30.0 and s.hands_npz is None and s.subject_dir is None
    cal = load_object_track(s).calib
    assert np.abs(cal.arctic_rotation - np.eye(3)).max() > 0.01        # a real transform is undone
    mine, theirs = _object_vertices(out)[1], _object_vertices(sim_object["out"])[1]
    for part in ("base", "moving"):
        assert np.array_equal(np.isnan(mine[part]), np.isnan(theirs[part]))
        assert np.nanmax(np.abs(mine[part] - theirs[part])) < TOL


def test_sim_hands_export_then_import_gives_the_same_meshes(sim_hands, tmp_path):
    out = tmp_path / "imp"
    assert main(["import-arctic", str(sim_hands["npy"]), "--subject", str(sim_hands["subject"]), "--out", str(out)]) == 0
    s = read_sequence(out)
    assert s.object_npz is None and s.subject_dir == sim_hands["subject"] and s.frames == 48
    mine, theirs = load_hand_tracks(s), load_hand_tracks(read_sequence(sim_hands["out"]))
    assert set(mine) == set(theirs) == {"left", "right"}
    with np.load(out / "hands.npz") as a, np.load(sim_hands["out"] / "hands.npz") as b:
        for side in mine:
            assert np.nanmax(np.abs(mine[side].vertices() - theirs[side].vertices())) < TOL
            assert np.nanmax(np.abs(a[f"{side}_joints"] - b[f"{side}_joints"])) < TOL
            assert np.nanmax(np.abs(a[f"{side}_fitting_err"] - b[f"{side}_fitting_err"])) < 1e-9   # mm -> m back


def test_hands_posed_on_the_open_hand_say_so_in_one_warning(sim_hands, tmp_path, capsys):
    """ARCTIC's MANO parameters on the open hand give other hands than MANO's: one line says so and what to give."""
    capsys.readouterr()
    out = tmp_path / "imp"
    assert main(["import-arctic", str(sim_hands["npy"]), "--subject", str(sim_hands["subject"]), "--out", str(out)]) == 0
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"warning: {sim_hands['npy']}: posed on articap's open hand (left and right")
    assert "not MANO's hands" in lines[0] and f"give a MANO model in {sim_hands['subject']}/subject.json" in lines[0]


def test_nan_rows_become_invalid_frames(sim_object, tmp_path):
    rows = np.load(sim_object["npy"])
    rows[3] = np.nan
    path = tmp_path / "take.object.npy"
    np.save(path, rows)
    out = tmp_path / "imp"
    assert main(["import-arctic", str(path), "--object", str(sim_object["object"]), "--out", str(out)]) == 0
    track, verts = _object_vertices(out)
    assert not track.valid[3] and np.isnan(verts["moving"][3]).all()
    with np.load(out / "object.npz") as z:
        assert not z["valid"][3] and np.isnan(z["rot"][3]).all() and z["valid"].sum() == np.isfinite(rows).all(1).sum()


def _bad(argv, capsys, out, message):
    code = main(["import-arctic", *argv, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert message in err and err.count("\n") == 1, err
    assert not out.exists()


def test_truncated_files_are_one_line_errors_and_nothing_is_written(sim_object, sim_hands, tmp_path, capsys):
    for src, flag, folder in ((sim_object["npy"], "--object", sim_object["object"]),
                              (sim_hands["npy"], "--subject", sim_hands["subject"])):
        data = src.read_bytes()
        for cut in (40, len(data) // 2, len(data) - 3):
            bad = tmp_path / src.name
            bad.write_bytes(data[:cut])
            _bad([str(bad), flag, str(folder)], capsys, tmp_path / "out", src.name)


def test_frame_counts_must_match_and_folders_must_exist(sim_object, sim_hands, tmp_path, capsys):
    d = np.load(sim_hands["npy"], allow_pickle=True).item()
    rows = np.load(sim_object["npy"])[: len(d["right"]["rot"]) + 1]
    obj_npy = tmp_path / "grasp_01.object.npy"
    np.save(obj_npy, rows)
    common = ["--object", str(sim_object["object"]), "--subject", str(sim_hands["subject"])]
    _bad([str(obj_npy), str(sim_hands["npy"]), *common], capsys, tmp_path / "out", "they are not the same sequence")
    _bad([str(obj_npy), "--object", str(tmp_path / "nowhere")], capsys, tmp_path / "out",
         "the --object folder does not exist")
    _bad([str(obj_npy)], capsys, tmp_path / "out", "--object OBJECT_DIR is needed")
    _bad([str(sim_hands["npy"])], capsys, tmp_path / "out", "--subject SUBJECT_DIR is needed")
    other = tmp_path / "take.npy"
    np.save(other, rows)
    _bad([str(other), *common], capsys, tmp_path / "out", "cannot tell")
    _bad([str(obj_npy), str(obj_npy), *common], capsys, tmp_path / "out", "a second object.npy")


def test_a_folder_of_another_capture_is_refused(sim_object, tmp_path, capsys):
    out = tmp_path / "o"
    shutil.copytree(sim_object["out"], out)
    rows = np.load(sim_object["npy"])
    path = tmp_path / "other.object.npy"
    np.save(path, rows)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code = main(["import-arctic", str(path), "--object", str(sim_object["object"]), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "box_use" in err and err.count("\n") == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# -- ARCTIC's released data -----------------------------------------------------------------------

def _arctic_object(tmp_path, name):
    src = shared_data("arctic", "objects", name)
    folder = tmp_path / "objects" / name
    folder.mkdir(parents=True)
    for part in ("top", "bottom"):
        shutil.copyfile(src / f"{part}.obj", folder / f"{part}.obj")
    # ARCTIC's code articulates "top" about the origin along -z: a declared axis, no markers, no calib.json
    (folder / "object.json").write_text(json.dumps({
        "name": name, "parts": {"base": "bottom.obj", "moving": "top.obj"},
        "axis": {"point": [0, 0, 0], "direction": [0, 0, -1]}}))
    return folder


@pytest.mark.parametrize("sequence", ["box_use_01", "box_grab_01", "laptop_use_01"])
def test_arctic_sequences_import_and_round_trip(sequence, tmp_path):
    import trimesh

    from articap.capture.formats.arctic import arctic_rows, pose_arctic
    from articap.solvers.hand_fit import HandFit
    from articap.solvers.hand_models import load_hand_model
    from articap.solvers.lbs import forward

    seqs = shared_data("arctic", "sequences", "s1")
    obj_npy, mano_npy = seqs / f"{sequence}.object.npy", seqs / f"{sequence}.mano.npy"
    if not obj_npy.exists():
        pytest.skip(f"real data not available: {obj_npy}")
    obj_dir = _arctic_object(tmp_path, sequence.split("_")[0])
    subject = tmp_path / "subjects" / "s1"
    subject.mkdir(parents=True)
    (subject / "subject.json").write_text('{"model": "open"}')   # MANO is licensed apart: the open hand stands in
    out = tmp_path / "out"
    args = ["--object", str(obj_dir), "--subject", str(subject)]
    assert main(["import-arctic", str(obj_npy), str(mano_npy), *args, "--out", str(out)]) == 0
    s = read_sequence(out)
    rows = np.load(obj_npy).astype(np.float64)
    assert s.frames == len(rows) and s.rate == 30.0 and s.hand_model == "subject"

    # the object posed as ARCTIC's code poses it (common/object_tensors.py), to 1e-6 m
    track, verts = _object_vertices(out)
    assert np.array_equal(track.calib.arctic_rotation, np.eye(3))
    for part, arctic_part in (("base", "bottom"), ("moving", "top")):
        v = trimesh.load(obj_dir / f"{arctic_part}.obj", process=False).vertices
        assert np.nanmax(np.abs(verts[part] - pose_arctic(rows, v, arctic_part))) < TOL
    # the hands posed by the subject's model with flat_hand_mean=False
    d = np.load(mano_npy, allow_pickle=True).item()
    hands = load_hand_tracks(s)
    for side, h in hands.items():
        m = load_hand_model("open", side, flat_hand_mean=False)
        ref = forward(m, np.concatenate([d[side]["rot"], d[side]["pose"]], 1), d[side]["shape"], d[side]["trans"])
        assert np.abs(h.vertices() - ref.vertices).max() < TOL

    # export with articap's writers (arctic_rows, HandFit.to_arctic), import again: the same meshes
    rt = tmp_path / "rt"
    rt.mkdir()
    np.save(rt / f"{sequence}.object.npy", arctic_rows(track, track.calib))
    exported = {}
    for side, h in hands.items():
        T = len(h.valid)
        fit = HandFit(side, h.rot, h.pose, h.trans, h.shape, h.joints(), h.valid, np.asarray(d[side]["fitting_err"], float) / 1000.0,
                      np.zeros(T, int), np.zeros((T, 0, 3)))
        exported[side] = fit.to_arctic()
    np.save(rt / f"{sequence}.mano.npy", np.array(exported, dtype=object), allow_pickle=True)
    out2 = tmp_path / "out2"
    assert main(["import-arctic", str(rt / f"{sequence}.object.npy"), str(rt / f"{sequence}.mano.npy"), *args,
                 "--out", str(out2)]) == 0
    for part, v in _object_vertices(out2)[1].items():
        assert np.nanmax(np.abs(v - verts[part])) < TOL
    for side, h in load_hand_tracks(read_sequence(out2)).items():
        assert np.abs(h.vertices() - hands[side].vertices()).max() < TOL


def test_a_mano_subject_under_other_names_records_the_left_fix_and_readers_pose_with_it(tmp_path, capsys):
    """subject.json names lh.npz (its basis already mirrored) and rh.npz: the left hand is compared with rh.npz
    (not flipped), sequence.json records it, and contact's reader poses the left hand with the record; an older
    folder without the record is decided again the same way."""
    from test_model_files import FLIP, _save_npz, fake_mano_arrays

    from articap.solvers.hand_models import load_hand_model
    from articap.solvers.lbs import forward

    rng = np.random.default_rng(21)
    left_a = fake_mano_arrays(np.random.default_rng(1), side="left")
    left_a["shapedirs"] = left_a["shapedirs"] * FLIP[None, :, None]
    lh = _save_npz(tmp_path / "models" / "lh.npz", left_a)
    rh = _save_npz(tmp_path / "models" / "rh.npz", fake_mano_arrays(rng))
    subject = tmp_path / "subject"
    subject.mkdir()
    (subject / "subject.json").write_text(json.dumps({"model": {"left": str(lh), "right": str(rh)}}))
    T = 6
    hands = {s: {"rot": rng.normal(scale=0.3, size=(T, 3)), "pose": rng.normal(scale=0.2, size=(T, 45)),
                 "trans": rng.normal(scale=0.1, size=(T, 3)), "shape": 2.0 * rng.normal(size=10),
                 "fitting_err": np.ones(T)} for s in ("left", "right")}
    npy = tmp_path / "grasp_01.mano.npy"
    np.save(npy, np.array(hands, dtype=object), allow_pickle=True)
    out = tmp_path / "out"
    assert main(["import-arctic", str(npy), "--subject", str(subject), "--out", str(out)]) == 0
    said = capsys.readouterr()
    assert f"shapedirs x rows kept (compared with {rh})" in said.out
    assert "open hand" not in said.err    # MANO models: nothing to warn about
    spec = json.loads((out / "sequence.json").read_text())
    assert spec["left_shapedirs_fix"] == {"applied": False, "why": f"compared with {rh}"}
    h = hands["left"]
    pose = np.concatenate([h["rot"], h["pose"]], 1)
    right_basis = forward(load_hand_model({"left": str(lh)}, "left", flat_hand_mean=False, fix_left_shapedirs=False),
                          pose, h["shape"], h["trans"]).joints
    flipped = forward(load_hand_model({"left": str(lh)}, "left", flat_hand_mean=False, fix_left_shapedirs=True),
                      pose, h["shape"], h["trans"]).joints
    assert np.abs(flipped - right_basis).max() > 0.020    # what ignoring rh.npz did: tens of mm
    with np.load(out / "hands.npz") as z:
        assert np.abs(z["left_joints"] - right_basis).max() < 1e-9   # the file's own basis, to 1e-6 mm
    assert np.abs(load_hand_tracks(read_sequence(out))["left"].joints() - right_basis).max() < 1e-9
    # an older folder (no record): decided again, by the same comparison
    del spec["left_shapedirs_fix"]
    (out / "sequence.json").write_text(json.dumps(spec))
    s = read_sequence(out)
    assert s.left_shapedirs_fix is None
    assert np.abs(load_hand_tracks(s)["left"].joints() - right_basis).max() < 1e-9
    # the record wins over a later subject.json edit (the hands were imported with it), until imported again
    spec["left_shapedirs_fix"] = {"applied": False, "why": f"compared with {rh}"}
    (out / "sequence.json").write_text(json.dumps(spec))
    (subject / "subject.json").write_text(json.dumps({"model": {"left": str(lh), "right": str(rh)},
                                                      "fix_left_shapedirs": True}))
    assert np.abs(load_hand_tracks(read_sequence(out))["left"].joints() - right_basis).max() < 1e-9
    assert main(["import-arctic", str(npy), "--subject", str(subject), "--out", str(out)]) == 0
    assert json.loads((out / "sequence.json").read_text())["left_shapedirs_fix"] == {"applied": True, "why": "override"}
    assert np.abs(load_hand_tracks(read_sequence(out))["left"].joints() - flipped).max() < 1e-9
    spec["left_shapedirs_fix"] = {"applied": "no"}
    (out / "sequence.json").write_text(json.dumps(spec))
    with pytest.raises(ArticapError, match="sequence.json: 'left_shapedirs_fix' must be"):
        read_sequence(out)


def test_the_operation_takes_loaded_numbers_writes_nothing_and_gives_what_the_command_writes(sim_object, sim_hands,
                                                                                            tmp_path, capsys):
    """operations.import_arctic takes ARCTIC's numbers loaded and returns the folder's arrays; the command reads
    and writes (issue 18 item 1). Its arrays are those the command's npz files hold, bit for bit."""
    import os
    import warnings

    from articap.capture.formats.arctic import read_mano, read_object_rows
    from articap.pipelines.files.project import load_calibration, load_object, read_subject_model
    from articap.pipelines.operations.import_arctic import import_arctic

    obj = load_object(sim_object["object"])
    rows, mano = read_object_rows(sim_object["npy"]), read_mano(sim_hands["npy"])
    model = read_subject_model(sim_hands["subject"])
    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = {"object": import_arctic("box_use", rows=rows, obj=obj,
                                           calibration=load_calibration(sim_object["object"], obj)),
                   "hands": import_arctic("grasp_01", mano=mano, model=model)}
    finally:
        os.chdir(here)
    assert list(tmp_path.iterdir()) == []                                  # nothing written
    assert any("posed on articap's open hand" in str(w.message) for w in caught)   # the verb's warning
    for what, npy, flag, folder in (("object", sim_object["npy"], "--object", sim_object["object"]),
                                    ("hands", sim_hands["npy"], "--subject", sim_hands["subject"])):
        out = tmp_path / what
        assert main(["import-arctic", str(npy), flag, str(folder), "--out", str(out)]) == 0
        arrays = got[what][what]
        assert got[what]["frames"] == len(next(v for v in arrays.values() if np.ndim(v)))
        with np.load(out / f"{what}.npz") as z:
            assert set(z.files) == set(arrays)
            for k, v in arrays.items():
                assert z[k].dtype == np.asarray(v).dtype and z[k].tobytes() == np.asarray(v).tobytes(), (what, k)
    capsys.readouterr()
