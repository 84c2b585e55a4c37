"""ARCTIC raw mocap .npy files (ARCTIC's `mocap_npy` release) -> one MarkerStream.

The file is `np.save` of a pickled dict ``{entity: {"labels": [M str], "points": (T, M, 3) mm}}``;
ARCTIC's entities are ``subject``, ``object``, ``egocam``, ``table`` and ``support``. ARCTIC's own
viewer loads it with ``np.load(...).item()`` and divides ``points`` by 1000: marker positions are in
millimetres, as its data documentation states.

Rate: ARCTIC's code plays these files at 30 fps and indexes their frames with the 30 fps image
frames (frame + ``ioi_offset``), so the default is 30 Hz; pass ``rate=`` if your files differ.

Conventions chosen here:
- Labels stay as in the file when they are unique across all entities; otherwise every label is
  written ``"entity:label"`` (all of them, so a label's form does not depend on its neighbours).
  ``meta["entities"]`` maps each entity to its labels as found in the file, in column order.
- Missing markers: NaN, and also an exact (0, 0, 0) triple, which exporters write for an unseen
  marker and which a real marker never measures exactly. ``meta["zero_points_as_missing"]`` counts
  them.
- The pickle is loaded by articap.capture.formats.safe_pickle, which builds numpy arrays itself and
  refuses everything else: a pickle can run code (or crash numpy), and this is a user file.
"""
from __future__ import annotations

import numbers
import os
import tokenize
from pathlib import Path

import numpy as np

from articap.capture.stream import MarkerStream
from articap.errors import CaptureFormatError, MarkerDataError

from . import safe_pickle

ARCTIC_MOCAP_RATE = 30.0
# What numpy's .npy header parser (read_magic, read_array_header_*) raises on a damaged header,
# measured on ~70000 truncated, byte-flipped and random-byte headers: ValueError (its own checks and
# ast.literal_eval's), tokenize.TokenError, SyntaxError (from ast), TypeError (a header dict of the
# wrong types).
_NPY_HEADER_ERRORS = (ValueError, tokenize.TokenError, SyntaxError, TypeError)


def load_pickled_npy(path: Path):
    """The object in a pickled .npy file (ARCTIC's dicts), through an allow-list unpickler: a hostile
    file cannot run code. Bad files raise CaptureFormatError naming the path."""
    fmt = np.lib.format
    try:
        with open(path, "rb") as f:
            try:
                version = fmt.read_magic(f)
                reader = {(1, 0): fmt.read_array_header_1_0, (2, 0): fmt.read_array_header_2_0}.get(version)
                if reader is None:
                    raise ValueError(f"npy version {version}")
                shape, _, dtype = reader(f)
            except _NPY_HEADER_ERRORS as exc:
                raise CaptureFormatError(f"{path}: not a .npy file ({type(exc).__name__}: "
                                         f"{' '.join(str(exc).split())})") from None
            if dtype != np.dtype(object):
                raise CaptureFormatError(f"{path}: holds a plain {dtype} array of shape {shape}, not ARCTIC's "
                                         "pickled dict of entities")
            try:
                obj = safe_pickle.load(f)
            except safe_pickle.LOAD_ERRORS as exc:  # measured, see there
                raise CaptureFormatError(f"{path}: unreadable pickle ({type(exc).__name__}: "
                                         f"{' '.join(str(exc).split())})") from None
    except FileNotFoundError:
        raise CaptureFormatError(f"{path}: no such file") from None
    except OSError as exc:
        raise CaptureFormatError(f"{path}: cannot read ({exc})") from None
    if isinstance(obj, np.ndarray) and obj.dtype == object and obj.shape == ():
        obj = obj.item()
    return obj


