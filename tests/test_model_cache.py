"""articap.solvers.model_cache: a built model's arrays kept between processes (the open body's 10 s build), keyed
by what they were built from; damaged, foreign or unwritable caches never fail a load."""
import numpy as np
import pytest

from articap.solvers import model_cache
from articap.solvers.model_cache import cache_dir, cached_arrays, source_key


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ARTICAP_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _builder(calls):
    def build():
        calls.append(1)
        return {"v": np.arange(6.0).reshape(2, 3), "names": np.array(["a", "bc"]), "note": np.array('{"k": [1]}')}
    return build


def test_a_second_load_reads_the_arrays_without_building(cache):
    calls = []
    first = cached_arrays("thing", "abc", _builder(calls))
    again = cached_arrays("thing", "abc", _builder(calls))
    assert len(calls) == 1 and (cache / "thing-abc.npz").is_file()
    assert set(again) == set(first)
    for k in first:
        assert again[k].dtype == first[k].dtype and np.array_equal(again[k], first[k])
    cached_arrays("thing", "other", _builder(calls))   # another key: other assets or code, built again
    assert len(calls) == 2


def test_a_damaged_cache_file_is_rebuilt_and_replaced(cache):
    calls = []
    cache.mkdir()
    (cache / "thing-abc.npz").write_bytes(b"PK\x03\x04 not a zip")
    out = cached_arrays("thing", "abc", _builder(calls))
    assert len(calls) == 1 and np.array_equal(out["v"], np.arange(6.0).reshape(2, 3))
    cached_arrays("thing", "abc", _builder(calls))
    assert len(calls) == 1                            # the rewritten file is good


def test_the_cache_can_be_off_or_unwritable_and_the_build_still_returns(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setenv("ARTICAP_CACHE_DIR", "off")
    assert cache_dir() is None
    cached_arrays("thing", "abc", _builder(calls))
    cached_arrays("thing", "abc", _builder(calls))
    assert len(calls) == 2
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder would go")
    monkeypatch.setenv("ARTICAP_CACHE_DIR", str(blocker / "cache"))
    assert np.array_equal(cached_arrays("thing", "abc", _builder(calls))["v"], np.arange(6.0).reshape(2, 3))
    assert len(calls) == 3 and not list(tmp_path.glob("**/*.tmp"))


def test_the_default_folder_is_the_user_cache(monkeypatch, tmp_path):
    monkeypatch.delenv("ARTICAP_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache_dir() == tmp_path / "articap"


def test_the_key_follows_the_bytes_and_names_of_the_sources(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"one")
    b.write_bytes(b"two")
    k = source_key(a, b)
    assert len(k) == 20 and k == source_key(a, b) and k != source_key(b, a)
    b.write_bytes(b"tw0")
    assert source_key(a, b) != k


def test_the_open_body_is_keyed_by_its_assets_and_builder():
    from articap.solvers import open_body

    assert {p.name for p in open_body._SOURCES} == {"mpfb2.tar.xz", "macro_targets.npz.xz", "open_body.py", "mpfb.py"}
    assert all(p.is_file() for p in open_body._SOURCES)
    assert model_cache.source_key(*open_body._SOURCES)
