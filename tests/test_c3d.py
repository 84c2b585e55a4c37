"""C3D reader and writer: real files, format variants against the `c3d` and `ezc3d` packages,
round trips, bad input.

The c3d.org sample suite is not on this machine, so its variants (DEC / SGI-MIPS processors,
integer format, cm / m units, LABELS2, more than 65535 frames, ...) are built here by `_build`,
a small spec-level C3D encoder independent of articap's writer; each variant is then read by
articap, the `c3d` package and `ezc3d` (where they can read it) and compared to 1e-6 m.
"""
from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest
from conftest import shared_data

from articap.capture.formats import read_markers, write_markers
from articap.capture.formats.c3d import C3DWarning, read_c3d, write_c3d
from articap.capture.stream import MarkerStream
from articap.errors import ArticapError, CaptureFormatError, MarkerDataError

c3d = pytest.importorskip("c3d")
try:
    import ezc3d
except ImportError:  # second opinion only; the c3d-package comparisons still run
    ezc3d = None

def _f32(x):
    return float(np.float32(x))  # POINT:SCALE as stored (32-bit float)


F32 = 1e-7  # float32 millimetres hold |x| <= 1.6 m to better than 0.1 micrometre, in metres
UM = 1e-6  # 1 micrometre, the agreement bar against the reference readers, in metres
UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


# =============================================================== a spec-level C3D encoder

def _floats(values, proc) -> bytes:
    v = np.asarray(values, dtype=np.float32).ravel()
    if proc == "mips":
        return v.astype(">f4").tobytes()
    if proc == "dec":
        # a DEC F-float has the bits of the IEEE float of 4x its value, 16-bit halves swapped
        u = (v * np.float32(4.0)).view(np.uint32)
        return ((u >> np.uint32(16)) | (u << np.uint32(16))).astype("<u4").tobytes()
    return v.astype("<f4").tobytes()


def _ints(values, proc) -> bytes:
    v = np.asarray(values, dtype=np.int64).ravel().astype(np.uint16)
    return v.astype(">u2" if proc == "mips" else "<u2").tobytes()


def _record(gid, name, proc, bpe=None, dims=(), data=b""):
    order = ">" if proc == "mips" else "<"
    nm = name.encode()
    if bpe is None:  # a group
        body = b"\x00"
        return struct.pack("bb", len(nm), -gid) + nm + struct.pack(order + "h", 2 + len(body)) + body
    body = struct.pack("bB", bpe, len(dims)) + bytes(dims) + data + b"\x00"
    return struct.pack("bb", len(nm), gid) + nm + struct.pack(order + "h", 2 + len(body)) + body


def _strings(strings):
    width = max(1, max(len(s) for s in strings))
    return -1, (width, len(strings)), b"".join(s.encode().ljust(width) for s in strings)


