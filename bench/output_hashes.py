"""Hash every array articap writes into a folder (npz members, npy files, calib.json's and subject.json's
numbers), so a refactor can show its outputs are bit-identical:

    python bench/output_hashes.py DIR > before.txt      # e.g. DIR = out/demo after `make demo`
    ... change the code, rerun `make demo` into a fresh DIR ...
    python bench/output_hashes.py DIR | diff before.txt -

Arrays are hashed by dtype, shape and bytes (zip timestamps and pickle framing do not count); JSON files by
their values with times, durations and absolute paths left out. Text outputs (report.html, log.txt, index.html,
manifest.json) carry times and are not hashed; PNGs and GLBs are hashed by bytes.
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

SKIP = {"log.txt", "report.html", "index.html", "manifest.json"}
VOLATILE = {"seconds", "finished", "time", "created", "wall_seconds", "source"}


def _array_digest(a) -> str:
    a = np.asarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    if a.dtype == object:
        h.update(repr(a.tolist()).encode())
    else:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _json_clean(v):
    if isinstance(v, dict):
        return {k: _json_clean(x) for k, x in sorted(v.items()) if k not in VOLATILE}
    if isinstance(v, list):
        return [_json_clean(x) for x in v]
    if isinstance(v, str) and v.startswith("/"):
        return "<abs>"
    return v


def _npy_digest(path: Path) -> str:
    a = np.load(path, allow_pickle=True)
    if a.dtype == object and a.shape == ():
        a = a.item()
    if isinstance(a, dict):
        return ",".join(f"{k}:{_nested(v)}" for k, v in sorted(a.items()))
    return _array_digest(a)


def _nested(v) -> str:
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{_nested(x)}" for k, x in sorted(v.items())) + "}"
    return _array_digest(v)


def lines(root: Path):
    for p in sorted(root.rglob("*")):
        if not p.is_file() or p.name in SKIP:
            continue
        rel = p.relative_to(root).as_posix()
        if p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                for k in sorted(z.files):
                    if k not in ("source", "articap_version"):
                        yield f"{rel}:{k} {_array_digest(z[k])}"
        elif p.suffix == ".npy":
            yield f"{rel} {_npy_digest(p)}"
        elif p.suffix == ".json":
            yield f"{rel} {hashlib.sha256(json.dumps(_json_clean(json.loads(p.read_text()))).encode()).hexdigest()[:16]}"
        elif p.suffix in (".png", ".glb", ".ply", ".c3d", ".mcap", ".obj"):
            yield f"{rel} {hashlib.sha256(p.read_bytes()).hexdigest()[:16]}"


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: output_hashes.py DIR")
    for line in lines(Path(sys.argv[1])):
        print(line)
