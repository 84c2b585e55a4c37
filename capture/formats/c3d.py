"""C3D marker files: `read_c3d` into a MarkerStream (metres, NaN at gaps) and `write_c3d` back.

Header and parameters come from the `c3d` package (see `c3d_params` for the lenient fallback
used when it refuses an odd but readable file); the point block is decoded here with numpy over
the whole data section at once, slab by slab of ~1 MB for cache locality (the `c3d` package
decodes frame by frame in Python).
Analog data is skipped, never decoded.

Conventions of the format handled here:

* points are 4 words per frame: x, y, z and a fourth word whose integer value holds the residual
  (low byte, in units of |POINT:SCALE|) and the camera mask (bits 8-14); a negative fourth word
  marks a gap. In float files (POINT:SCALE < 0) the words are 32-bit floats, the fourth one the
  float of that integer; in integer files they are 16-bit ints and coordinates are ints x scale;
* INTEL (little-endian IEEE), DEC (little-endian words, DEC F-floats) and SGI/MIPS (big-endian);
* POINT:UNITS mm, cm, m; POINT:LABELS, LABELS2, ... for more than 255 points;
* TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD (two 16-bit words, or one 32-bit value) and
  POINT:LONG_FRAMES when the 16-bit header frame fields cannot hold the range;
* model outputs (POINT:ANGLES, FORCES, MOMENTS, POWERS, SCALARS, REACTIONS) are stored as
  points; they are dropped unless asked for.

Decisions on odd files (all but the residual-0 reading also a warning in meta['warnings']):

* a data section shorter than the header claims is read as far as it goes, minus all-zero
  frames in the last 512-byte block (padding, not markers at the origin);
* when header and parameters disagree on the frame layout (header 11 points, POINT:USED 12), the
  reading whose frames fill the data section wins (`_frame_layout`);
* empty labels become M000.. (by column); a repeated label X is read as X, X~2, ... (the file's
  labels in meta['renamed_labels']); a layout naming X is then an error naming the columns;
* a residual of 0 marks an interpolated point (the c3d package's "modelled data"): seen and
  filled, unless the file leaves every residual 0 (it records none);
* a file whose every sample is flagged invalid but whose coordinates vary like measured data is
  read as seen (strict_residuals=True refuses that reading);
* a marker never seen stays a NaN column; a file in which no marker is ever seen is a capture
  without data (every frame of a solve is then invalid); a file without 3D points is an error.
"""
from __future__ import annotations

import io
import math
import os
import struct
import warnings
from pathlib import Path

import numpy as np

from articap.capture.stream import MarkerStream, unique_labels
from articap.errors import CaptureFormatError, MarkerDataError

from . import CaptureWarning
from . import c3d_params as cp
from .atomic import atomic_path
from .sniff import C3D, file_kind

__all__ = ["read_c3d", "write_c3d", "C3DWarning"]


class C3DWarning(CaptureWarning):
    """A C3D file was read, but something in it was odd (listed in `meta['warnings']` too)."""


# POINT:UNITS -> metres per unit
_UNITS = {
    "mm": 1e-3, "millimeter": 1e-3, "millimeters": 1e-3, "millimetre": 1e-3, "millimetres": 1e-3,
    "cm": 1e-2, "centimeter": 1e-2, "centimeters": 1e-2, "centimetre": 1e-2, "centimetres": 1e-2,
    "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
}
_MODEL_OUTPUTS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
_U16 = 65535
# What c3d.Reader raises on odd or damaged files, measured on ~12000 mutated copies of the five real
# files (tests/test_c3d_fuzz.py's mutations and byte runs over header and parameters): AssertionError
# (its header / parameter consistency checks), struct.error and IndexError (records cut short),
# OverflowError (a corrupt count). ValueError, KeyError, TypeError: its parser's own raises (a
# duplicate group or parameter name, an unsupported element size), read in its source.
_C3D_READER_ERRORS = (AssertionError, struct.error, IndexError, OverflowError, ValueError, KeyError, TypeError)


# ============================================================================ reading

