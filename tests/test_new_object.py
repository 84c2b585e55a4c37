"""articap new-object: object.json from a simulated static capture, against the simulator's true markers (mm)."""
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from articap.calib.new_object import base_frame, static_pose
from articap.capture.formats import write_markers
from articap.errors import CalibrationError
from articap.pipelines.cli import main
from articap.pipelines.files.project import load_object, save_object
from articap.sim.captures import simulate_object_capture
from articap.sim.objects import procedural_objects


@pytest.fixture(scope="module")
def scissors(tmp_path_factory):
    """A 1 s static capture (0.3 mm noise) of the scissors at articulation 0, and its true object folder."""
    sim = procedural_objects()["scissors"]
    root = tmp_path_factory.mktemp("static")
    T = 120
    rot = np.tile(Rotation.random(random_state=2).as_rotvec(), (T, 1))
    stream, _ = simulate_object_capture(sim, np.zeros(T), rot, np.tile([0.2, 0.1, 0.9], (T, 1)), 120.0,
                                        np.random.default_rng(1), gap_fraction=0.0)
    write_markers(stream, root / "static.c3d")
    save_object(sim.object, root / "truth")
    return sim.object, root


def _markers(folder, labels):
    spec = json.loads((folder / "object.json").read_text())
    return np.array([spec["markers"][s]["position"] for s in labels]), spec


def test_without_meshes_the_markers_are_the_truth_in_the_base_markers_frame(scissors, tmp_path, capsys):
    obj, root = scissors
    assert main(["new-object", str(tmp_path / "new"), str(root / "static.c3d"), "--base", *obj.labels_of("base"),
                 "--moving", *obj.labels_of("moving")]) == 0
    got, spec = _markers(tmp_path / "new", obj.marker_labels)
    R, t = base_frame(obj.marker_positions[obj.part_mask("base")])     # the documented frame, from the truth
    err_mm = np.linalg.norm(got - (obj.marker_positions @ R.T + t), axis=1) * 1000
    assert err_mm.max() < 0.5                                          # 0.3 mm noise, median of 11 rows
    assert spec["parts"] == {"base": None, "moving": None}
    assert np.allclose(got[: 4].mean(axis=0), 0, atol=1e-12)           # origin: the base markers' mean
    assert got[0, 1] == pytest.approx(0, abs=1e-12) and got[0, 0] > 0  # x towards the first base marker
    assert "frame 14 (row 13)" in capsys.readouterr().out
    again = load_object(tmp_path / "new")                              # a pose-only object loads
    assert again.meshes["base"].faces.shape[0] == 0 and not again.is_rigid


def test_with_meshes_the_markers_are_registered_to_the_truth(scissors, tmp_path, capsys):
    obj, root = scissors
    assert main(["new-object", str(tmp_path / "new"), str(root / "static.c3d"), "--base", *obj.labels_of("base"),
                 "--moving", *obj.labels_of("moving"), "--mesh", str(root / "truth" / "base.obj"),
                 str(root / "truth" / "moving.obj")]) == 0
    out = capsys.readouterr().out
    got, spec = _markers(tmp_path / "new", obj.marker_labels)
    err_mm = np.linalg.norm(got - obj.marker_positions, axis=1) * 1000
    assert err_mm.max() < 0.5                                          # measured 0.20 mm
    rms = float(out.split("mesh fit RMS ")[1].split(" mm")[0])
    assert rms < 0.2                                                   # 0.3 mm noise; measured 0.05 mm
    assert spec["parts"] == {"base": "base.obj", "moving": "moving.obj"}
    assert (tmp_path / "new" / "base.obj").read_bytes() == (root / "truth" / "base.obj").read_bytes()


def test_a_mesh_fit_over_the_threshold_is_refused_and_nothing_written(scissors, tmp_path, capsys):
    obj, root = scissors
    mm = obj.meshes["base"].copy()
    mm.apply_scale(1000.0)                    # a scan exported in millimetres
    mm.export(tmp_path / "base_mm.obj")
    code = main(["new-object", str(tmp_path / "new"), str(root / "static.c3d"), "--base", *obj.labels_of("base"),
                 "--mesh", str(tmp_path / "base_mm.obj")])
    err = capsys.readouterr().err
    assert code == 2 and "over --max-fit-mm 1" in err and err.count("\n") == 1
    assert not (tmp_path / "new").exists()


def test_an_absent_label_names_it_with_the_closest_capture_labels(scissors, tmp_path, capsys):
    obj, root = scissors
    code = main(["new-object", str(tmp_path / "new"), str(root / "static.c3d"),
                 "--base", "SCISSORS_B1", *obj.labels_of("base")[1:]])
    err = capsys.readouterr().err
    assert code == 2 and "SCISSORS_B1 (closest: scissors_b1" in err and err.count("\n") == 1
    assert not (tmp_path / "new").exists()


def test_an_existing_object_json_needs_force(scissors, tmp_path, capsys):
    obj, root = scissors
    args = ["new-object", str(tmp_path), str(root / "static.c3d"), "--base", *obj.labels_of("base")]
    assert main(args) == 0
    assert main(args) == 2 and "add --force" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0


def test_static_pose_refuses_a_moving_window_naming_frame_and_marker():
    x = np.zeros((30, 3, 3))
    x[:, 1, 0] = np.linspace(0, 0.03, 30)          # marker b moves 1 mm per row
    with pytest.raises(CalibrationError, match=r"frame 115 \(row 15\): marker b moves 5.2 mm"):
        static_pose(x, row=15, labels=["a", "b", "c"], where="cap", first_frame=100)
    x[:, 1, 0] = 0.0
    x[3:8, 2] = np.nan
    pos, row = static_pose(x + np.arange(3)[None, :, None], labels=["a", "b", "c"])
    assert row >= 13 and np.allclose(pos[:, 0], [0, 1, 2])   # the stillest window seeing every marker