def _build(path, xyz, word4, *, proc="intel", fmt="float", scale=-0.1, rate=100.0, units="mm",
           labels="auto", label_chunk=255, analog=(0, 0), first=1, trial="words", header=None,
           extra=(), drop=(), truncate_frames=None, long_frames=None):
    """Write a C3D file by the book.

    xyz : (T, P, 3) float, in `units`;  word4 : (T, P) int, (cameras << 8) | residual count, < 0 gap
    trial : 'words' (two 16-bit words, dims [2]), 'words12' (dims [1, 2]), 'int32', 'float' or None
    header : dict overriding header fields; extra : (group, name, bpe, dims, raw) records to add;
    drop : parameter names ('POINT:LABELS', ...) to leave out
    """
    T, P, _ = xyz.shape
    n_ch, per = analog
    is_float = fmt == "float"
    scale = -abs(scale) if is_float else abs(scale)
    last = first + T - 1
    F = lambda *v: (4, (), _floats(v, proc))  # noqa: E731
    I = lambda *v: (2, (), _ints(v, proc))  # noqa: E731
    params = {
        ("POINT", "USED"): I(P), ("POINT", "SCALE"): F(scale), ("POINT", "RATE"): F(rate),
        ("POINT", "DATA_START"): None, ("POINT", "FRAMES"): I(min(T, 65535)),
        ("POINT", "UNITS"): (-1, (len(units),), units.encode()),
        ("ANALOG", "USED"): I(n_ch), ("ANALOG", "GEN_SCALE"): F(1.0),
    }
    if n_ch:  # (the c3d package decodes a DEC 0.0 as -1.7e38, so no ANALOG:RATE without analog)
        params[("ANALOG", "RATE")] = F(rate * per)
        # ezc3d crashes (segfault) on analog channels without SCALE / OFFSET
        params[("ANALOG", "LABELS")] = _strings([f"ch{i}" for i in range(n_ch)])
        params[("ANALOG", "SCALE")] = (4, (n_ch,), _floats(np.ones(n_ch), proc))
        params[("ANALOG", "OFFSET")] = (2, (n_ch,), _ints(np.zeros(n_ch), proc))
    if labels == "auto":
        labels = [f"P{i:03d}" for i in range(P)]
    if labels is not None:
        for k, i in enumerate(range(0, P, label_chunk)):
            params[("POINT", "LABELS" if k == 0 else f"LABELS{k + 1}")] = _strings(labels[i:i + label_chunk])
    if long_frames is not None:
        params[("POINT", "LONG_FRAMES")] = F(long_frames)
    if trial:
        for name, v in (("ACTUAL_START_FIELD", first), ("ACTUAL_END_FIELD", last)):
            if trial == "words":
                params[("TRIAL", name)] = (2, (2,), _ints([v & 0xFFFF, v >> 16], proc))
            elif trial == "words12":
                params[("TRIAL", name)] = (2, (1, 2), _ints([v & 0xFFFF, v >> 16], proc))
            elif trial == "int32":
                params[("TRIAL", name)] = (4, (1,), struct.pack(">I" if proc == "mips" else "<I", v))
            elif trial == "float":
                params[("TRIAL", name)] = (4, (1,), _floats([v], proc))
    for g, n, bpe, dims, raw in extra:
        params[(g, n)] = (bpe, tuple(dims), raw)
    for key in drop:
        params.pop(tuple(key.split(":")), None)
    gids = {}
    for g, _ in params:
        gids.setdefault(g, len(gids) + 1)

    def section(data_block):
        recs = [_record(gid, g, proc) for g, gid in gids.items()]
        for (g, n), v in params.items():
            v = v or (2, (), _ints([data_block], proc))
            recs.append(_record(gids[g], n, proc, *v))
        body = b"".join(recs)
        nb = -(-(4 + len(body)) // 512)
        sec = bytes([1, 0x50, nb, {"intel": 84, "dec": 85, "mips": 86}[proc]]) + body
        return sec + b"\x00" * (nb * 512 - len(sec))

    sec = section(0)
    data_block = 2 + len(sec) // 512
    sec = section(data_block)
    h = dict(point_count=P, analog_count=n_ch * per, first=min(first, 65535), last=min(last, 65535),
             scale=scale, data_block=data_block, per=per, rate=rate)
    h.update(header or {})
    order = ">" if proc == "mips" else "<"
    head = (bytes([2, 0x50]) + struct.pack(order + "HHHHH", h["point_count"], h["analog_count"], h["first"],
                                           h["last"], 0)
            + _floats([h["scale"]], proc) + struct.pack(order + "HH", h["data_block"], h["per"])
            + _floats([h["rate"]], proc))
    head += b"\x00" * (512 - len(head))

    word4 = np.asarray(word4, dtype=np.int64)
    if is_float:
        pts = np.concatenate([np.asarray(xyz, np.float32), word4[..., None].astype(np.float32)], axis=2)
        pts = np.frombuffer(_floats(pts, proc), dtype=np.uint8).reshape(T, -1)
        ana = np.frombuffer(_floats(np.zeros((T, n_ch * per)) + 0.5, proc), dtype=np.uint8).reshape(T, -1)
    else:
        q = np.rint(np.asarray(xyz) / scale).astype(np.int64)
        pts = np.concatenate([q, word4[..., None]], axis=2)
        pts = np.frombuffer(_ints(pts, proc), dtype=np.uint8).reshape(T, -1)
        ana = np.frombuffer(_ints(np.full((T, n_ch * per), 7), proc), dtype=np.uint8).reshape(T, -1)
    frames = np.concatenate([pts, ana], axis=1)
    if truncate_frames is not None:
        frames = frames[:truncate_frames]
    data = frames.tobytes()
    data += b"\x00" * ((-len(data)) % 512)
    path.write_bytes(head + sec + data)
    return path


def _scene(rng, T=40, P=6, gap=0.2, units="mm"):
    """Marker coordinates (in `units`, |x| ~ 1.5 m), fourth words with residual counts and camera bits."""
    xyz = rng.uniform(-1500, 1500, size=(T, P, 3)) * 1e-3 / UNIT[units]
    res = rng.integers(0, 256, size=(T, P))
    cams = rng.integers(0, 128, size=(T, P))
    word4 = (cams << 8) | res
    word4[rng.random((T, P)) < gap] = -1
    return xyz, word4


# =============================================================== the reference readers

def _c3d_points(path):
    """(T, P, 3) float64 file units with NaN at gaps, (T, P) residual (file units), first frame."""
    with warnings.catch_warnings(), open(path, "rb") as fh:
        warnings.simplefilter("ignore")
        r = c3d.Reader(fh)
        frames = [p.copy() for _, p, _ in r.read_frames()]
        first = r.first_frame
    pts = np.array(frames, dtype=np.float64)
    xyz = pts[..., :3].copy()
    gap = pts[..., 3] < 0
    xyz[gap] = np.nan
    res = np.where(gap, np.nan, pts[..., 3])
    return xyz, res, first


def _ezc3d_points(path):
    e = ezc3d.c3d(str(path))
    return e["data"]["points"][:3].transpose(2, 1, 0).astype(np.float64)


def _assert_close_nan(a, b, atol):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b)), "gaps differ"
    ok = ~np.isnan(a)
    if ok.any():
        assert np.abs(a[ok] - b[ok]).max() <= atol