def read_c3d(path: str | os.PathLike, *, model_outputs: bool = False, strict_residuals: bool = False) -> MarkerStream:
    """Read the 3D points of a C3D file.

    Returns a MarkerStream with
      positions : (T, M, 3) float64, metres, NaN at gaps (fourth word < 0 or non-finite xyz)
      visible   : (T, M) bool
      filled    : (T, M) bool, seen with residual 0 (interpolated), in files that record residuals
      residual  : (T, M) float64, metres (residual byte x |POINT:SCALE| x unit), NaN at gaps; None
                  when every sample is flagged and read as seen (below)
      labels    : POINT:LABELS, a repeated label's later columns as X~2, X~3.. (`unique_labels`)
      rate      : POINT:RATE, Hz;  first_frame : header first frame (TRIAL:ACTUAL_START_FIELD
                  when the 16-bit header cannot hold it)
      meta      : source, writer (str, '' unknown), units, processor ('intel'|'dec'|'mips'), format
                  ('float'|'int'), point_scale, residual_resolution (m), parameter_parser ('c3d'|'lenient'),
                  frames_claimed, analog_words_per_frame, model_outputs (labels), renamed_labels
                  {label read: label in the file}, never_seen (labels), warnings (list)

    model_outputs : keep points listed in POINT:ANGLES/FORCES/MOMENTS/POWERS/... (scaled by the
      POINT:UNITS factor like the markers, whatever their true unit); dropped by default.
    strict_residuals : a negative fourth word is always a gap. By default a file in which every sample
      is flagged so while the coordinates vary like measured data (writers that put -1 in every
      residual) is read with its finite, non-zero samples seen, and a warning.

    Raises CaptureFormatError for empty, truncated, corrupt or non-C3D files and MarkerDataError
    for files without markers (no 3D point, only model outputs); the message names the file.
    A file in which no marker is ever seen is read, with a warning.
    """
    path = Path(path)
    where = str(path)
    if path.suffix.lower() != ".c3d":
        raise CaptureFormatError(f"{where}: not a C3D file name (extension {path.suffix or '(none)'!r}, expected .c3d)")
    try:
        buf = path.read_bytes()
    except FileNotFoundError:
        raise CaptureFormatError(f"{where}: no such file") from None
    except OSError as exc:
        raise CaptureFormatError(f"{where}: cannot read the file ({exc.strerror or exc})") from None
    notes: list[str] = []
    proc, header, params, parser = _read_metadata(buf, where, notes)
    return _decode(buf, where, proc, header, params, parser, notes, model_outputs, strict_residuals)


def _warn(notes: list[str], message: str) -> None:
    notes.append(message)
    warnings.warn(message, C3DWarning, stacklevel=3)


def _read_metadata(buf: bytes, where: str, notes: list[str]):
    """Validate the header block, then parse header + parameters (c3d package, else lenient)."""
    if not buf:
        raise CaptureFormatError(f"{where}: empty file")
    kind = file_kind(buf)
    if kind not in (None, C3D):  # a renamed file: say what it is rather than "truncated" (a PNG has 0x50 at byte 2 too)
        raise CaptureFormatError(f"{where}: not a C3D file (it starts like {kind})")
    if len(buf) < 512:
        raise CaptureFormatError(f"{where}: truncated: {len(buf)} bytes, shorter than the 512-byte C3D header")
    if buf[1] != 0x50:
        raise CaptureFormatError(f"{where}: not a C3D file (byte 2 is 0x{buf[1]:02x}, a C3D file has 0x50)")
    block = buf[0]
    if block < 2:
        raise CaptureFormatError(f"{where}: corrupt header: parameter section at block {block}")
    if (block - 1) * 512 + 4 > len(buf):
        raise CaptureFormatError(
            f"{where}: truncated or not a C3D file: the parameter section (block {block}) lies past the end "
            f"of the file ({len(buf)} bytes)")
    proc_byte = cp.processor_of(buf, block)
    proc = cp.PROCESSORS.get(proc_byte)
    if proc is None:
        raise CaptureFormatError(
            f"{where}: corrupt parameter section: processor type {proc_byte} (expected 84 INTEL, 85 DEC or 86 MIPS)")
    import c3d  # the project's C3D dependency; imported here to keep `import capture` light

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # its consistency chatter; we report our own findings
            reader = c3d.Reader(io.BytesIO(buf))
    except _C3D_READER_ERRORS as exc:  # c3d refuses odd files: we parse them leniently
        reason = f"{type(exc).__name__}: {exc}".strip()
    else:
        header, params = cp.from_c3d_reader(reader)  # outside the try: a failure here is our bug
        return proc, header, params, "c3d"
    # The c3d package refused the file (strict header/parameter consistency assertions, a
    # duplicate parameter, ...): parse the parameter section ourselves, keep what is readable.
    header = cp.parse_header(buf, proc)
    params, skipped = cp.parse_lenient(buf, block, proc)
    _warn(notes, f"{where}: the c3d package refused the parameters ({reason[:200]}); parsed them leniently")
    for s in skipped:
        _warn(notes, f"{where}: {s}")
    return proc, header, params, "lenient"


def _scalar_float(params, key, proc):
    p = params.get(key)
    if p is None:
        return None
    vals = cp.float_values(p, proc)
    return float(vals[0]) if vals.size else None