def _entity_arrays(path: Path, name, ent):
    if not isinstance(ent, dict):
        raise MarkerDataError(f"{path}: entity {name!r} is a {type(ent).__name__}, not a dict with "
                              "'labels' and 'points'")
    missing = [k for k in ("labels", "points") if k not in ent]
    if missing:
        raise MarkerDataError(f"{path}: entity {name!r} lacks {missing}")
    pts = ent["points"]
    if not isinstance(pts, np.ndarray) or pts.dtype.kind not in "fiu":
        raise MarkerDataError(f"{path}: entity {name!r}: points must be a numeric array, got "
                              f"{type(pts).__name__} {getattr(pts, 'dtype', '')}")
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise MarkerDataError(f"{path}: entity {name!r}: points must have shape (T, M, 3), got {pts.shape}")
    labels = ent["labels"]
    if isinstance(labels, np.ndarray):
        labels = labels.tolist()
    if isinstance(labels, (str, bytes)) or not isinstance(labels, (list, tuple)):
        raise MarkerDataError(f"{path}: entity {name!r}: labels must be a list of str, got {type(labels).__name__}")
    labels = [s.decode() if isinstance(s, bytes) else s for s in labels]
    if not all(isinstance(s, str) and s.strip() for s in labels):
        raise MarkerDataError(f"{path}: entity {name!r}: labels must be non-empty str")
    labels = [str(s) for s in labels]  # np.str_ -> str
    if len(labels) != pts.shape[1]:
        raise MarkerDataError(f"{path}: entity {name!r}: {len(labels)} labels for {pts.shape[1]} markers "
                              f"(points {pts.shape})")
    if len(set(labels)) != len(labels):
        dup = sorted({s for s in labels if labels.count(s) > 1})
        raise MarkerDataError(f"{path}: entity {name!r}: duplicate marker labels {dup}")
    return labels, pts


def read_arctic_npy(path: str | os.PathLike, *, rate: float = ARCTIC_MOCAP_RATE) -> MarkerStream:
    """Read an ARCTIC mocap .npy file into a MarkerStream in metres.

    Returns positions (T, sum M_e, 3) float64 m, NaN where missing; columns entity by entity in the
    file's order; first_frame 0; meta units "mm" (the file's), writer "" (unknown).
    """
    path = Path(path)
    if path.suffix.lower() != ".npy":
        raise CaptureFormatError(f"{path}: an ARCTIC mocap file ends in .npy, not {path.suffix or '(none)'!r}")
    if not (isinstance(rate, numbers.Real) and np.isfinite(rate) and rate > 0):
        raise MarkerDataError(f"{path}: rate must be a positive number of Hz, got {rate!r}")
    data = load_pickled_npy(path)
    if not isinstance(data, dict):
        raise CaptureFormatError(f"{path}: holds a pickled {type(data).__name__}, not ARCTIC's dict of "
                                 "entities {name: {'labels', 'points'}}")
    if not data:
        raise MarkerDataError(f"{path}: zero entities (empty dict), so zero markers")
    names, per_labels, per_points = [], [], []
    for name, ent in data.items():
        labels, pts = _entity_arrays(path, name, ent)
        names.append(str(name))
        per_labels.append(labels)
        per_points.append(pts)
    lengths = {n: p.shape[0] for n, p in zip(names, per_points)}
    if len(set(lengths.values())) > 1:
        raise MarkerDataError(f"{path}: entities have different frame counts {lengths}")
    flat = [s for labels in per_labels for s in labels]
    if not flat:
        raise MarkerDataError(f"{path}: zero markers in entities {names}")
    if len(set(flat)) != len(flat):  # a label shared by two entities: qualify all of them
        flat = [f"{n}:{s}" for n, labels in zip(names, per_labels) for s in labels]
    with np.errstate(invalid="ignore", over="ignore"):  # inf/NaN in the file become gaps below
        pos = np.concatenate([p.astype(np.float64) for p in per_points], axis=1) / 1000.0
    zero = (pos == 0.0).all(axis=2)
    vis = np.isfinite(pos).all(axis=2) & ~zero
    pos[~vis] = np.nan
    if pos.shape[0] == 0:
        raise MarkerDataError(f"{path}: zero frames")
    if not vis.any():
        raise MarkerDataError(f"{path}: all markers are NaN (no marker seen in any frame)")
    meta = {"source": str(path), "format": "arctic-mocap-npy", "units": "mm", "writer": "",
            "entities": {n: list(labels) for n, labels in zip(names, per_labels)},
            "zero_points_as_missing": int(zero.sum())}
    # ARCTIC numbers its frames from 0 (its image frames, frame + ioi_offset)
    return MarkerStream(pos, vis, labels=tuple(flat), rate=float(rate), first_frame=0, meta=meta)
