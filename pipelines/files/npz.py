"""Reading the folder's npz files, with the one message a damaged or foreign file gets."""
from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import numpy as np

from articap.errors import ArticapError

#: what np.load raises on a truncated, damaged or foreign npz / npy
NPZ_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, RuntimeError)


def unreadable(path, e: BaseException) -> ArticapError:
    """The one-line error of a file np.load could not read."""
    return ArticapError(f"{path}: cannot read ({type(e).__name__}: {' '.join(str(e).split())})")


def read_npz(path, keys=None, *, absent_ok: bool = False) -> dict | None:
    """The arrays `keys` (all when None) of an npz file -> {key: array}. A missing key is an ArticapError
    listing them; a damaged file one naming it; an absent file too, or None with absent_ok."""
    path = Path(path)
    if absent_ok and not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files] if keys is not None else []
            if missing:
                raise ArticapError(f"{path}: lacks {missing}")
            return {k: np.asarray(z[k]) for k in (z.files if keys is None else keys)}
    except NPZ_ERRORS as e:
        raise unreadable(path, e) from None


def npz_keys(path) -> list[str]:
    """The names of the arrays an npz file holds (ArticapError naming a damaged file)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return list(z.files)
    except NPZ_ERRORS as e:
        raise unreadable(path, e) from None
