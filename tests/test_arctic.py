"""ARCTIC mocap .npy reader: dict of entities -> one MarkerStream in metres; bad files."""
import numpy as np
import pytest

from articap.capture import read_markers
from articap.capture.formats.arctic import ARCTIC_MOCAP_RATE, read_arctic_npy
from articap.errors import CaptureFormatError, MarkerDataError


def arctic_dict(rng, T=50):
    sub = rng.normal(scale=300.0, size=(T, 4, 3)).astype(np.float32)   # mm, float32 like the release
    obj = rng.normal(scale=300.0, size=(T, 3, 3))
    sub[5, 1] = np.nan                     # unseen as NaN
    obj[7, 2] = 0.0                        # unseen as an exported 0,0,0
    return {"subject": {"labels": ["RTHUMB", "RINDEX", "LTHUMB", "LINDEX"], "points": sub},
            "object": {"labels": np.array(["box1", "box2", "box3"]), "points": obj}}


def save(path, obj):
    np.save(path, obj, allow_pickle=True)
    return path


def test_entities_become_one_stream_in_metres(tmp_path, rng):
    d = arctic_dict(rng)
    s = read_arctic_npy(save(tmp_path / "s01_box_use_01.npy", d))
    assert s.labels == ("RTHUMB", "RINDEX", "LTHUMB", "LINDEX", "box1", "box2", "box3")
    assert s.rate == ARCTIC_MOCAP_RATE == 30.0 and s.n_frames == 50
    expect = np.concatenate([d["subject"]["points"].astype(np.float64), d["object"]["points"]], axis=1) / 1000
    seen = s.visible
    assert not seen[5, 1] and not seen[7, 6] and seen.sum() == seen.size - 2
    np.testing.assert_array_equal(s.positions[seen], expect[seen])   # exact: mm / 1000 in float64
    assert np.isnan(s.positions[5, 1]).all() and np.isnan(s.positions[7, 6]).all()
    assert s.meta["entities"] == {"subject": ["RTHUMB", "RINDEX", "LTHUMB", "LINDEX"],
                                  "object": ["box1", "box2", "box3"]}
    assert s.meta["zero_points_as_missing"] == 1
    assert read_markers(tmp_path / "s01_box_use_01.npy", rate=120.0).rate == 120.0


def test_labels_shared_between_entities_are_qualified(tmp_path, rng):
    d = arctic_dict(rng)
    d["object"]["labels"] = ["RTHUMB", "b2", "b3"]
    s = read_arctic_npy(save(tmp_path / "a.npy", d))
    assert s.labels[:2] == ("subject:RTHUMB", "subject:RINDEX") and s.labels[4] == "object:RTHUMB"
    assert s.meta["entities"]["object"] == ["RTHUMB", "b2", "b3"]


class Exploit:
    def __reduce__(self):
        return (open, ("/tmp/articap_pwned", "w"))


@pytest.mark.parametrize("content, error, pattern", [
    (np.array([1, "x"], dtype=object), CaptureFormatError, r"pickled ndarray, not ARCTIC's dict"),
    ("just a string", CaptureFormatError, r"plain <U13 array"),
    ({}, MarkerDataError, "zero entities"),
    ({"subject": [1]}, MarkerDataError, r"entity 'subject' is a list"),
    ({"subject": {"labels": ["a"]}}, MarkerDataError, r"entity 'subject' lacks \['points'\]"),
    ({"subject": {"labels": ["a"], "points": np.zeros((4, 2, 3))}}, MarkerDataError, r"1 labels for 2 markers"),
    ({"subject": {"labels": ["a"], "points": np.zeros((4, 3))}}, MarkerDataError, r"shape \(T, M, 3\)"),
    ({"subject": {"labels": ["a", "a"], "points": np.ones((4, 2, 3))}}, MarkerDataError,
     r"duplicate marker labels \['a'\]"),
    ({"s": {"labels": ["a"], "points": np.ones((4, 1, 3))}, "o": {"labels": ["b"], "points": np.ones((5, 1, 3))}},
     MarkerDataError, "different frame counts"),
    ({"subject": {"labels": ["a"], "points": np.full((4, 1, 3), np.nan)}}, MarkerDataError, "all markers are NaN"),
    ({"subject": {"labels": [], "points": np.zeros((4, 0, 3))}}, MarkerDataError, "zero markers"),
    ({"subject": {"labels": ["a"], "points": np.array([[["x", "y", "z"]]])}}, MarkerDataError, "numeric array"),
    ({"subject": Exploit()}, CaptureFormatError, r"refers to io\.open.*not loaded"),
])
def test_bad_contents_name_the_file_and_the_problem(tmp_path, content, error, pattern):
    p = save(tmp_path / "bad.npy", content)
    with pytest.raises(error, match=r"bad\.npy: .*" + pattern):
        read_arctic_npy(p)
    assert not (tmp_path / "articap_pwned").exists()


