import json

import numpy as np
import pytest
import trimesh

from articap.errors import ArticapError
from articap.pipelines.files.project import load_object, save_object


def _write(folder, markers, parts=None):
    folder.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=(0.2, 0.1, 0.05)).export(folder / "bottom.obj")
    lid = trimesh.creation.box(extents=(0.2, 0.1, 0.01))
    lid.apply_translation((0, 0, 0.03))
    lid.export(folder / "top.obj")
    spec = {"name": "box", "parts": parts or {"base": "bottom.obj", "moving": "top.obj"}, "markers": markers}
    (folder / "object.json").write_text(json.dumps(spec))
    return folder


GOOD = {
    "b1": {"part": "base", "position": [0.1, 0.05, 0.0]}, "b2": {"part": "base", "position": [-0.1, 0.05, 0.0]},
    "b3": {"part": "base", "position": [0.0, -0.05, 0.02]},
    "m1": {"part": "moving", "position": [0.1, 0.05, 0.035]}, "m2": {"part": "moving", "position": [-0.1, 0.0, 0.035]},
    "m3": {"part": "moving", "position": [0.0, -0.05, 0.035]},
}


def test_object_json_loads_and_round_trips(tmp_path):
    obj = load_object(_write(tmp_path / "box", GOOD))
    assert obj.labels_of("moving") == ["m1", "m2", "m3"] and not obj.is_rigid
    save_object(obj, tmp_path / "copy")
    back = load_object(tmp_path / "copy")
    np.testing.assert_allclose(back.marker_positions, obj.marker_positions)
    assert back.mesh_files == obj.mesh_files


def test_part_with_two_markers_is_an_error(tmp_path):
    bad = {k: v for k, v in GOOD.items() if k != "m3"}
    with pytest.raises(ArticapError, match="part moving has 2 markers"):
        load_object(_write(tmp_path / "box", bad))


def test_collinear_markers_are_an_error(tmp_path):
    bad = dict(GOOD, b3={"part": "base", "position": [0.0, 0.05, 0.0]})
    with pytest.raises(ArticapError, match="collinear"):
        load_object(_write(tmp_path / "box", bad))


def test_marker_far_from_its_part_warns(tmp_path):
    far = dict(GOOD, m2={"part": "moving", "position": [-0.1, 0.0, 0.09]})
    with pytest.warns(UserWarning, match=r"\['m2'\].*2 cm"):
        load_object(_write(tmp_path / "box", far))


def test_missing_mesh_unknown_part_and_duplicate_labels_are_errors(tmp_path):
    folder = _write(tmp_path / "box", GOOD)
    (folder / "top.obj").unlink()
    with pytest.raises(ArticapError, match="top.obj"):
        load_object(folder)
    folder = _write(tmp_path / "b2", GOOD, parts={"base": "bottom.obj", "lid": "top.obj"})
    with pytest.raises(ArticapError, match="parts must be"):
        load_object(folder)
    folder = _write(tmp_path / "b3", GOOD)
    text = (folder / "object.json").read_text().replace('"b2"', '"b1"')
    (folder / "object.json").write_text(text)
    with pytest.raises(ArticapError, match="duplicate"):
        load_object(folder)
    with pytest.raises(ArticapError, match="no object description"):
        load_object(tmp_path / "nowhere")


def test_rigid_object_has_only_a_base(tmp_path):
    base_only = {k: v for k, v in GOOD.items() if v["part"] == "base"}
    obj = load_object(_write(tmp_path / "crate", base_only, parts={"base": "bottom.obj"}))
    assert obj.is_rigid and obj.part_mask("moving").sum() == 0


def test_non_numeric_position_names_the_marker(tmp_path):
    bad = {**GOOD, "b1": {"part": "base", "position": ["a", "b", "c"]}}
    with pytest.raises(ArticapError, match="marker b1 needs a finite 3D position"):
        load_object(_write(tmp_path / "box", bad))


def test_mesh_entry_not_a_file_name_or_not_a_file_is_an_error(tmp_path):
    folder = _write(tmp_path / "box", GOOD, parts={"base": "bottom.obj", "moving": 3})
    with pytest.raises(ArticapError, match="part moving must name its mesh file .* or be null"):
        load_object(folder)
    folder = _write(tmp_path / "b1", GOOD, parts={"base": "bottom.obj", "moving": None})   # null: pose only
    assert len(load_object(folder).meshes["moving"].faces) == 0
    folder = _write(tmp_path / "b2", GOOD)
    (folder / "top.obj").unlink()
    (folder / "top.obj").mkdir()
    with pytest.raises(ArticapError, match="top.obj: the moving mesh file named in object.json is not a file"):
        load_object(folder)


def test_unreadable_object_json_is_an_error_not_a_traceback(tmp_path):
    (tmp_path / "box").mkdir()
    (tmp_path / "box" / "object.json").mkdir()             # a directory where the file should be
    with pytest.raises(ArticapError, match="object.json: cannot read"):
        load_object(tmp_path / "box")
    (tmp_path / "plain").write_text("not a folder")
    with pytest.raises(ArticapError, match="cannot read"):
        load_object(tmp_path / "plain")


def test_part_that_is_not_a_string_names_the_marker(tmp_path):
    bad = {**GOOD, "m2": {"part": ["moving"], "position": [-0.1, 0.0, 0.035]}}
    with pytest.raises(ArticapError, match="marker m2 must name a part"):
        load_object(_write(tmp_path / "box", bad))


def test_a_damaged_mesh_file_is_an_error_naming_it(tmp_path):
    folder = _write(tmp_path / "box", GOOD, parts={"base": "bottom.obj", "moving": "top.ply"})
    (folder / "top.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 8\nend_header\n\x01\x02")
    with pytest.raises(ArticapError, match=r"top\.ply: cannot load the moving mesh"):
        load_object(folder)


def test_object_json_and_the_layout_loader_read_the_markers_alike(tmp_path):
    from articap.capture.layout import load_layout

    folder = _write(tmp_path / "box", GOOD)
    obj, lay = load_object(folder), load_layout(folder)
    assert lay.labels == obj.marker_labels
    assert tuple(e.part for e in lay.entries) == obj.marker_parts
    np.testing.assert_array_equal(lay.positions("object:box"), obj.marker_positions)
    bad = {**GOOD, "m2": "moving"}        # the same message from both readers
    folder = _write(tmp_path / "b2", bad)
    for read in (load_object, load_layout):
        with pytest.raises(ArticapError, match="marker m2 must be an object with 'part' and 'position'"):
            read(folder)


def test_duplicate_key_hook_names_the_repeated_keys_in_order():
    from articap.capture.layout import DuplicateKeyError, unique_keys

    assert json.loads('{"a": 1, "b": {"c": 2}}', object_pairs_hook=unique_keys) == {"a": 1, "b": {"c": 2}}
    with pytest.raises(DuplicateKeyError) as e:
        json.loads('{"z": 1, "y": 2, "z": 3, "y": 4, "z": 5}', object_pairs_hook=unique_keys)
    assert e.value.keys == ["z", "y"] and "key 'z' appears twice" in str(e.value)
