"""manifest.json on its own: what makes a stage current, the digests it remembers, a damaged file."""
import json
import os

from articap.pipelines.runner.manifest import Manifest, files_digest


def _stage(folder, name="a.npz", text=b"one"):
    out = folder / name
    out.write_bytes(text)
    m = Manifest(folder, "s01/take")
    m.record("object", {"markers": "abc"}, {"outlier_mm": 3.0}, 1.5, {"valid": 10}, [out], warnings=["w1"])
    return m, out


def test_a_recorded_stage_is_current_until_an_input_a_setting_or_an_output_changes(tmp_path):
    m, out = _stage(tmp_path)
    assert m.current("object", {"markers": "abc"}, {"outlier_mm": 3.0})
    assert not m.current("object", {"markers": "abd"}, {"outlier_mm": 3.0})       # another input
    assert not m.current("object", {"markers": "abc"}, {"outlier_mm": 2.0})       # another setting
    assert not m.current("clean", {"markers": "abc"}, {"outlier_mm": 3.0})        # never ran
    out.write_bytes(b"two")                                                          # its output replaced
    assert not Manifest(tmp_path, "s01/take").current("object", {"markers": "abc"}, {"outlier_mm": 3.0})
    out.unlink()                                                                     # or gone
    assert not Manifest(tmp_path, "s01/take").current("object", {"markers": "abc"}, {"outlier_mm": 3.0})


def test_it_is_read_back_with_its_warnings_and_another_version_is_not_current(tmp_path):
    _stage(tmp_path)
    again = Manifest(tmp_path, "s01/take")
    assert again.warnings() == [("object", "w1")]
    assert again.stages["object"]["outputs"] == {"a.npz": again.digest(tmp_path / "a.npz")}
    data = json.loads((tmp_path / "manifest.json").read_text())
    data["stages"]["object"]["version"] = "0.0.0-old"
    (tmp_path / "manifest.json").write_text(json.dumps(data))
    assert not Manifest(tmp_path, "s01/take").current("object", {"markers": "abc"}, {"outlier_mm": 3.0})


def test_a_damaged_manifest_reruns_everything_and_dropping_a_stage_saves(tmp_path):
    (tmp_path / "manifest.json").write_text("{not json")
    assert Manifest(tmp_path, "k").stages == {}
    m, _ = _stage(tmp_path)
    m.drop("object")
    assert json.loads((tmp_path / "manifest.json").read_text())["stages"] == {}


def test_digests_are_by_content_and_remembered_by_size_and_time(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.write_bytes(b"same")
    b.write_bytes(b"same")
    m = Manifest(tmp_path, "k")
    assert m.digest(a) == m.digest(b)                   # a copy is the same file
    os.utime(a, ns=(10**18, 10**18))
    assert m.digest(a) == m.digest(b)                   # a touched file is not a changed one
    assert files_digest([a, b]) != files_digest([a])
