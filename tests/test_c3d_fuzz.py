"""Fuzz: mutated real C3D files either read as a valid MarkerStream or raise an ArticapError.

Nothing else may escape (IndexError, ValueError, struct.error, MemoryError, ...). Mutations are
seeded and aimed mostly at the header and parameter section, where a flipped byte changes how
the rest is read; the data section gets some too (it must never crash the decoder either).
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import shared_data

from articap.capture.formats.c3d import read_c3d
from articap.capture.stream import MarkerStream
from articap.errors import ArticapError

FILES = ["Vicon.c3d", "Qualisys.c3d", "BTS.c3d", "Optotrak.c3d", "read_NOTworking2.c3d"]
N_MUTATIONS = 80  # per file and parser; a few seconds in total


def _mutate(raw: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(raw)
    meta_end = min(len(b), (b[16] | b[17] << 8) * 512 if len(b) > 17 else len(b))  # up to the data block
    kind = rng.integers(0, 6)
    if kind == 0:  # flip a few bytes of header / parameters
        for at in rng.integers(0, max(meta_end, 1), size=rng.integers(1, 6)):
            b[at] ^= int(rng.integers(1, 256))
    elif kind == 1:  # set a header word to an extreme
        at = int(rng.integers(0, 12)) * 2
        b[at:at + 2] = rng.choice([b"\x00\x00", b"\xff\xff", b"\x00\x80", b"\x01\x00"])
    elif kind == 2:  # truncate anywhere
        del b[int(rng.integers(0, len(b))):]
    elif kind == 3:  # duplicate a 512-byte block in place of another
        n = len(b) // 512
        src, dst = rng.integers(0, max(n, 1), size=2)
        b[dst * 512:(dst + 1) * 512] = b[src * 512:(src + 1) * 512]
    elif kind == 4:  # random bytes over a run of the parameter section
        at = int(rng.integers(512, max(meta_end, 513)))
        run = int(rng.integers(1, 64))
        b[at:at + run] = rng.integers(0, 256, size=len(b[at:at + run]), dtype=np.uint8).tobytes()
    else:  # flip bytes anywhere, data included
        for at in rng.integers(0, len(b), size=rng.integers(1, 20)):
            b[at] ^= int(rng.integers(1, 256))
    return bytes(b)


@pytest.mark.parametrize("parser", ["c3d", "lenient"])
@pytest.mark.parametrize("name", FILES)
def test_mutated_real_files_raise_only_articap_errors(name, parser, tmp_path, monkeypatch):
    raw = shared_data("c3d", name).read_bytes()
    if parser == "lenient":  # make the c3d package refuse everything: our own parser takes over
        import c3d

        def refuse(*args, **kwargs):
            raise AssertionError("refused for the test")

        monkeypatch.setattr(c3d, "Reader", refuse)
    rng = np.random.default_rng(sum(map(ord, name + parser)))
    path = tmp_path / "mutant.c3d"
    outcomes = {"read": 0, "refused": 0}
    for i in range(N_MUTATIONS):
        mutant = _mutate(raw, rng)
        path.write_bytes(mutant)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                s = read_c3d(path)
        except ArticapError as exc:
            assert str(path) in str(exc), f"mutation {i}: message does not name the file: {exc}"
            outcomes["refused"] += 1
            continue
        except Exception as exc:  # noqa: BLE001 - this is what the test is for
            pytest.fail(f"{name} mutation {i}: {type(exc).__name__} escaped: {exc}")
        assert isinstance(s, MarkerStream) and s.meta["parameter_parser"] in (parser, "lenient")
        T, M = s.n_frames, s.n_markers
        assert T > 0 and M > 0 and s.visible.shape == (T, M) and s.residual.shape == (T, M)
        assert np.isfinite(s.positions[s.visible]).all() and np.isnan(s.positions[~s.visible]).all()
        assert s.positions.nbytes <= 64 * len(mutant)  # sizes come from the bytes held, not the header
        outcomes["read"] += 1
    assert outcomes["read"] > 0 and outcomes["refused"] > 0  # the mutations exercise both paths
