"""A built model's arrays kept on disk between processes, in the user's cache folder, keyed by a hash of
what they were built from (the asset files and the code that builds them).

Building the open body from its vendored assets takes seconds (its joint regressor is 54 small
constrained least-squares solves); loading the arrays it built takes a fraction of one. The cache is an
optimisation only: a missing, damaged or foreign file is rebuilt, and a folder that cannot be written
is not used. Folder: $ARTICAP_CACHE_DIR, else $XDG_CACHE_HOME/articap, else ~/.cache/articap;
ARTICAP_CACHE_DIR=off (or empty) turns the cache off.
"""
from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["cache_dir", "source_key", "cached_arrays"]


def cache_dir() -> Path | None:
    """The cache folder (not created here), None when ARTICAP_CACHE_DIR turns the cache off."""
    env = os.environ.get("ARTICAP_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "articap"


def source_key(*paths) -> str:
    """Hex digest (20 characters) of the bytes of `paths` (files) in order, with their names."""
    h = hashlib.sha256()
    for p in paths:
        p = Path(p)
        h.update(p.name.encode() + b"\0")
        h.update(p.read_bytes())
    return h.hexdigest()[:20]


def cached_arrays(name: str, key: str, build) -> dict:
    """{name: array} from <cache>/<name>-<key>.npz when it is there and readable, else build() (a dict of
    numpy arrays, numeric or str), written there atomically for the next process."""
    folder = cache_dir()
    path = None if folder is None else folder / f"{name}-{key}.npz"
    if path is not None and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError):
            pass   # damaged (an interrupted copy, a full disk): rebuilt and rewritten below
    arrays = build()
    if path is not None:
        _write(path, arrays)
    return arrays


def _write(path: Path, arrays: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except OSError:   # a read-only or full cache folder: the model was built, just not kept
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