def _scalar_uint(params, key, proc):
    p = params.get(key)
    if p is None:
        return None
    vals = cp.ints(p, proc, unsigned=True)
    return int(vals[0]) if vals.size else None


def _frame_field(p, proc) -> int | None:
    """TRIAL:ACTUAL_START/END_FIELD in any of the layouts writers use.

    The standard is two 16-bit words, low then high (value = low + 65536 x high, dims [2]);
    some writers store one 32-bit integer, or a float, or dims such as [1, 2]; any layout is
    read from its bytes, never from its dimensions.
    """
    if p is None or not p.data:
        return None
    if abs(p.bpe) == 2:
        w = cp.ints(p, proc, unsigned=True)
        return int(w[0] + (w[1] << 16)) if w.size >= 2 else int(w[0])
    if abs(p.bpe) == 4 and len(p.data) >= 4:
        f = cp.floats(p.data[:4], proc)[0]
        if np.isfinite(f) and 0 <= f < 2**31 and f == int(f) and (f >= 1 or f == 0):
            return int(f)
        return int(cp.ints(cp.Param(4, (1,), p.data[:4]), proc, unsigned=True)[0])
    if abs(p.bpe) == 1:
        return int.from_bytes(p.data[:4], "big" if proc == "mips" else "little")
    return None


def _labels(params, n_points: int, where: str, notes: list[str]) -> list[str]:
    found: list[str] = []
    if "POINT:LABELS" in params:
        found += cp.strings(params["POINT:LABELS"])
        i = 2
        while f"POINT:LABELS{i}" in params and len(found) < n_points:
            found += cp.strings(params[f"POINT:LABELS{i}"])
            i += 1
        if len(found) < n_points:
            _warn(notes, f"{where}: POINT:LABELS lists {len(found)} labels for {n_points} points; "
                         f"naming the rest M{len(found):03d}..")
    else:
        _warn(notes, f"{where}: no POINT:LABELS; naming the points M000..M{n_points - 1:03d}")
    found = found[:n_points]
    return [found[i] if i < len(found) and found[i] else f"M{i:03d}" for i in range(n_points)]


def _units(params, where: str, notes: list[str]) -> tuple[str, float]:
    p = params.get("POINT:UNITS")
    text = next((s for s in cp.strings(p) if s), "") if p is not None else ""
    factor = _UNITS.get(text.strip().lower())
    if factor is None:
        _warn(notes, f"{where}: POINT:UNITS {text!r} is {'unknown' if text else 'missing'}; assuming mm")
        factor = 1e-3
    return text, factor


def _writer(params) -> str:
    for key in ("MANUFACTURER:SOFTWARE", "MANUFACTURER:COMPANY"):
        p = params.get(key)
        if p is not None:
            s = " ".join(x for x in cp.strings(p) if x)
            if s:
                return s
    return ""


