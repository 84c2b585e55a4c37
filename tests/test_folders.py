"""The one check of an output folder (articap.pipelines.files.folders.writable_folder), as the dataset runner
(which makes the folder) and the per-file verbs (which make nothing before their work is done) use it."""
import errno
import tempfile

import pytest

from articap.errors import ArticapError
from articap.pipelines.files.folders import writable_folder


@pytest.mark.parametrize("create", [True, False])
def test_a_file_in_the_way_is_one_line_naming_it(tmp_path, create):
    (tmp_path / "taken").write_text("x")
    for folder in (tmp_path / "taken", tmp_path / "taken" / "deeper" / "seq"):
        with pytest.raises(ArticapError) as e:
            writable_folder(folder, create=create)
        assert str(e.value) == f"{folder}: cannot write there ({tmp_path / 'taken'} is a file, not a folder)"


def test_only_the_runner_makes_the_folder_and_no_probe_is_left(tmp_path):
    assert writable_folder(tmp_path / "a" / "b", create=False) == tmp_path / "a" / "b"
    assert list(tmp_path.iterdir()) == []
    writable_folder(tmp_path / "a" / "b")
    assert (tmp_path / "a" / "b").is_dir() and list((tmp_path / "a" / "b").iterdir()) == []


@pytest.mark.parametrize("create", [True, False])
def test_a_read_only_mount_is_the_same_line_for_both(tmp_path, monkeypatch, create):
    (tmp_path / "seq").mkdir()

    def read_only(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(ArticapError) as e:
        writable_folder(tmp_path / "seq", create=create)
    assert str(e.value) == f"{tmp_path / 'seq'}: cannot write there (Read-only file system)"
