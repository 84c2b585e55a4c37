"""C3D files as the field writes them (issue 10): each quirk is built here with test_c3d's spec-level
encoder, then read and checked number by number (metres, masks, chosen counts, warnings naming the file).
"""
from __future__ import annotations

import json
import struct
import warnings

import numpy as np
import pytest
from conftest import shared_data
from test_c3d import F32, UM, _build, _c3d_points, _ezc3d_points, _ints, _read_quiet, _scene, _stream, ezc3d

from articap.capture.formats.c3d import C3DWarning, read_c3d, write_c3d
from articap.capture.layout import layout_from_dict, match_labels
from articap.capture.stream import MarkerStream
from articap.errors import LayoutError, MarkerDataError


def _read_warned(path, **kw):
    """(stream, warning texts) of read_c3d."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = read_c3d(path, **kw)
    return s, [str(w.message) for w in caught if issubclass(w.category, C3DWarning)]


def _truth(xyz, word4):
    return np.where(word4[..., None] < 0, np.nan, xyz) * 1e-3  # mm -> m, NaN at gaps


# =============================================================== 1. repeated labels

LABELS = ["RANK", "LANK", "RANK", "100000", "100000", "100000"]


def test_repeated_labels_are_read_as_x_2_with_one_warning_naming_them(tmp_path, rng):
    xyz, word4 = _scene(rng, T=30, P=6)
    path = _build(tmp_path / "dup.c3d", xyz, word4, labels=LABELS)
    s, warned = _read_warned(path)
    assert s.labels == ("RANK", "LANK", "RANK~2", "100000", "100000~2", "100000~3")
    assert s.meta["renamed_labels"] == {"RANK~2": "RANK", "100000~2": "100000", "100000~3": "100000"}
    (w,) = [w for w in warned if "repeated" in w]
    assert w.startswith(f"{path}: repeated point labels ['100000', 'RANK']") and "RANK~2" in w
    np.testing.assert_allclose(s.positions, _truth(xyz, word4), atol=F32)  # every column kept, in file order
    _assert_nan_close(s.positions, _c3d_points(path)[0] * 1e-3)
    if ezc3d is not None:
        _assert_nan_close(s.positions, _ezc3d_points(path) * 1e-3)


def _assert_nan_close(a, b):
    assert np.array_equal(np.isnan(a), np.isnan(b)) and np.nanmax(np.abs(a - b)) <= UM


def test_writing_and_reading_again_keeps_the_renamed_labels(tmp_path, rng):
    xyz, word4 = _scene(rng, T=10, P=6)
    s = _read_quiet(_build(tmp_path / "dup.c3d", xyz, word4, labels=LABELS))
    write_c3d(s, tmp_path / "again.c3d")
    assert read_c3d(tmp_path / "again.c3d").labels == s.labels


def test_a_layout_naming_a_repeated_label_is_an_error_naming_its_columns(tmp_path, rng):
    xyz, word4 = _scene(rng, T=10, P=6, gap=0.0)
    s = _read_quiet(_build(tmp_path / "dup.c3d", xyz, word4, labels=LABELS))

    def layout(*labels):
        return layout_from_dict({"markers": {lab: {"entity": "body", "vertex": i, "offset": 0.01}
                                             for i, lab in enumerate(labels)}}, source="layout.json")

    with pytest.raises(LayoutError, match=r"dup\.c3d: marker 'RANK' is ambiguous: .* columns 0 \('RANK'\), "
                                          r"2 \('RANK~2'\); name the column meant \(e\.g\. 'RANK~2'\)"):
        layout("RANK", "LANK").check(s)
    assert layout("RANK~2", "LANK").select(s, "body").labels == ("RANK~2", "LANK")
    both = layout("RANK", "RANK~2").select(s, "body")  # naming every column tells them apart
    np.testing.assert_array_equal(both.positions, s.positions[:, [0, 2]])
    with pytest.raises(LayoutError, match=r"'100000' is ambiguous: .*columns 3 \('100000'\), 5 \('100000~3'\);"):
        match_labels(["100000", "100000~2"], s.labels, where=str(tmp_path / "dup.c3d"))
    # an object's labels go through the same matching (solvers.object_solve.stream_positions)
    with pytest.raises(LayoutError, match=r"capture: marker 'RANK' is ambiguous: .*0 \('Vicon:RANK'\), 1 \('Vicon:RANK~2'\)"):
        match_labels(["RANK"], ["Vicon:RANK", "Vicon:RANK~2"], subject="Vicon")


# =============================================================== 2. every residual word negative

@pytest.mark.parametrize("fmt", ["float", "int"])
def test_every_sample_flagged_but_coordinates_varying_is_read_as_seen(fmt, tmp_path, rng):
    xyz, _ = _scene(rng, T=25, P=4)
    xyz = np.clip(xyz, -3000, 3000)            # int16 x 0.1 mm
    xyz[7, 2] = 0.0                            # one gap stored as 0, 0, 0
    path = _build(tmp_path / f"minus1_{fmt}.c3d", xyz, np.full((25, 4), -1), fmt=fmt, scale=0.1)
    s, warned = _read_warned(path)
    seen = np.ones((25, 4), bool)
    seen[7, 2] = False
    assert np.array_equal(s.visible, seen) and not s.filled.any() and s.residual is None
    resolution = 0.05e-3 if fmt == "int" else F32  # half a count / float32
    np.testing.assert_allclose(s.positions[seen], xyz[seen] * 1e-3, atol=resolution * (1 + 1e-6), rtol=0)
    assert np.isnan(s.positions[7, 2]).all()
    assert any(w.startswith(f"{path}: every sample is flagged invalid") and "99 samples" in w
               and "strict_residuals=True" in w for w in warned)
    strict, warned = _read_warned(path, strict_residuals=True)
    assert not strict.visible.any() and np.isnan(strict.positions).all()
    assert any(w.startswith(f"{path}: no marker is seen in any frame") for w in warned)


def test_flagged_samples_that_do_not_move_stay_gaps(tmp_path):
    xyz = np.broadcast_to([100.0, 200.0, 300.0], (20, 3, 3)).copy()   # a writer's constant fill, not data
    s, warned = _read_warned(_build(tmp_path / "held.c3d", xyz, np.full((20, 3), -1)))
    assert not s.visible.any() and not any("every sample is flagged" in w for w in warned)


# =============================================================== 3. never seen

def _never_seen_file(path, labels=("a", "b", "c"), T=12):
    return _build(path, np.zeros((T, len(labels), 3)), np.full((T, len(labels)), -1), labels=list(labels))


def test_a_stream_never_seen_is_read_with_a_warning(tmp_path):
    path = _never_seen_file(tmp_path / "empty_take.c3d")
    s, warned = _read_warned(path)
    assert (s.n_frames, s.n_markers, s.labels, s.first_frame) == (12, 3, ("a", "b", "c"), 1)
    assert not s.visible.any() and np.isnan(s.positions).all() and s.meta["never_seen"] == ["a", "b", "c"]
    assert warned == [f"{path}: no marker is seen in any frame (12 frames x 3 markers, all gaps); "
                      "read as a capture without data"]
    write_c3d(s, tmp_path / "copy.c3d")   # and it is written back as such
    assert not _read_quiet(tmp_path / "copy.c3d").visible.any()


def test_info_describes_a_stream_never_seen(tmp_path, capsys):
    from articap.pipelines.cli import main

    path = _never_seen_file(tmp_path / "empty_take.c3d")
    assert main(["info", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == 12 and out["visible"] == 0.0 and out["visible_fraction"] == {"a": 0.0, "b": 0.0, "c": 0.0}
    assert out["longest_gap"]["a"] == {"frames": 12, "seconds": 0.12, "start": 0}
    assert out["warnings"] == [f"{path}: no marker is seen in any frame (12 frames x 3 markers, all gaps); "
                               "read as a capture without data"]


def test_a_solve_of_a_stream_never_seen_reports_every_frame_invalid(tmp_path):
    from articap.sim.objects import procedural_objects
    from articap.solvers.object_solve import solve_object, stream_positions
    from articap.solvers.objects import ArticulatedObject

    box = procedural_objects()["box"].object
    b = box.part_mask("base")
    rigid = ArticulatedObject(name="box", meshes={"base": box.meshes["base"]}, marker_labels=tuple(box.labels_of("base")),
                              marker_parts=("base",) * int(b.sum()), marker_positions=box.marker_positions[b],
                              mesh_files={"base": "base.obj"})
    s = _read_quiet(_never_seen_file(tmp_path / "box.c3d", labels=rigid.marker_labels))
    sol = solve_object(rigid, stream_positions(rigid, s)[0])
    assert sol.valid.shape == (12,) and not sol.valid.any() and np.isnan(sol.trans).all()


def test_a_file_without_3d_points_is_still_refused(tmp_path):
    p = _build(tmp_path / "emg.c3d", np.zeros((10, 0, 3)), np.zeros((10, 0)), labels=None, analog=(4, 10))
    with pytest.raises(MarkerDataError, match=r"emg\.c3d: the file holds no 3D points \(POINT:USED is 0\)"):
        _read_quiet(p)


# =============================================================== 4. header and POINT:USED disagree

def test_header_11_points_used_12_reads_what_fills_the_data_like_ezc3d(tmp_path, rng):
    # the field case: header 11 points and frames 1..152, parameters 12 points and POINT:FRAMES 145, with
    # 8 analog channels x 5 samples: both readings fill the same 100 data blocks; the parameters' wins
    xyz, word4 = _scene(rng, T=145, P=12)
    path = _build(tmp_path / "h11.c3d", xyz, word4, analog=(8, 5), header={"point_count": 11, "last": 152})
    s, warned = _read_warned(path)
    assert (s.n_markers, s.n_frames, s.first_frame) == (12, 145, 1)
    np.testing.assert_allclose(s.positions, _truth(xyz, word4), atol=F32)
    assert any(w.startswith(f"{path}: points, analog words per frame, frames: parameters say (12, 40, 145), "
                            "header (11, 40, 152); read 12 points x 145 frames (the reading whose frames fill "
                            "the data section)") for w in warned)
    if ezc3d is not None:
        _assert_nan_close(s.positions, _ezc3d_points(path) * 1e-3)


def test_a_wrong_point_used_loses_to_the_header_that_fills_the_data(tmp_path, rng):
    # POINT:USED 11 but 12 points per frame (ezc3d reads 11 columns of shifted words here)
    xyz, word4 = _scene(rng, T=145, P=12)
    path = _build(tmp_path / "u11.c3d", xyz, word4, extra=[("POINT", "USED", 2, (), _ints([11], "intel"))])
    s, warned = _read_warned(path)
    assert (s.n_markers, s.n_frames) == (12, 145)
    np.testing.assert_allclose(s.positions, _truth(xyz, word4), atol=F32)
    assert any("parameters say (11, 0, 145), header (12, 0, 145); read 12 points x 145 frames" in w for w in warned)


# =============================================================== 5. residual 0 = interpolated

def test_residual_zero_is_read_as_seen_and_filled(tmp_path, rng):
    xyz, word4 = _scene(rng, T=30, P=4)
    word4[(word4 >= 0) & (word4 & 0xFF == 0)] |= 1  # every measured sample with a residual...
    word4[5:9, 1] = 0                           # interpolated by the writer
    word4[12, 3] = 0x7F00                       # cameras but residual 0: the residual byte is what counts
    path = _build(tmp_path / "interp.c3d", xyz, word4)
    s = _read_quiet(path)
    expect = (word4 >= 0) & (word4 & 0xFF == 0)
    assert expect.sum() == 5 and np.array_equal(s.filled, expect)
    assert np.array_equal(s.visible, word4 >= 0)                        # seen, as before
    np.testing.assert_allclose(s.positions, _truth(xyz, word4), atol=F32)
    assert (s.residual[expect] == 0).all()


def test_a_file_whose_every_residual_is_zero_marks_nothing_filled(tmp_path, rng):
    xyz, word4 = _scene(rng, T=30, P=4)
    word4[word4 >= 0] = 0                       # a writer that records no residuals
    s = _read_quiet(_build(tmp_path / "zeros.c3d", xyz, word4))
    assert not s.filled.any() and np.array_equal(s.visible, word4 >= 0)


def test_filled_survives_a_round_trip_as_residual_zero(tmp_path, rng):
    s = _stream(rng, T=40, M=3, gap=0.3)
    filled = ~s.visible
    filled[:, 2] = False
    pos = np.where(filled[..., None], 0.25, s.positions)
    s = s.replace(positions=pos, filled=filled)
    out = tmp_path / "filled.c3d"
    write_c3d(s, out)
    b = read_c3d(out)
    assert np.array_equal(b.filled, filled) and np.array_equal(b.visible, s.visible | filled)
    np.testing.assert_allclose(b.positions[filled], 0.25)
    raw = out.read_bytes()
    word4 = np.frombuffer(raw, "<f4", offset=(raw[16] | raw[17] << 8) * 512 - 512, count=40 * 12).reshape(40, 3, 4)[..., 3]
    assert (word4[filled] == 0).all() and (word4[s.visible] >= 1).all() and (word4[~s.present] == -1).all()
    step = b.meta["residual_resolution"]
    assert np.abs(b.residual - s.residual)[s.visible].max() <= step * (1 + 1e-6)  # below half a step: one step


def test_real_files_mark_their_residual_zero_samples_filled():
    q = _read_quiet(shared_data("c3d", "Qualisys.c3d"))
    assert q.filled.sum() == 340 and (q.residual[q.filled] == 0).all() and q.visible[q.filled].all()
    vicon = _read_quiet(shared_data("c3d", "Vicon.c3d"))   # every residual 0: none recorded
    assert not vicon.filled.any()


# =============================================================== 6. frame 1

def test_a_stream_without_its_own_numbering_is_written_from_frame_1(tmp_path, rng):
    s = MarkerStream(rng.normal(size=(5, 2, 3)), labels=["a", "b"], rate=100.0)
    assert s.first_frame == 1
    out = tmp_path / "new.c3d"
    write_c3d(s, out)
    assert struct.unpack_from("<HH", out.read_bytes(), 6) == (1, 5)   # header first and last frame
    assert _c3d_points(out)[2] == 1 and read_c3d(out).first_frame == 1
    write_c3d(s.replace(first_frame=0), out)                        # unless the stream says otherwise
    assert read_c3d(out).first_frame == 0
