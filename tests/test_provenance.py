"""articap.pipelines.files.provenance: the keys an npz carries, read back, and the one-capture-per-folder checks."""
import hashlib

import numpy as np
import pytest

from articap.capture.stream import MarkerStream
from articap.errors import ArticapError
from articap.pipelines.files.provenance import (
    capture_provenance,
    check_same_capture,
    check_same_entity,
    format_frames,
    read_provenance,
)


@pytest.fixture
def capture(tmp_path):
    path = tmp_path / "take.c3d"
    path.write_bytes(b"pretend capture bytes")
    return path, MarkerStream(np.zeros((40, 2, 3)), labels=("a", "b"), rate=100.0, first_frame=7)


def test_provenance_round_trips_through_an_npz(capture, tmp_path):
    path, stream = capture
    prov = capture_provenance(stream, path, entity="object:box")
    assert all(v.ndim == 0 for v in prov.values())                     # plain 0-d arrays: no pickles
    np.savez(tmp_path / "object.npz", arti=np.zeros(40), **prov)
    got = read_provenance(tmp_path / "object.npz")
    assert got == {"rate": 100.0, "first_frame": 7, "frames": 40, "source": str(path), "entity": "object:box",
                   "source_sha256": hashlib.sha256(b"pretend capture bytes").hexdigest(),
                   "articap_version": got["articap_version"]}
    assert read_provenance(tmp_path / "absent.npz") is None
    (tmp_path / "bad.npz").write_bytes(b"nope")
    assert read_provenance(tmp_path / "bad.npz") is None


def test_a_digest_mismatch_is_refused_and_a_match_passes(capture, tmp_path):
    path, stream = capture
    np.savez(tmp_path / "hands.npz", **capture_provenance(stream, path, entity="subject:s01"))
    same = capture_provenance(stream, path, entity="object:box")
    check_same_capture(tmp_path, same, stem="take")
    path.write_bytes(b"another session, same trial name")
    other = capture_provenance(stream, path, entity="object:box")
    with pytest.raises(ArticapError, match=r"hands.npz: holds the solution of another capture .* give take its own"):
        check_same_capture(tmp_path, other, stem="take")


def test_files_without_a_digest_are_compared_by_name(tmp_path):
    np.savez(tmp_path / "object.npz", capture=np.array("take_01"))
    check_same_capture(tmp_path, {}, stem="take_01")
    with pytest.raises(ArticapError, match="holds the solution of capture take_01; give take_02"):
        check_same_capture(tmp_path, {"source_sha256": np.array("ab" * 32)}, stem="take_02")


def test_another_entitys_results_are_refused(capture, tmp_path):
    path, stream = capture
    np.savez(tmp_path / "object.npz", **capture_provenance(stream, path, entity="object:box"))
    check_same_entity(tmp_path / "object.npz", "object:box")
    with pytest.raises(ArticapError, match="holds the results of object:box, not object:mug"):
        check_same_entity(tmp_path / "object.npz", "object:mug")


def test_format_frames_gives_the_captures_numbers_with_rows():
    mask = np.zeros(20, bool)
    mask[[0, 5, 6, 7, 19]] = True
    assert format_frames(mask, 1001) == "1001 (row 0), 1006-1008 (rows 5-7), 1020 (row 19)"
    assert format_frames(mask, 0, most=1) == "0 (row 0), ... (3 runs)"