def _read_quiet(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", C3DWarning)
        return read_c3d(path, **kw)


# =============================================================== real files

REAL = [  # file, rate, points, frames, first frame, processor, format (README of ../shared/data/c3d)
    ("Vicon.c3d", 100, 51, 580, 1, "intel", "float"),
    ("Qualisys.c3d", 200, 55, 340, 705, "intel", "float"),
    ("BTS.c3d", 100, 22, 675, 1, "intel", "float"),
    ("Optotrak.c3d", 30, 54, 29, 1, "intel", "float"),
    ("read_NOTworking2.c3d", 25, 23, 670, 0, "dec", "int"),
]


@pytest.mark.parametrize("name,rate,points,frames,first,proc,fmt", REAL)
def test_real_file_counts_match_the_readme(name, rate, points, frames, first, proc, fmt):
    s = _read_quiet(shared_data("c3d", name))
    assert (s.rate, s.n_markers, s.n_frames, s.first_frame) == (rate, points, frames, first)
    assert (s.meta["processor"], s.meta["format"], s.meta["units"].strip()) == (proc, fmt, "mm")
    assert s.meta["source"].endswith(name)


@pytest.mark.parametrize("name", [r[0] for r in REAL])
def test_real_file_agrees_with_c3d_and_ezc3d_to_a_micrometre(name):
    path = shared_data("c3d", name)
    s = _read_quiet(path)
    xyz, res, _ = _c3d_points(path)
    _assert_close_nan(s.positions, xyz * 1e-3, UM)  # mm -> m; gaps where c3d's residual is -1
    _assert_close_nan(s.residual, res * 1e-3, 1e-7)  # c3d keeps residuals in float32
    if ezc3d is not None:
        _assert_close_nan(s.positions, _ezc3d_points(path) * 1e-3, UM)


def test_real_gap_fractions_and_residuals_are_as_documented():
    vicon = _read_quiet(shared_data("c3d", "Vicon.c3d"))
    assert 0.005 < 1 - vicon.visible.mean() < 0.02  # ~1 % gaps
    bts = _read_quiet(shared_data("c3d", "BTS.c3d"))
    assert 0.45 < 1 - bts.visible.mean() < 0.6  # ~52 % gaps
    q = _read_quiet(shared_data("c3d", "Qualisys.c3d"))
    step = abs(q.meta["point_scale"]) * 1e-3
    counts = q.residual[q.visible] / step
    np.testing.assert_allclose(counts, np.rint(counts), atol=1e-6)  # whole counts of |POINT:SCALE|
    assert counts.min() == 0 and counts.max() == 63
    assert q.meta["writer"] == "Qualisys Track Manager" and vicon.meta["writer"] == "Vicon Nexus"
    assert np.isnan(vicon.positions[~vicon.visible]).all() and np.isnan(vicon.residual[~vicon.visible]).all()


def test_real_gaps_are_exactly_where_the_fourth_word_is_negative():
    path = shared_data("c3d", "BTS.c3d")
    s = _read_quiet(path)
    raw = path.read_bytes()
    w = np.frombuffer(raw, "<f4", offset=(raw[16] | raw[17] << 8) * 512 - 512, count=675 * (22 * 4 + 440))
    word4 = w.reshape(675, -1)[:, :88].reshape(675, 22, 4)[..., 3]
    assert np.array_equal(s.visible, word4 >= 0)


def test_truncated_optotrak_reads_what_is_there_and_warns():
    with pytest.warns(C3DWarning, match="holds 29 of the 1149 frames"):
        s = read_c3d(shared_data("c3d", "Optotrak.c3d"))
    assert s.n_frames == 29 and s.meta["frames_claimed"] == 1149
    assert any("29 of the 1149" in w for w in s.meta["warnings"])


@pytest.mark.parametrize("name", [r[0] for r in REAL])
def test_lenient_parser_matches_the_c3d_package_on_real_files(name):
    from articap.capture.formats import c3d_params as cp

    raw = shared_data("c3d", name).read_bytes()
    proc = cp.PROCESSORS[cp.processor_of(raw, raw[0])]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import io

        header, params = cp.from_c3d_reader(c3d.Reader(io.BytesIO(raw)))
    ours, notes = cp.parse_lenient(raw, raw[0], proc)
    assert cp.parse_header(raw, proc) == header
    assert ours == params and notes == []


@pytest.mark.parametrize("name", ["Vicon.c3d", "Qualisys.c3d", "read_NOTworking2.c3d"])
def test_real_file_round_trip_is_exact_and_references_read_it_back(name, tmp_path):
    s = _read_quiet(shared_data("c3d", name))
    out = tmp_path / "copy.c3d"
    write_c3d(s, out)
    b = read_c3d(out)
    assert b.labels == s.labels and b.rate == s.rate and b.first_frame == s.first_frame
    assert np.array_equal(b.visible, s.visible) and np.array_equal(b.filled, s.filled)
    # float32 mm in the source file: metres -> mm -> float32 gives the same float32 back;
    # an integer file's ints x scale are stored to float32 resolution
    tol = 0 if s.meta["format"] == "float" else F32
    _assert_close_nan(b.positions, s.positions, tol)
    _assert_close_nan(b.residual, s.residual, 1e-12)  # same resolution, same counts
    xyz, res, first = _c3d_points(out)
    _assert_close_nan(xyz * 1e-3, b.positions, UM)
    _assert_close_nan(res * 1e-3, b.residual, 1e-7)
    assert first == s.first_frame
    if ezc3d is not None:
        _assert_close_nan(_ezc3d_points(out) * 1e-3, b.positions, UM)


# =============================================================== format variants

@pytest.mark.parametrize("proc", ["intel", "dec", "mips"])
@pytest.mark.parametrize("fmt", ["float", "int"])
def test_processor_and_format_variants_agree_with_c3d_and_ezc3d(proc, fmt, tmp_path, rng):
    xyz, word4 = _scene(rng)
    scale = 0.1 if fmt == "int" else 0.05
    if fmt == "int":
        xyz = np.clip(xyz, -3000, 3000)  # int16 x 0.1 mm
    path = _build(tmp_path / f"{proc}_{fmt}.c3d", xyz, word4, proc=proc, fmt=fmt, scale=scale)
    s = read_c3d(path)
    assert (s.meta["processor"], s.meta["format"]) == (proc, fmt)
    gap = word4 < 0
    assert np.array_equal(s.visible, ~gap)
    truth = np.where(gap[..., None], np.nan, xyz) * 1e-3
    resolution = scale / 2 * 1e-3 if fmt == "int" else F32  # half a count / float32
    _assert_close_nan(s.positions, truth, resolution * (1 + 1e-6))
    _assert_close_nan(s.residual, np.where(gap, np.nan, (word4 & 0xFF) * _f32(scale) * 1e-3), 1e-12)
    ref, res, _ = _c3d_points(path)
    _assert_close_nan(s.positions, ref * 1e-3, UM)
    if ezc3d is not None and proc != "mips":  # ezc3d does not read MIPS point data
        _assert_close_nan(s.positions, _ezc3d_points(path) * 1e-3, UM)


def test_dec_float_bits_decode_to_known_values():
    from articap.capture.formats.c3d_params import dec_to_float32

    # DEC F-floats as stored (little-endian 16-bit words): 1.0 = 0x4080 0x0000, -2.5 = 0xC120 0x0000
    raw = np.frombuffer(b"\x80\x40\x00\x00" + b"\x20\xc1\x00\x00", dtype="<u4")
    np.testing.assert_array_equal(dec_to_float32(raw), [1.0, -2.5])


@pytest.mark.parametrize("units", ["cm", "m"])
def test_units_cm_and_m_are_converted_to_metres(units, tmp_path, rng):
    xyz, word4 = _scene(rng, units=units)
    path = _build(tmp_path / f"{units}.c3d", xyz, word4, units=units, scale=0.01)
    s = read_c3d(path)
    assert s.meta["units"] == units
    truth = np.where(word4[..., None] < 0, np.nan, xyz) * UNIT[units]
    _assert_close_nan(s.positions, truth, F32)
    _assert_close_nan(s.residual, np.where(word4 < 0, np.nan, (word4 & 0xFF) * _f32(0.01) * UNIT[units]), 1e-12)
    ref, _, _ = _c3d_points(path)
    _assert_close_nan(s.positions, ref * UNIT[units], UM)


def test_more_than_255_points_take_labels2_and_agree_with_references(tmp_path, rng):
    xyz, word4 = _scene(rng, T=5, P=600)
    labels = [f"marker_{i}" for i in range(600)]
    path = _build(tmp_path / "many.c3d", xyz, word4, labels=labels, label_chunk=255)
    s = read_c3d(path)
    assert s.labels == tuple(labels)
    _assert_close_nan(s.positions, _c3d_points(path)[0] * 1e-3, UM)
    if ezc3d is not None:
        _assert_close_nan(s.positions, _ezc3d_points(path) * 1e-3, UM)


@pytest.mark.parametrize("layout", ["words", "words12", "int32", "float"])
def test_more_than_65535_frames_use_trial_fields_in_any_layout(layout, tmp_path, rng):
    T = 70_000
    xyz, word4 = _scene(rng, T=T, P=1, gap=0.01)
    path = _build(tmp_path / f"long_{layout}.c3d", xyz, word4, trial=layout, long_frames=None)
    s = read_c3d(path)
    assert s.n_frames == T and s.first_frame == 1
    _assert_close_nan(s.positions, np.where(word4[..., None] < 0, np.nan, xyz) * 1e-3, F32)
    if layout == "words":
        _assert_close_nan(s.positions, _c3d_points(path)[0] * 1e-3, UM)


def test_long_frames_parameter_counts_frames_when_trial_fields_are_absent(tmp_path, rng):
    T = 66_000
    xyz, word4 = _scene(rng, T=T, P=1, gap=0.0)
    path = _build(tmp_path / "longframes.c3d", xyz, word4, trial=None, long_frames=T)
    assert read_c3d(path).n_frames == T


def test_first_frame_past_65535_comes_from_actual_start_field(tmp_path, rng):
    xyz, word4 = _scene(rng, T=10, P=2)
    path = _build(tmp_path / "late.c3d", xyz, word4, first=100_000)
    s = read_c3d(path)
    assert (s.first_frame, s.n_frames) == (100_000, 10)


def test_missing_point_labels_are_named_m000(tmp_path, rng):
    xyz, word4 = _scene(rng, P=3)
    path = _build(tmp_path / "nolabels.c3d", xyz, word4, labels=None)
    with pytest.warns(C3DWarning, match="no POINT:LABELS"):
        s = read_c3d(path)
    assert s.labels == ("M000", "M001", "M002")


def test_short_data_block_reads_the_frames_present_and_agrees_with_c3d(tmp_path, rng):
    xyz, word4 = _scene(rng, T=50, P=4)
    path = _build(tmp_path / "short.c3d", xyz, word4, truncate_frames=31)  # + zero padding to 512 bytes
    with pytest.warns(C3DWarning, match="holds 31 of the 50 frames"):
        s = read_c3d(path)
    assert s.n_frames == 31  # the padding's all-zero 32nd frame is not data
    # the c3d package reads the padding as a 32nd frame of markers at the origin
    _assert_close_nan(s.positions, _c3d_points(path)[0][:31] * 1e-3, UM)


@pytest.mark.parametrize("fmt", ["float", "int"])
def test_analog_channels_are_skipped(fmt, tmp_path, rng):
    xyz, word4 = _scene(rng, T=30, P=5)
    xyz = np.clip(xyz, -3000, 3000)
    path = _build(tmp_path / f"analog_{fmt}.c3d", xyz, word4, fmt=fmt, analog=(7, 10))
    s = read_c3d(path)
    assert s.meta["analog_words_per_frame"] == 70
    ref = _c3d_points(path)[0] * 1e-3
    _assert_close_nan(s.positions, ref, UM)
    if ezc3d is not None:
        _assert_close_nan(s.positions, _ezc3d_points(path) * 1e-3, UM)


def test_model_outputs_are_dropped_by_default_and_kept_on_request(tmp_path, rng):
    xyz, word4 = _scene(rng, P=5, gap=0.0)
    labels = ["LASI", "RASI", "LKneeAngles", "LHipPower", "LANK"]
    extra = [("POINT", "ANGLES", *_strings(["LKneeAngles"])), ("POINT", "POWERS", *_strings(["LHipPower"]))]
    path = _build(tmp_path / "model.c3d", xyz, word4, labels=labels, extra=extra)
    s = read_c3d(path)
    assert s.labels == ("LASI", "RASI", "LANK")
    assert s.meta["model_outputs"] == ["LKneeAngles", "LHipPower"]
    np.testing.assert_allclose(s.positions, xyz[:, [0, 1, 4]] * 1e-3, atol=1e-9)
    every = read_c3d(path, model_outputs=True)
    assert every.labels == tuple(labels)


def test_residual_count_and_camera_bits_are_separated(tmp_path):
    xyz = np.ones((1, 3, 3))
    word4 = np.array([[(0x7F << 8) | 3, 0, -1]])  # all cameras + 3 counts; modelled (0); gap
    path = _build(tmp_path / "words.c3d", xyz, word4, scale=0.5)
    s = read_c3d(path)
    np.testing.assert_allclose(s.residual[0], [1.5e-3, 0.0, np.nan])
    assert s.visible[0].tolist() == [True, True, False]


def test_c3d_package_refusal_falls_back_to_the_lenient_parser(tmp_path, rng):
    # header scale differs from POINT:SCALE: the c3d package asserts, the file is still readable
    xyz, word4 = _scene(rng, P=3)
    path = _build(tmp_path / "odd_header.c3d", xyz, word4, scale=0.1, header={"scale": -0.2})
    with pytest.warns(C3DWarning, match="parsed them leniently"):
        s = read_c3d(path)
    assert s.meta["parameter_parser"] == "lenient"
    _assert_close_nan(s.positions, np.where(word4[..., None] < 0, np.nan, xyz) * 1e-3, F32)
    np.testing.assert_allclose(s.residual[s.visible], (word4[s.visible] & 0xFF) * _f32(0.1) * 1e-3)  # POINT:SCALE wins
    if ezc3d is not None:
        _assert_close_nan(s.positions, _ezc3d_points(path) * 1e-3, UM)


@pytest.mark.parametrize("wrong", ["header", "parameter"])
def test_point_count_disagreement_uses_the_count_that_fits_the_data(wrong, tmp_path, rng):
    xyz, word4 = _scene(rng, T=20, P=4)
    if wrong == "header":
        path = _build(tmp_path / "h.c3d", xyz, word4, header={"point_count": 9})
    else:
        path = _build(tmp_path / "p.c3d", xyz, word4, extra=[("POINT", "USED", 2, (), _ints([9], "intel"))])
    with pytest.warns(C3DWarning, match="parameters say"):
        s = read_c3d(path)
    assert s.n_markers == 4 and s.n_frames == 20
    _assert_close_nan(s.positions, np.where(word4[..., None] < 0, np.nan, xyz) * 1e-3, F32)


def test_unusable_point_rate_or_scale_parameter_falls_back_to_the_header(tmp_path, rng):
    xyz, word4 = _scene(rng, P=2)
    path = _build(tmp_path / "rate0.c3d", xyz, word4, rate=0.0, header={"rate": 120.0})
    with pytest.warns(C3DWarning, match="POINT:RATE is 0.0; using the header's 120.0"):
        assert read_c3d(path).rate == 120.0
    path = _build(tmp_path / "scale0.c3d", xyz, word4, scale=0.0, header={"scale": -0.5})
    with pytest.warns(C3DWarning, match="POINT:SCALE is -?0.0; using the header's -0.5"):
        s = read_c3d(path)
    _assert_close_nan(s.positions, np.where(word4[..., None] < 0, np.nan, xyz) * 1e-3, F32)


def test_duplicate_parameter_is_read_leniently_keeping_the_first(tmp_path, rng):
    xyz, word4 = _scene(rng, P=2)
    path = _build(tmp_path / "dup_param.c3d", xyz, word4, extra=[("POINT", "DUMMY", 2, (), b"\x01\x00")])
    raw = bytearray(path.read_bytes())
    at = raw.index(b"DUMMY")
    raw[at:at + 5] = b"UNITS"  # a second POINT:UNITS after the first
    path.write_bytes(bytes(raw))
    s = _read_quiet(path)
    assert s.meta["parameter_parser"] == "lenient" and s.meta["units"] == "mm"
    assert any("duplicate parameter POINT:UNITS" in w for w in s.meta["warnings"])
    _assert_close_nan(s.positions, np.where(word4[..., None] < 0, np.nan, xyz) * 1e-3, F32)


# =============================================================== writer

def _stream(rng, T=50, M=4, gap=0.15, first=1, residual=True):
    pos = rng.uniform(-2, 2, size=(T, M, 3))
    vis = rng.random((T, M)) > gap
    res = np.where(vis, rng.uniform(0, 0.003, size=(T, M)), np.nan) if residual else None
    return MarkerStream(np.where(vis[..., None], pos, np.nan), vis, labels=[f"m{i}" for i in range(M)],
                        rate=120.0, first_frame=first, residual=res)


def test_write_read_round_trip_keeps_gaps_positions_and_residual_resolution(tmp_path, rng):
    s = _stream(rng)
    out = tmp_path / "rt.c3d"
    write_c3d(s, out)
    b = read_c3d(out)
    assert (b.labels, b.rate, b.first_frame) == (s.labels, s.rate, s.first_frame)
    assert np.array_equal(b.visible, s.visible)
    # float32 millimetres: relative resolution 2^-24
    err = np.abs(b.positions - s.positions)[s.visible]
    assert (err <= np.abs(s.positions[s.visible]) * 2.0**-24 + 1e-15).all()
    step = b.meta["residual_resolution"]
    assert step <= s.residual[s.visible].max() / 255 * (1 + 1e-6)  # 8 bits spent on the residual range
    assert np.abs(b.residual - s.residual)[s.visible].max() <= step / 2 * (1 + 1e-6)
    write_c3d(b, tmp_path / "again.c3d")  # a second trip is exact: same resolution, same counts
    c = read_c3d(tmp_path / "again.c3d")
    assert np.array_equal(c.residual[c.visible], b.residual[b.visible])
    assert np.array_equal(c.positions, b.positions, equal_nan=True)


def test_writer_stores_gaps_as_zero_xyz_with_residual_minus_one(tmp_path, rng):
    s = _stream(rng, T=20, M=3, gap=0.3)
    out = tmp_path / "gaps.c3d"
    write_c3d(s, out)
    with open(out, "rb") as fh:
        pts = np.array([p for _, p, _ in c3d.Reader(fh).read_frames(check_nan=False)])
    gap = ~s.visible
    assert (pts[gap][:, :3] == 0).all() and (pts[gap][:, 3] == -1).all()
    assert (pts[~gap][:, 3] >= 0).all()
    raw = out.read_bytes()
    block = raw[16] | raw[17] << 8
    word4 = np.frombuffer(raw, "<f4", offset=(block - 1) * 512, count=20 * 3 * 4).reshape(20, 3, 4)[..., 3]
    assert (word4[gap] == -1.0).all()


def test_writer_output_is_read_identically_by_c3d_and_ezc3d(tmp_path, rng):
    s = _stream(rng, T=30, M=5)
    out = tmp_path / "refs.c3d"
    write_c3d(s, out)
    b = read_c3d(out)
    xyz, res, first = _c3d_points(out)
    _assert_close_nan(xyz * 1e-3, b.positions, UM)
    _assert_close_nan(res * 1e-3, b.residual, 1e-9)
    assert first == 1
    with open(out, "rb") as fh:
        assert [x.strip() for x in c3d.Reader(fh).point_labels] == list(s.labels)
    if ezc3d is not None:
        e = ezc3d.c3d(str(out))
        _assert_close_nan(_ezc3d_points(out) * 1e-3, b.positions, UM)
        assert e["parameters"]["POINT"]["LABELS"]["value"] == list(s.labels)
        assert e["parameters"]["POINT"]["RATE"]["value"][0] == 120.0


def test_writer_handles_more_than_65535_frames_for_all_readers(tmp_path, rng):
    T = 66_000
    s = _stream(rng, T=T, M=1, gap=0.05, first=3)
    out = tmp_path / "long.c3d"
    write_c3d(s, out)
    b = read_c3d(out)
    assert (b.n_frames, b.first_frame) == (T, 3)
    assert np.array_equal(b.visible, s.visible)
    xyz, _, first = _c3d_points(out)
    assert (xyz.shape[0], first) == (T, 3)
    _assert_close_nan(xyz * 1e-3, b.positions, UM)
    if ezc3d is not None:
        _assert_close_nan(_ezc3d_points(out) * 1e-3, b.positions, UM)


def test_writer_splits_labels_past_255_points(tmp_path, rng):
    s = _stream(rng, T=3, M=300, gap=0.0)
    out = tmp_path / "wide.c3d"
    write_c3d(s, out)
    b = read_c3d(out)
    assert b.labels == s.labels
    if ezc3d is not None:
        e = ezc3d.c3d(str(out))
        labels = e["parameters"]["POINT"]["LABELS"]["value"] + e["parameters"]["POINT"]["LABELS2"]["value"]
        assert labels == list(s.labels)
        _assert_close_nan(_ezc3d_points(out) * 1e-3, b.positions, UM)


def test_writer_without_residuals_and_with_filled_points(tmp_path, rng):
    s = _stream(rng, T=10, M=2, gap=0.3, residual=False)
    filled = ~s.visible
    filled[:, 1] = False
    pos = s.positions.copy()
    pos[filled] = 0.5
    s = s.replace(positions=pos, filled=filled)
    write_c3d(s, tmp_path / "filled.c3d")
    b = read_c3d(tmp_path / "filled.c3d")
    # a filled point is stored as valid with residual 0, the C3D mark for interpolated data, and read back
    # as seen and filled; measured points without a residual take one step, so that 0 stays unambiguous
    assert np.array_equal(b.visible, s.visible | filled) and np.array_equal(b.filled, filled)
    assert (b.residual[filled] == 0).all() and (b.residual[s.visible] == b.meta["residual_resolution"]).all()
    np.testing.assert_allclose(b.positions[filled], 0.5)


def test_write_markers_dispatches_and_leaves_no_temporary_file(tmp_path, rng):
    s = _stream(rng, T=5, M=2)
    out = tmp_path / "sub" / "x.c3d"
    write_markers(s, out)
    write_markers(s, out)  # replaces atomically
    assert sorted(p.name for p in out.parent.iterdir()) == ["x.c3d"]
    assert read_markers(out).n_frames == 5


@pytest.mark.parametrize("make,match", [
    (lambda s: s.select([]), "without markers"),
    (lambda s: s.frames(0, 0), "without frames"),
])
def test_writer_refuses_empty_streams(make, match, tmp_path, rng):
    with pytest.raises(MarkerDataError, match=match):
        write_c3d(make(_stream(rng, T=5, M=2)), tmp_path / "bad.c3d")
    assert not list(tmp_path.iterdir())


def test_writing_something_else_than_a_stream_is_a_type_error(tmp_path):
    with pytest.raises(TypeError, match="bad.c3d: expected a MarkerStream to write, got str"):
        write_c3d("not a stream", tmp_path / "bad.c3d")
    assert not list(tmp_path.iterdir())


# =============================================================== bad input

def _valid_bytes(tmp_path, rng):
    xyz, word4 = _scene(rng, T=10, P=3)
    return _build(tmp_path / "ok.c3d", xyz, word4).read_bytes()


def test_bad_files_raise_an_articap_error_naming_file_and_reason(tmp_path, rng):
    good = _valid_bytes(tmp_path, rng)
    block = good[16] | good[17] << 8
    cases = {
        "empty.c3d": (b"", "empty file"),
        "short.c3d": (good[:300], "shorter than the 512-byte"),
        "magic.c3d": (good[:1] + b"\x51" + good[2:], "not a C3D file"),
        "params_cut.c3d": (good[:512 + 2], "parameter section .* past the end"),
        "params_half.c3d": (good[:512 + 200], "truncated or corrupt: the data section .* past the end"),
        "params_past_eof.c3d": (bytes([200]) + good[1:], "past the end of the file"),
        "no_data.c3d": (good[:(block - 1) * 512], "data section .* past the end"),
        "processor.c3d": (good[:515] + b"\x07" + good[516:], "processor type 7"),
    }
    for name, (raw, reason) in cases.items():
        p = tmp_path / name
        p.write_bytes(raw)
        with pytest.raises(CaptureFormatError, match=f"{name}: .*{reason}"):
            _read_quiet(p)


def test_wrong_extension_and_missing_file(tmp_path, rng):
    p = tmp_path / "capture.trc"
    p.write_bytes(_valid_bytes(tmp_path, rng))
    with pytest.raises(CaptureFormatError, match="capture.trc: not a C3D file name"):
        read_c3d(p)
    with pytest.raises(CaptureFormatError, match="nothere.c3d: no such file"):
        read_c3d(tmp_path / "nothere.c3d")
    (tmp_path / "dir.c3d").mkdir()
    with pytest.raises(CaptureFormatError, match="dir.c3d: cannot read"):
        read_c3d(tmp_path / "dir.c3d")


def test_zero_points_and_bad_rate(tmp_path, rng):
    # repeated labels and files never seen are read: tests/test_c3d_quirks.py
    xyz, word4 = _scene(rng, T=10, P=3)
    cases = [
        (dict(rate=-25.0), CaptureFormatError, "frame rate POINT:RATE is -25"),
        (dict(rate=0.0), CaptureFormatError, "frame rate POINT:RATE is 0"),
    ]
    for i, (kw, err, match) in enumerate(cases):
        p = _build(tmp_path / f"case{i}.c3d", xyz, word4, **kw)
        with pytest.raises(err, match=f"case{i}.c3d: {match}"):
            _read_quiet(p)
    p = _build(tmp_path / "zero.c3d", np.zeros((10, 0, 3)), np.zeros((10, 0)), labels=None)
    with pytest.raises(MarkerDataError, match="zero.c3d: the file holds no 3D points"):
        _read_quiet(p)


def test_header_claiming_huge_counts_does_not_allocate(tmp_path, rng):
    good = bytearray(_valid_bytes(tmp_path, rng))
    good[2:4] = b"\xff\xff"  # 65535 points
    for at in (8, 10):
        good[at:at + 2] = b"\xff\xff"
    p = tmp_path / "huge.c3d"
    p.write_bytes(bytes(good))
    try:
        s = _read_quiet(p)
    except ArticapError:
        return
    assert s.positions.nbytes < 50 * len(good)


@pytest.mark.parametrize("magic, kind", [(b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\x89MCAP0\r\n", "an MCAP file"),
                                         (b"PK\x03\x04", "a zip archive")])
def test_renamed_foreign_file_is_named_for_what_it_is(tmp_path, magic, kind):
    p = tmp_path / "take.c3d"
    p.write_bytes(magic + bytes(range(256)) * 20)     # long enough to pass for a C3D header otherwise
    with pytest.raises(CaptureFormatError, match=f"take.c3d: not a C3D file \\(it starts like {kind}"):
        read_c3d(p)


def test_take_with_zero_frames_says_so_rather_than_truncated(tmp_path, rng):
    good = bytearray(_valid_bytes(tmp_path, rng))
    block = good[16] | good[17] << 8
    struct.pack_into("<HH", good, 6, 1, 0)            # header frame range 1..0, and no data section
    p = tmp_path / "stopped.c3d"
    p.write_bytes(bytes(good[:(block - 1) * 512]))
    with pytest.raises(CaptureFormatError, match=r"stopped.c3d: no frames of point data .*1\.\.0 is empty"):
        _read_quiet(p)


def test_a_bug_after_the_c3d_package_read_escapes_as_itself(monkeypatch):
    """Only what c3d.Reader raises sends a file to the lenient parser; our own code's errors escape."""
    from articap.capture.formats import c3d_params as cp

    def bug(reader):
        raise ZeroDivisionError("a bug in articap")

    monkeypatch.setattr(cp, "from_c3d_reader", bug)
    with warnings.catch_warnings(), pytest.raises(ZeroDivisionError, match="a bug in articap"):
        warnings.simplefilter("ignore")
        read_c3d(shared_data("c3d", "Vicon.c3d"))


def test_version_falls_back_only_when_articap_is_not_installed(monkeypatch):
    import importlib.metadata

    from articap.capture.formats import c3d as c3d_format

    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", missing)
    assert c3d_format._version() == "0.1.0"
