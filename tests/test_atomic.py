import os

import pytest

from articap.capture.formats.atomic import atomic_path, atomic_paths, write_text
from articap.errors import ArticapError


def test_output_folder_that_is_a_file_is_an_error_naming_it(tmp_path):
    (tmp_path / "out").write_text("a file, not a folder")
    with pytest.raises(ArticapError, match=r"out/result.txt: cannot write \(.*out is a file, not a folder\)"):
        write_text(tmp_path / "out" / "result.txt", "x")
    assert (tmp_path / "out").read_text() == "a file, not a folder"


def test_target_that_is_a_directory_is_an_error(tmp_path):
    (tmp_path / "calib.json").mkdir()
    with pytest.raises(ArticapError, match="calib.json: is a directory"):
        write_text(tmp_path / "calib.json", "{}")


def test_failed_write_leaves_neither_final_nor_temporary_file(tmp_path, monkeypatch):
    target = tmp_path / "object.npz"

    def full_disk(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(ArticapError, match="object.npz: cannot write .No space left on device"):
        write_text(target, "data")
    assert os.listdir(tmp_path) == []


def test_unwritable_folder_is_an_articap_error(tmp_path, monkeypatch):
    import tempfile

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path))
    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(ArticapError, match="cannot write .*Permission denied"):
        write_text(tmp_path / "x.json", "{}")


def test_files_written_together_appear_together_or_not_at_all(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npy"
    a.write_text("old a")
    with pytest.raises(RuntimeError):
        with atomic_paths(a, b) as (ta, tb):
            ta.write_text("new a")
            raise RuntimeError("the second file failed")
    assert a.read_text() == "old a" and not b.exists()
    assert sorted(os.listdir(tmp_path)) == ["a.npz"]      # no temporary left behind
    with atomic_paths(a, b) as (ta, tb):
        ta.write_text("new a")
        tb.write_text("new b")
    assert a.read_text() == "new a" and b.read_text() == "new b"


def test_error_inside_the_write_removes_the_temporary(tmp_path):
    with pytest.raises(ValueError):
        with atomic_path(tmp_path / "x.c3d") as tmp:
            tmp.write_bytes(b"half")
            raise ValueError("writer failed")
    assert os.listdir(tmp_path) == []