def test_unpickler_runs_no_code(tmp_path):
    import os
    p = save(tmp_path / "evil.npy", {"subject": Exploit()})
    with pytest.raises(CaptureFormatError):
        read_arctic_npy(p)
    assert not os.path.exists("/tmp/articap_pwned")


def test_not_npy_plain_array_truncated_and_wrong_extension(tmp_path, rng):
    (tmp_path / "t.npy").write_text("not numpy")
    with pytest.raises(CaptureFormatError, match=r"t\.npy: not a \.npy file"):
        read_arctic_npy(tmp_path / "t.npy")
    np.save(tmp_path / "plain.npy", np.zeros((3, 4, 3)))
    with pytest.raises(CaptureFormatError, match=r"plain\.npy: holds a plain float64 array"):
        read_arctic_npy(tmp_path / "plain.npy")
    good = save(tmp_path / "g.npy", arctic_dict(rng)).read_bytes()
    for n in (0, 5, 60, len(good) // 2, len(good) - 1):
        (tmp_path / "cut.npy").write_bytes(good[:n])
        with pytest.raises(CaptureFormatError, match=r"cut\.npy: "):
            read_arctic_npy(tmp_path / "cut.npy")
    (tmp_path / "g.pkl").write_bytes(good)
    with pytest.raises(CaptureFormatError, match=r"g\.pkl: an ARCTIC mocap file ends in \.npy"):
        read_arctic_npy(tmp_path / "g.pkl")
    with pytest.raises(MarkerDataError, match="rate must be a positive"):
        read_arctic_npy(tmp_path / "g.npy", rate=0)


def write_npy_numpy1_style(path, obj, protocol):
    """An object .npy as numpy 1.x wrote it: GLOBAL opcodes naming numpy.core.* (protocol 2 or 3)."""
    import pickle

    arr = np.empty((), dtype=object)
    arr[()] = obj
    body = pickle.dumps(arr, protocol=protocol).replace(b"numpy._core", b"numpy.core")
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "|O", "fortran_order": False, "shape": ()})
        f.write(body)
    return path


@pytest.mark.parametrize("protocol", [2, 3])
def test_numpy1_files_load_without_numpy_running_setstate(tmp_path, rng, protocol):
    d = arctic_dict(rng)
    d["subject"]["labels"] = [np.str_(s) for s in d["subject"]["labels"]]       # numpy scalars
    d["object"]["points"] = np.asfortranarray(d["object"]["points"]).astype(">f8")  # other layouts
    s = read_arctic_npy(write_npy_numpy1_style(tmp_path / "old.npy", d, protocol))
    ref = read_arctic_npy(save(tmp_path / "new.npy", arctic_dict(np.random.default_rng(12345))))
    assert s.labels == ref.labels and type(s.labels[0]) is str
    assert np.array_equal(s.positions, ref.positions, equal_nan=True)


def test_fuzzed_npy_files_raise_only_articap_errors(tmp_path):
    """Seeded byte mutations (about a second): a stream or an ArticapError, never another exception."""
    import time

    from articap.errors import ArticapError

    rng = np.random.default_rng(77)
    seed = save(tmp_path / "seed.npy", arctic_dict(rng, T=10)).read_bytes()
    target = tmp_path / "fuzz.npy"
    deadline, n, errors = time.perf_counter() + 1.0, 0, 0
    while time.perf_counter() < deadline:
        data = bytearray(seed)
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(len(data)))
            kind = rng.integers(3)
            if kind == 0:
                data[i] = int(rng.integers(256))
            elif kind == 1:
                del data[i:i + int(rng.integers(1, 8))]
            else:
                data[i:i] = rng.bytes(int(rng.integers(1, 8)))
        target.write_bytes(bytes(data))
        try:
            read_arctic_npy(target)
        except ArticapError as exc:
            assert str(target) in str(exc) and "\n" not in str(exc)
            errors += 1
        n += 1
    assert n > 50 and errors > 0


def test_a_bug_inside_the_guarded_parsers_escapes_as_itself(tmp_path, rng, monkeypatch):
    """Only what numpy's header parser and the pickle machinery raise on damaged bytes is 'corrupt'."""
    from articap.capture.formats import safe_pickle

    p = save(tmp_path / "a.npy", arctic_dict(rng, T=10))

    def bug(*args, **kwargs):
        raise ZeroDivisionError("a bug in articap")

    with monkeypatch.context() as m:
        m.setattr(safe_pickle, "materialise", bug)  # runs inside the guarded pickle load
        with pytest.raises(ZeroDivisionError, match="a bug in articap"):
            read_arctic_npy(p)

    def name_error(f):
        raise NameError("name 'x' is not defined")

    monkeypatch.setattr(np.lib.format, "read_magic", name_error)  # inside the guarded header parse
    with pytest.raises(NameError):
        read_arctic_npy(p)