def _decode(buf, where, proc, header, params, parser, notes, keep_model_outputs, strict_residuals) -> MarkerStream:
    # -- layout ----------------------------------------------------------------------------
    used = _scalar_uint(params, "POINT:USED", proc)
    if header.point_count == 0 and not used:
        raise MarkerDataError(f"{where}: the file holds no 3D points (POINT:USED is 0)")
    # POINT:SCALE and POINT:RATE, the header's copy when the parameter is absent or unusable
    scale = _usable(_scalar_float(params, "POINT:SCALE", proc), header.scale, lambda v: v != 0,
                    "POINT:SCALE", where, notes)
    if scale is None:
        raise CaptureFormatError(f"{where}: corrupt POINT:SCALE {_scalar_float(params, 'POINT:SCALE', proc)}")
    rate = _usable(_scalar_float(params, "POINT:RATE", proc), header.rate, lambda v: v > 0,
                   "POINT:RATE", where, notes)
    if rate is None:
        raise CaptureFormatError(f"{where}: frame rate POINT:RATE is "
                                 f"{_scalar_float(params, 'POINT:RATE', proc)}; it must be a positive number of Hz")
    is_float = scale < 0
    word = 4 if is_float else 2
    offset = (_data_block(buf, params, proc, header, where, notes) - 1) * 512
    first, count = _frame_range(params, proc, header, where, notes)
    n_points, n_analog, count = _frame_layout(len(buf) - offset, word, header, used,
                                              _analog_words(params, proc, header, rate),
                                              _scalar_uint(params, "POINT:FRAMES", proc), count, where, notes)
    if n_points == 0:
        raise MarkerDataError(f"{where}: the file holds no 3D points (POINT:USED is 0)")
    frame_words = 4 * n_points + n_analog
    avail = (len(buf) - offset) // (frame_words * word)
    claimed = count
    if count is None or avail < count:
        # the frames held, less the zero padding of the last 512-byte block
        held = _drop_padding(buf, offset, avail, frame_words * word)
        if count is not None:
            _warn(notes, f"{where}: the data section holds {held} of the {count} frames the header claims; "
                         f"read those {held}")
        count = held
    if count <= 0:
        raise CaptureFormatError(f"{where}: no frames of point data (the data section is empty or truncated)")

    labels, renamed, is_output = _point_labels(params, n_points, where, notes)
    keep = np.ones(n_points, bool) if keep_model_outputs else ~is_output
    if not keep.any():
        raise MarkerDataError(f"{where}: all {n_points} points are model outputs (POINT:ANGLES etc.), no markers; "
                              f"read with model_outputs=True to keep them")
    kept_labels = [lab for lab, k in zip(labels, keep) if k]
    units, unit = _units(params, where, notes)
    step = abs(scale) * unit  # metres per residual unit
    words = _point_words(buf, offset, count, frame_words, n_points, proc, is_float)  # (T, P, 4) view
    cols = None if keep.all() else np.flatnonzero(keep)
    xyz, residual, visible, filled = _decode_points(words, cols, is_float, proc, unit, step)
    if not visible.any() and not strict_residuals:
        trusted = _flagged_but_measured(words if cols is None else words[:, cols], is_float, proc, unit, step)
        if trusted is not None:
            xyz, visible = trusted
            residual = None
            _warn(notes, f"{where}: every sample is flagged invalid (negative residual word) yet the coordinates "
                         f"vary like measured data: read the {int(visible.sum())} samples with finite, non-zero "
                         f"coordinates as seen (read_c3d(..., strict_residuals=True) reads them as gaps)")
    never = [lab for lab, v in zip(kept_labels, visible.any(axis=0)) if not v]
    if not visible.any():
        _warn(notes, f"{where}: no marker is seen in any frame ({count} frames x {len(kept_labels)} markers, "
                     f"all gaps); read as a capture without data")
    elif never:
        _warn(notes, f"{where}: {len(never)} marker(s) never seen: {never[:5]}{' ...' if len(never) > 5 else ''}")

    meta = {
        "source": where,
        "writer": _writer(params),
        "units": units,
        "processor": proc,
        "format": "float" if is_float else "int",
        "point_scale": float(scale),
        "residual_resolution": float(step),
        "parameter_parser": parser,
        "frames_claimed": claimed,
        "analog_words_per_frame": int(n_analog),
        "model_outputs": [lab for lab, o in zip(labels, is_output) if o],
        "renamed_labels": {new: old for new, old in renamed.items() if new in kept_labels},
        "never_seen": never,
        "warnings": list(notes),
    }
    return MarkerStream(positions=xyz, visible=visible, labels=tuple(kept_labels), rate=rate,
                        first_frame=first, residual=residual, filled=filled, meta=meta)


def _data_block(buf, params, proc, header, where, notes) -> int:
    """The 1-based block where point data starts: the header's, else POINT:DATA_START."""
    block = header.data_block
    if block < 1 or (block - 1) * 512 >= len(buf):
        alt = _scalar_uint(params, "POINT:DATA_START", proc)
        if alt is not None and 1 <= alt and (alt - 1) * 512 < len(buf):
            _warn(notes, f"{where}: header data block {block} is invalid; using POINT:DATA_START {alt}")
            block = alt
        elif header.last_frame < header.first_frame or _scalar_uint(params, "POINT:FRAMES", proc) == 0:
            # a take stopped before its first frame: nothing is missing, there is nothing
            raise CaptureFormatError(f"{where}: no frames of point data (the header's frame range "
                                     f"{header.first_frame}..{header.last_frame} is empty)")
        else:
            raise CaptureFormatError(
                f"{where}: truncated or corrupt: the data section (block {block}) lies past the end of the file")
    if block < 2:
        raise CaptureFormatError(f"{where}: corrupt header: data section at block {block}, inside the header")
    return block


