"""What a solved sequence's npz says about where it came from, and the checks that keep one --out folder to
one capture.

`capture_provenance` gives the keys object.npz and hands.npz (and the pipeline's artifacts) carry, each a
0-d array (no pickles):

  rate () float Hz            the capture's frame rate
  first_frame () int          the capture's own frame number of row 0 (C3D often starts at 1)
  frames () int               rows in the capture
  source () str               the capture path as given
  source_sha256 () str        sha256 of the capture file's bytes: the identity of a capture (the same trial
                              name from two sessions is two captures)
  entity () str               what was solved: "object:<name>" or "subject:<id>"
  articap_version () str

`read_provenance` reads them back; `check_same_capture` refuses an --out folder whose npz files came from
another capture (by digest; by capture name for files written before the digest was kept).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from articap.errors import ArticapError
from articap.pipelines.files.npz import NPZ_ERRORS

KEYS = ("rate", "first_frame", "frames", "source", "source_sha256", "entity", "articap_version")
#: what np.load raises on a damaged npz: truncated and byte-flipped copies (numpy 2) gave BadZipFile,
#: EOFError, OSError, ValueError, RuntimeError (NotImplementedError); zlib.error for a compressed member
#: the npz files of a solved-sequence folder that carry provenance
SEQUENCE_NPZ = ("object.npz", "hands.npz")


def file_sha256(path) -> str:
    """Hex sha256 of a file's bytes (streamed, never read whole: captures run to gigabytes)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def capture_provenance(stream, capture_path, *, entity: str, digest: str | None = None) -> dict[str, np.ndarray]:
    """The provenance keys (module doc) of `stream` read from `capture_path`, for np.savez.

    stream : the MarkerStream (rate, first_frame, n_frames; a cleaned stream keeps them)
    entity : "object:<name>" or "subject:<id>" ; digest : the file's sha256 when already computed
    """
    from articap import __version__

    if not isinstance(entity, str) or ":" not in entity:
        raise ValueError(f"entity must be 'object:<name>' or 'subject:<id>', got {entity!r}")
    return {"rate": np.array(float(stream.rate)), "first_frame": np.array(int(stream.first_frame)),
            "frames": np.array(int(stream.n_frames)), "source": np.array(str(capture_path)),
            "source_sha256": np.array(digest or file_sha256(capture_path)), "entity": np.array(entity),
            "articap_version": np.array(__version__)}


def read_provenance(npz_path) -> dict | None:
    """The provenance of an npz as plain values ({key: float | int | str}, only the keys it has; a file
    written before provenance was kept has none), or None when the file is absent or unreadable. The old
    "capture" key (capture name) is returned too when present."""
    path = Path(npz_path)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k].item() for k in (*KEYS, "capture") if k in z.files}
    except NPZ_ERRORS:   # a damaged old file is replaced like a half-written one
        return None


def check_same_capture(out_dir, provenance: dict, *, stem: str | None = None, files=SEQUENCE_NPZ) -> None:
    """Refuse (ArticapError naming the file) when an npz of `files` in out_dir comes from another capture than
    `provenance` (capture_provenance's dict or read_provenance's): compared by source_sha256, or, for
    files without one, by capture name (`stem`)."""
    want = _value(provenance.get("source_sha256"))
    for name in files:
        have = read_provenance(Path(out_dir) / name)
        if not have:
            continue
        if "source_sha256" in have and want:
            if have["source_sha256"] != want:
                raise ArticapError(f"{Path(out_dir) / name}: holds the solution of another capture ({have.get('source')}, "
                                   f"sha256 {have['source_sha256'][:12]}..., this one {want[:12]}...); give "
                                   f"{stem or 'this capture'} its own output folder")
        elif stem is not None and have.get("capture") not in (None, stem):
            raise ArticapError(f"{Path(out_dir) / name}: holds the solution of capture {have['capture']}; give {stem} "
                               f"its own output folder (e.g. --out {Path(out_dir) / stem})")


def check_same_entity(npz_path, entity: str) -> None:
    """Refuse to write `entity`'s results over another's (object.npz of object box over one of object mug)."""
    have = read_provenance(npz_path)
    if have and have.get("entity") not in (None, entity):
        raise ArticapError(f"{npz_path}: holds the results of {have['entity']}, not {entity}; one --out folder holds "
                           "one sequence: give this one its own folder")


def format_frames(mask, first_frame: int, *, most: int = 8) -> str:
    """Runs of True in a (T,) mask in the capture's own frame numbers with the rows beside them:
    'frames 1001-1040 (rows 0-39), 1100 (row 99)'; more than `most` runs end in '... (n runs)'."""
    from articap.capture.summary import frame_ranges

    def one(a, b):
        if b - a == 1:
            return f"{a + first_frame} (row {a})"
        return f"{a + first_frame}-{b - 1 + first_frame} (rows {a}-{b - 1})"

    runs = frame_ranges(mask)
    text = ", ".join(one(a, b) for a, b in runs[:most])
    return text + (f", ... ({len(runs)} runs)" if len(runs) > most else "")


def _value(x):
    return x.item() if isinstance(x, np.ndarray) else x