def _frame_layout(data_bytes, word, header, used, analog_words, param_frames, count, where, notes):
    """(points, analog words per frame, frames or None) of the data section.

    The parameters (POINT:USED, ANALOG:USED x samples per frame, POINT:FRAMES) and the header (point
    count, analog words, frame range) each describe the frames. When they disagree, the reading whose
    frames fill the data section to its last 512-byte block is taken, else one whose frames the data
    section holds; the parameters' first, as ezc3d reads POINT:USED.
    """
    frames = count if param_frames in (None, 0, _U16) else param_frames  # 65535: a saturated 16-bit count
    ours = (header.point_count if used is None else used, analog_words[0], frames)
    theirs = (header.point_count, analog_words[1], count)
    if ours[:2] == theirs[:2]:
        return ours[0], ours[1], count
    blocks = -(-data_bytes // 512)

    def fills(r):
        return r[2] is not None and r[0] > 0 and -(-r[2] * (4 * r[0] + r[1]) * word // 512) == blocks

    def holds(r):
        return r[2] is not None and r[0] > 0 and data_bytes // ((4 * r[0] + r[1]) * word) >= r[2]

    chosen, how = next(((r, how) for test, how in ((fills, "fill"), (holds, "fit in")) for r in (ours, theirs)
                        if test(r)), (ours, None))
    why = f"the reading whose frames {how} the data section" if how else "neither fits the data section"
    _warn(notes, f"{where}: points, analog words per frame, frames: parameters say {ours}, header {theirs}; "
                 f"read {chosen[0]} points x {chosen[2]} frames ({why})")
    return chosen


def _point_labels(params, n_points, where, notes):
    """(unique labels, {renamed: label in the file}, (P,) bool model output) of the points."""
    found = _labels(params, n_points, where, notes)
    labels, renamed = unique_labels(found)
    if renamed:  # files from several vendors repeat labels (two RANK, unlabelled 100000s): read, not refused
        _warn(notes, f"{where}: repeated point labels {sorted(set(renamed.values()))}; read the later ones as "
                     f"{list(renamed)} (meta['renamed_labels'])")
    outputs: set[str] = set()
    for name in _MODEL_OUTPUTS:
        p = params.get(f"POINT:{name}")
        if p is not None:
            outputs.update(s for s in cp.strings(p) if s)
    return labels, renamed, np.array([lab in outputs for lab in found], dtype=bool)


def _decode_points(words, cols, is_float, proc, unit, step):
    """xyz (T, K, 3) m, residual (T, K) m, visible (T, K), filled (T, K) of the kept columns, whole-array
    numpy in cache-sized slabs of frames.

    filled: seen with residual 0, the C3D mark of an interpolated (modelled) point, when the file records
    residuals at all (some seen sample has one above 0); writers that leave the residual 0 everywhere
    mark nothing.
    """
    count, n_points = words.shape[:2]
    K = n_points if cols is None else len(cols)
    xyz = np.empty((count, K, 3))
    residual = np.empty((count, K))
    visible = np.empty((count, K), dtype=bool)
    filled = np.empty((count, K), dtype=bool)
    slab = max(1, (1 << 18) // (4 * n_points))  # ~1 MB of words per slab
    for a in range(0, count, slab):
        w = words[a:a + slab] if cols is None else words[a:a + slab, cols]
        if is_float and proc == "dec":
            w = cp.dec_to_float32(w)
        _decode_slab(w, is_float, unit, step, xyz[a:a + slab], residual[a:a + slab], visible[a:a + slab],
                     filled[a:a + slab])
    if np.count_nonzero(visible) == np.count_nonzero(filled):  # no seen sample with a residual: none recorded
        filled[:] = False
    return xyz, residual, visible, filled


def _flagged_but_measured(w, is_float, proc, unit, step):
    """(positions (T, K, 3) m, seen (T, K)) of a file whose every fourth word is negative while its
    coordinates look measured: finite, not a gap's (0, 0, 0), and moving between frames for every
    marker seen twice or more (a writer's -1 in every residual). None when they do not look measured."""
    if is_float and proc == "dec":
        w = cp.dec_to_float32(w)
    if len(w) < 2 or not (w[..., 3] < 0).all():
        return None
    xyz = w[..., :3].astype(np.float64) * (unit if is_float else step)
    with np.errstate(invalid="ignore"):
        seen = np.isfinite(xyz).all(axis=2) & (xyz != 0).any(axis=2)
    lo = np.where(seen[..., None], xyz, np.inf).min(axis=0)
    hi = np.where(seen[..., None], xyz, -np.inf).max(axis=0)
    moves = (hi > lo).any(axis=1)  # (K,)
    if not moves.any() or not (moves | (seen.sum(axis=0) < 2)).all():
        return None
    return np.where(seen[..., None], xyz, np.nan), seen


def _usable(param, from_header, ok, name, where, notes):
    """The parameter's value if finite and ok, else the header's (with a warning), else None."""
    good = lambda v: v is not None and math.isfinite(v) and ok(v)  # noqa: E731
    if good(param):
        return param
    if good(from_header):
        if param is not None:
            _warn(notes, f"{where}: {name} is {param}; using the header's {from_header}")
        return from_header
    return None


def _analog_words(params, proc, header, rate) -> tuple[int, int]:
    """(analog words per frame from ANALOG:USED x samples per frame, the header's analog count)."""
    used = _scalar_uint(params, "ANALOG:USED", proc)
    if used is None:
        return header.analog_count, header.analog_count
    if used == 0:
        return 0, header.analog_count
    a_rate = _scalar_float(params, "ANALOG:RATE", proc)
    per = header.analog_per_frame
    if a_rate is not None and math.isfinite(a_rate) and a_rate > 0 and a_rate / rate < 2**20:
        per = int(a_rate / rate)
    return used * per, header.analog_count


def _frame_range(params, proc, header, where, notes) -> tuple[int, int | None]:
    """(first frame number, frame count or None for 'whatever the data section holds')."""
    first, last = header.first_frame, header.last_frame
    count = last - first + 1
    capped = last == _U16 or first == _U16
    start = _frame_field(params.get("TRIAL:ACTUAL_START_FIELD"), proc)
    end = _frame_field(params.get("TRIAL:ACTUAL_END_FIELD"), proc)
    if start is not None and end is not None and end >= start:
        n = end - start + 1
        if n != count and (count <= 0 or capped or n > _U16):
            return start, n
    long_frames = _scalar_float(params, "POINT:LONG_FRAMES", proc)
    if (long_frames is not None and math.isfinite(long_frames) and long_frames > max(count, 0)
            and (count <= 0 or capped) and long_frames < 2**31):
        return first, int(long_frames)
    if count <= 0:
        _warn(notes, f"{where}: header frame range {first}..{last} is empty; reading every frame the data holds")
        return max(first, 0), None
    if capped:
        return first, None  # 16-bit header saturated and nothing better: trust the data length
    return first, count


def _drop_padding(buf, offset, n_frames, frame_bytes) -> int:
    """Frames held, not counting all-zero frames that lie in the final 512-byte block (its padding).

    Only used when the header's frame count is missing or exceeds the data: then an all-zero
    frame in the last block is padding, not a frame of markers at the origin.
    """
    tail = len(buf) - 512
    while n_frames > 0:
        start = offset + (n_frames - 1) * frame_bytes
        if start < tail or any(buf[start:start + frame_bytes]):
            break
        n_frames -= 1
    return n_frames


def _decode_slab(w, is_float, unit, step, xyz, residual, visible, zero) -> None:
    """Decode (t, K, 4) point words into xyz (t, K, 3) metres, residual (t, K) metres, visible (t, K) and
    zero (t, K): seen with a residual of 0.

    Float files: the fourth word is the float of an integer, residual = low byte x step;
    int(w4) >= 0 exactly when -1 < w4 < 2^31 (NaN fails both), the c3d package's gap test.
    Integer files: 16-bit words, coordinates = int x scale. NaN / inf coordinates are gaps too.
    """
    # dtype=float64: with NumPy >= 2, float32 x Python float would otherwise compute in float32
    np.multiply(w[..., :3], unit if is_float else step, out=xyz, dtype=np.float64)
    w4 = w[..., 3]
    if is_float:
        np.greater(w4, -1.0, out=visible)
        visible &= w4 < 2.0**31
        with np.errstate(invalid="ignore"):  # casts of gap words are masked below
            last = w4.astype(np.int32)
        if not np.isfinite(xyz.sum()):  # float32 x unit cannot overflow float64: a NaN/inf is there
            with np.errstate(invalid="ignore"):
                visible &= np.isfinite(xyz[..., 0] + xyz[..., 1] + xyz[..., 2])
    else:
        np.greater_equal(w4, 0, out=visible)
        last = w4
    np.multiply(np.bitwise_and(last, 0xFF), step, out=residual, dtype=np.float64)
    gaps = ~visible
    residual[gaps] = np.nan
    np.equal(residual, 0.0, out=zero)  # NaN at the gaps: seen samples only
    for c in range(3):  # per coordinate: a (t, K) mask on a (t, K) view is ~2x faster than on (t, K, 3)
        xyz[..., c][gaps] = np.nan


def _point_words(buf, offset, count, frame_words, n_points, proc, is_float) -> np.ndarray:
    """(T, P, 4) view of the point words, skipping analog words between frames.

    float32 (INTEL / MIPS floats), uint32 (DEC floats, converted slab by slab), or int16.
    """
    n = count * frame_words
    if is_float:
        dtype = {"dec": "<u4", "mips": ">f4"}.get(proc, "<f4")
    else:
        dtype = ">i2" if proc == "mips" else "<i2"
    flat = np.frombuffer(buf, dtype=dtype, count=n, offset=offset).reshape(count, frame_words)
    return flat[:, :4 * n_points].reshape(count, n_points, 4)


# ============================================================================ writing

def write_c3d(stream: MarkerStream, path: str | os.PathLike) -> None:
    """Write a MarkerStream as a C3D file (INTEL, float format, POINT:UNITS mm), atomically.

    Gaps are written as xyz 0 with a fourth word of -1; filled points (cleaning, or read as
    interpolated) with residual 0, the C3D mark for interpolated data, so `filled` survives a round
    trip. Residuals keep their resolution: |POINT:SCALE| is the stream's own residual step
    (meta['residual_resolution'], e.g. from a C3D it was read from) when the residuals fit in 8 bits
    of it, else max residual / 255; a measured residual below half a step is written as one step, as
    0 means interpolated (unless the stream has neither residuals nor filled points: then all are 0).
    The first frame is the stream's (1 unless it says otherwise). A stream never seen is written too.
    More than 255 points use POINT:LABELS2..; more than 65535 frames (or frame numbers) use
    TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD and POINT:LONG_FRAMES.
    """
    path = Path(path)
    where = str(path)
    if not isinstance(stream, MarkerStream):
        raise TypeError(f"{where}: expected a MarkerStream to write, got {type(stream).__name__}")
    T, M = stream.n_frames, stream.n_markers
    if M == 0:
        raise MarkerDataError(f"{where}: cannot write a C3D file without markers")
    if T == 0:
        raise MarkerDataError(f"{where}: cannot write a C3D file without frames")
    first = stream.first_frame
    if first < 0 or first + T - 1 >= 2**32:
        raise MarkerDataError(f"{where}: frame numbers {first}..{first + T - 1} do not fit a C3D file")
    labels = [lab.encode("utf-8") for lab in stream.labels]
    long_labels = [lab.decode() for lab in labels if len(lab) > 255]
    if long_labels:
        raise MarkerDataError(f"{where}: marker labels longer than 255 bytes: {long_labels[:3]}")

    gaps = ~stream.present
    data = np.empty((T, M, 4), dtype="<f4")  # x, y, z in mm; the fourth word
    for c in range(3):  # per coordinate: long inner loops, no (T, M, 3) temporaries
        col = data[..., c]
        np.multiply(stream.positions[..., c], 1000.0, out=col, casting="same_kind")
        col[gaps] = 0.0  # a gap is stored as 0, 0, 0 with a fourth word of -1
    with np.errstate(over="ignore", invalid="ignore"):
        too_far = ~gaps & ~np.isfinite(data[..., 0] + data[..., 1] + data[..., 2])  # past float32 mm
    if too_far.any():
        t, m = np.argwhere(too_far)[0]
        raise MarkerDataError(f"{where}: marker {stream.labels[m]} at frame {t} is too far out to store")
    step_mm, res_byte = _residual_bytes(stream)
    res_byte[gaps] = -1.0
    data[..., 3] = res_byte

    scale = np.float32(-step_mm)
    rate = np.float32(stream.rate)
    params = _parameter_section(stream, labels, T, first, scale, rate, where)
    data_block = 2 + len(params) // 512
    header = _header_block(M, first, T, scale, rate, data_block)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header)
        fh.write(params)
        # No padding after the last frame: readers that count frames from the file size
        # (ezc3d past 65535 frames) would read padding as frames; C3D readers accept a short last block.
        fh.write(memoryview(data).cast("B"))


def _residual_bytes(stream: MarkerStream) -> tuple[float, np.ndarray]:
    """(|POINT:SCALE| in mm, (T, M) float32 residual counts 0..255) that keep the residuals; filled
    samples 0, measured ones 1..255 whenever a 0 would otherwise be read as interpolated."""
    T, M = stream.n_frames, stream.n_markers
    measured = stream.visible & ~stream.filled
    if stream.residual is None:
        r_mm = np.zeros((T, M))
    else:
        ok = measured & np.isfinite(stream.residual)
        r_mm = np.where(ok, np.maximum(stream.residual, 0.0) * 1000.0, 0.0)
    biggest = float(r_mm.max()) if r_mm.size else 0.0
    own = stream.meta.get("residual_resolution")
    own_mm = float(own) * 1000.0 if isinstance(own, (int, float)) and math.isfinite(own) and own > 0 else None
    if own_mm is not None and biggest <= 255.0 * own_mm * (1 + 1e-6):
        step = own_mm  # the source's own resolution: residual counts round-trip exactly
    elif biggest > 0:
        step = float(np.float32(biggest / 255.0))
        while step * 255.0 < biggest:  # float32 rounding must not push the maximum past 255
            step = float(np.nextafter(np.float32(step), np.float32(np.inf)))
    else:
        step = own_mm or 0.01
    step = float(np.float32(step))
    counts = np.clip(np.rint(r_mm / step), 0, 255).astype(np.float32)
    if stream.filled.any() or counts.any():  # a reader takes residual 0 for interpolated
        np.maximum(counts, measured, out=counts)
    return step, counts


def _header_block(n_points, first, n_frames, scale, rate, data_block) -> bytes:
    last = first + n_frames - 1
    head = struct.pack("<BBHHHHHfHHf", 2, 0x50, n_points, 0, min(first, _U16), min(last, _U16), 0,
                       float(scale), data_block, 0, float(rate))
    return head + b"\x00" * (512 - len(head))


def _param(gid: int, name: str, bpe: int, dims, data: bytes, desc: str = "") -> bytes:
    nm, ds = name.encode("ascii"), desc.encode("ascii")
    body = struct.pack("<bB", bpe, len(dims)) + bytes(dims) + data + bytes([len(ds)]) + ds
    if len(body) + 2 > 32767:
        raise ValueError(f"C3D parameter {name} too large ({len(body)} bytes)")
    return struct.pack("<bb", len(nm), gid) + nm + struct.pack("<h", 2 + len(body)) + body


def _group(gid: int, name: str, desc: str = "") -> bytes:
    nm, ds = name.encode("ascii"), desc.encode("ascii")
    body = bytes([len(ds)]) + ds
    return struct.pack("<bb", len(nm), -gid) + nm + struct.pack("<h", 2 + len(body)) + body


def _i16(*values) -> bytes:
    return np.array(values, dtype=np.int64).astype("<u2").tobytes()


def _f32(*values) -> bytes:
    return np.array(values, dtype="<f4").tobytes()


def _text(gid: int, name: str, text: str, desc: str = "") -> bytes:
    raw = text.encode("utf-8")
    return _param(gid, name, -1, [len(raw)], raw, desc)


def _parameter_section(stream, labels, n_frames, first, scale, rate, where, data_block: int = 0) -> bytes:
    """The parameter section, padded to whole blocks; built twice (its size fixes POINT:DATA_START)."""
    last = first + n_frames - 1
    recs = [_group(1, "POINT", "3-D point parameters")]
    recs.append(_param(1, "USED", 2, [], _i16(len(labels)), "Number of 3-D points"))
    recs.append(_param(1, "SCALE", 4, [], _f32(scale), "3-D scale factor (negative: float data)"))
    recs.append(_param(1, "RATE", 4, [], _f32(rate), "3-D frame rate in Hz"))
    recs.append(_param(1, "DATA_START", 2, [], _i16(data_block), "Number of first block of data"))
    recs.append(_param(1, "FRAMES", 2, [], _i16(min(n_frames, _U16)), "Number of frames"))
    if n_frames > _U16:
        recs.append(_param(1, "LONG_FRAMES", 4, [], _f32(n_frames), "Number of frames (> 65535)"))
    recs.append(_text(1, "UNITS", "mm", "3-D units"))
    width = max(1, max(len(b) for b in labels))
    per = min(255, 32000 // width)  # a parameter record must stay under 32767 bytes
    for k, i in enumerate(range(0, len(labels), per)):
        chunk = labels[i:i + per]
        raw = b"".join(b.ljust(width) for b in chunk)
        recs.append(_param(1, "LABELS" if k == 0 else f"LABELS{k + 1}", -1, [width, len(chunk)], raw, "Point labels"))
    recs += [_group(2, "ANALOG", "Analog data parameters"),
             _param(2, "USED", 2, [], _i16(0), "Number of analog channels"),
             _param(2, "RATE", 4, [], _f32(0.0), "Analog sample rate"),
             _param(2, "GEN_SCALE", 4, [], _f32(1.0), "Analog general scale factor")]
    recs += [_group(3, "TRIAL", "Trial parameters"),
             _param(3, "ACTUAL_START_FIELD", 2, [2], _i16(first & 0xFFFF, first >> 16), "First frame"),
             _param(3, "ACTUAL_END_FIELD", 2, [2], _i16(last & 0xFFFF, last >> 16), "Last frame")]
    recs += [_group(4, "MANUFACTURER", "Writer of this file"),
             _text(4, "COMPANY", "articap"), _text(4, "SOFTWARE", "articap"), _text(4, "VERSION_LABEL", _version())]
    body = b"".join(recs)
    n_blocks = -(-(4 + len(body)) // 512)
    if n_blocks > 255:
        raise MarkerDataError(f"{where}: {len(labels)} marker labels do not fit a C3D parameter section")
    if data_block != 2 + n_blocks:  # the value does not change the size: one rebuild settles it
        return _parameter_section(stream, labels, n_frames, first, scale, rate, where, 2 + n_blocks)
    section = bytes([1, 0x50, n_blocks, 84]) + body
    return section + b"\x00" * (n_blocks * 512 - len(section))


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("articap")
    except PackageNotFoundError:  # not installed (running from a checkout)
        return "0.1.0"
