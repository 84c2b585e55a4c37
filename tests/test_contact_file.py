"""contact.npz in pieces of frames (articap.pipelines.files.contact_file): every coding round-trips bit for bit
but the fields', which are kept to whole micrometres (within 0.5 um, exactly as field_as_stored says), the
windowed contact stage writes exactly the arrays of one call over every frame (fields as stored), and its
readers (evaluate, the report, the demo's F1) read the new format as they read the format before."""
import re
import shutil
import zipfile

import numpy as np
import pytest
from solved_folder import solved_folder

from articap.errors import ArticapError
from articap.pipelines.files.contact_file import (
    FIELD_STEP_M,
    ContactFile,
    ContactWriter,
    field_as_stored,
    read_contact,
    write_contact,
)

MAX_D = 0.02


def assert_same(got, want, what="", *, exact=False):
    """Equal dtype, shape and bits (NaN where NaN, -0.0 where -0.0); a field (`what` names it) equal to what
    the file keeps of it (field_as_stored), which is within half a micrometre of it; exact: every array bit
    for bit (a file in a format that kept the fields exactly)."""
    got, want = np.asarray(got), np.asarray(want)
    key = what[0] if isinstance(what, tuple) else str(what)
    if key.startswith("field_") and want.dtype == np.float32 and not exact:
        assert_within_precision(got, want, what)
        want = field_as_stored(want)
    assert got.dtype == want.dtype and got.shape == want.shape, (what, got.dtype, got.shape, want.dtype, want.shape)
    if want.ndim and want.dtype.kind == "f":
        got, want = got.view(np.uint8), want.view(np.uint8)
    assert np.array_equal(got, want), what


def assert_within_precision(got, want, what=""):
    """got is want to FIELD_STEP_M: NaN where NaN, every other value within half a step (plus float32's
    rounding of the result)."""
    got, want = np.asarray(got), np.asarray(want)
    assert got.dtype == want.dtype and got.shape == want.shape, what
    nan = np.isnan(want)
    assert np.array_equal(np.isnan(got), nan), what
    err = np.abs(got[~nan].astype(np.float64) - want[~nan].astype(np.float64))
    assert np.all(err <= FIELD_STEP_M / 2 + np.spacing(np.abs(want[~nan]))), (what, err.max())


def _arrays(T=37, seed=0):
    rng = np.random.default_rng(seed)
    d = np.full((T, 50), MAX_D, np.float32)            # beyond the band: the clamp
    near = rng.random((T, 50)) < 0.3
    d[near] = rng.uniform(-0.015, 0.0199, near.sum()).astype(np.float32)
    d[3, 7], d[4, :5], d[5, 0] = -MAX_D, -0.0, 0.0     # clamped inside, signed zeros
    d[10:13] = np.nan                                  # invalid frames
    field = rng.uniform(0, 0.1, (T, 50)).astype(np.float32)
    field[rng.random((T, 50)) < 0.4] = np.float32(0.1)
    field[10:13] = np.nan
    index = rng.integers(0, 1500, (T, 50)).astype(np.int32)
    index[10:13] = -1
    wide = rng.integers(-1, 70_000, (T, 9)).astype(np.int32)   # more than 16 bits: stored wide
    label = np.where(rng.random((T, 50)) < 0.05, rng.integers(1, 4, (T, 50)), 0).astype(np.int8)
    return {"left_distance": d, "left_part": label, "field_l2o": field, "index_l2o": index, "index_o2l": wide,
            "extra": rng.normal(size=(T, 4))}


SCALARS = {"threshold_m": np.float64(0.003), "max_distance_m": np.float64(MAX_D), "frame_start": np.int64(100),
           "frame_stop": np.int64(137), "articap_version": np.array("0.1.0")}


def test_every_coding_round_trips_bit_for_bit(tmp_path):
    arrays = _arrays()
    path = tmp_path / "contact.npz"
    with ContactWriter(path, 37, SCALARS, chunk_frames=8) as w:
        for a, b in ((0, 5), (5, 18), (18, 37)):      # pieces that are not the file's chunks
            w.add({k: v[a:b] for k, v in arrays.items()})
    back = read_contact(path)
    assert set(back) == set(arrays) | set(SCALARS)
    for k, v in {**arrays, **SCALARS}.items():
        assert_same(back[k], v, k)
    with ContactFile(path) as f:
        assert f.frames == 37 and f.chunk == 8 and f.shape("left_distance") == (37, 50)
        for rows in (slice(0, 1), slice(7, 9), slice(3, 30), slice(36, 37), slice(20, 20), slice(None)):
            for k, v in arrays.items():
                assert_same(f.read(k, rows), v[rows], (k, rows))
        got = [(rows, a) for rows, a in f.pieces(["left_part", "field_l2o", "absent"])]
        assert [r for r, _ in got] == f.chunk_rows() and set(got[0][1]) == {"left_part", "field_l2o"}
        assert_same(np.concatenate([a["field_l2o"] for _, a in got]), arrays["field_l2o"], "field_l2o")
    with np.load(path) as z:   # still an npz: the settings are plain members
        assert float(z["threshold_m"]) == 0.003 and int(z["frame_stop"]) == 137


def test_the_fields_are_kept_to_a_micrometre_and_the_rest_bit_for_bit(tmp_path):
    arrays = _arrays()
    f = arrays["field_l2o"]
    f[0, :4] = [0.0, np.float32(0.1), 0.1234564, 0.1234566]
    path = write_contact(tmp_path / "contact.npz", {**arrays, **SCALARS}, chunk_frames=8)
    back = read_contact(path)
    assert_within_precision(back["field_l2o"], f, "field_l2o")
    assert back["field_l2o"][0, 0] == 0.0 and back["field_l2o"][0, 1] == np.float32(0.1)   # zero, the clamp
    assert back["field_l2o"][0, 2] == np.float32(0.123456) and back["field_l2o"][0, 3] == np.float32(0.123457)
    assert np.isnan(back["field_l2o"][10:13]).all()
    assert not np.array_equal(back["field_l2o"], f)              # rounded, not exact
    for k in ("left_distance", "index_l2o", "index_o2l", "left_part", "extra"):
        assert back[k].view(np.uint8).tobytes() == arrays[k].view(np.uint8).tobytes(), k
    with ContactFile(path) as c:
        assert c.layout["field_step_m"] == FIELD_STEP_M and c.layout["arrays"]["field_l2o"]["coding"] == "micro"
        assert any(n.endswith(".um.npy") for n in c._z.zip.namelist())


def test_a_field_micrometres_cannot_hold_is_kept_exactly(tmp_path):
    arrays = _arrays()
    arrays["field_l2o"][20, 3] = np.inf            # in the third chunk of 8 rows: that chunk stored exactly
    back = read_contact(write_contact(tmp_path / "contact.npz", {**arrays, **SCALARS}, chunk_frames=8))["field_l2o"]
    want = arrays["field_l2o"]
    assert back[16:24].view(np.uint32).tobytes() == want[16:24].view(np.uint32).tobytes()
    assert_within_precision(back[:16], want[:16]) and not np.array_equal(back[:16], want[:16])


def test_a_file_of_format_2_with_exact_fields_reads_the_same(tmp_path, monkeypatch):
    import articap.pipelines.files.contact_file as cf

    arrays, coding = _arrays(), cf.coding
    monkeypatch.setattr(cf, "FORMAT", "articap-contact-2")      # what the writer of format 2 stored
    monkeypatch.setattr(cf, "coding", lambda key, dtype: "delta" if key.startswith("field_") else coding(key, dtype))
    path = write_contact(tmp_path / "contact.npz", {**arrays, **SCALARS}, chunk_frames=8)
    monkeypatch.undo()
    back = read_contact(path)
    assert back["field_l2o"].view(np.uint32).tobytes() == arrays["field_l2o"].view(np.uint32).tobytes()


def test_the_distances_are_stored_only_within_the_band(tmp_path):
    arrays = _arrays(T=64)
    write_contact(tmp_path / "c.npz", {"left_distance": arrays["left_distance"], **SCALARS}, chunk_frames=64)
    with np.load(tmp_path / "c.npz") as z:
        kept = z["left_distance.00000.count"].sum()
    d = arrays["left_distance"]
    assert kept == (d != np.float32(MAX_D)).sum() < 0.5 * d.size


def test_a_file_in_the_format_before_reads_the_same(tmp_path):
    arrays = _arrays()
    np.savez(tmp_path / "old.npz", **arrays, **SCALARS)
    with ContactFile(tmp_path / "old.npz") as f:
        assert f.frames == 37 and set(f.keys) == set(arrays) and set(f.scalars) == set(SCALARS)
        assert_same(f.read("field_l2o", slice(5, 20)), arrays["field_l2o"][5:20])
        assert_same(np.concatenate([a["left_part"] for _, a in f.pieces(["left_part"])]), arrays["left_part"])
    for k, v in read_contact(tmp_path / "old.npz").items():
        assert_same(v, {**arrays, **SCALARS}[k], k, exact=True)


def test_a_damaged_or_foreign_file_is_one_line(tmp_path):
    path = write_contact(tmp_path / "c.npz", {**_arrays(), **SCALARS}, chunk_frames=8)
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    (tmp_path / "text.npz").write_text("not a zip")
    for name in ("cut.npz", "text.npz"):
        with pytest.raises(ArticapError, match=name) as e:
            read_contact(tmp_path / name)
        assert "\n" not in str(e.value)
    with zipfile.ZipFile(tmp_path / "gap.npz", "w") as out, zipfile.ZipFile(path) as src:   # a chunk missing
        for info in src.infolist():
            if info.filename != "field_l2o.00002.um.npy":
                out.writestr(info, src.read(info))
    with ContactFile(tmp_path / "gap.npz") as f:
        f.read("field_l2o", slice(0, 8))
        with pytest.raises(ArticapError, match="field_l2o.00002"):
            f.read("field_l2o")


def test_a_capture_without_frames(tmp_path):
    empty = {k: v[:0] for k, v in _arrays().items()}
    path = write_contact(tmp_path / "c.npz", {**empty, **SCALARS})
    for k, v in read_contact(path).items():
        assert_same(v, {**empty, **SCALARS}[k], k)


# -- the contact stage in windows ------------------------------------------------------------------

@pytest.fixture(scope="module")
def windowed(tmp_path_factory):
    """solved_folder's 240 frames (with invalid runs of the object and the left hand) labelled in windows of
    50 frames, which the invalid runs straddle."""
    import articap.pipelines.operations.contact as op
    from articap.pipelines.cli.contact import contact_folder

    folder = solved_folder(tmp_path_factory.mktemp("win") / "box_use_01", contact=False)
    saved = op.WINDOW_FRAMES
    op.WINDOW_FRAMES = 50
    try:
        _, stats, _ = contact_folder(folder)
    finally:
        op.WINDOW_FRAMES = saved
    return folder, stats


def _one_call(folder):
    """The arrays as the contact stage computed them before its windows: every frame posed, one call each."""
    from articap.pipelines.files.sequence_folder import read_sequence
    from articap.solvers.contact import HandTrack, PartTrack, contact_sequence
    from articap.solvers.fields import interaction_fields

    seq = read_sequence(folder)
    hands = {s: HandTrack(vertices=d.vertices(), faces=d.model.faces, valid=d.valid) for s, d in seq.hand_tracks.items()}
    track = seq.object_track
    parts = {p: PartTrack(mesh=m, R=track.part_pose(p)[0], t=track.part_pose(p)[1], valid=track.valid)
             for p, m in track.obj.meshes.items()}
    return {**contact_sequence(hands, parts), **interaction_fields(hands, parts)}


def test_the_windowed_contact_stage_equals_one_call_over_every_frame(windowed):
    folder, stats = windowed
    want = _one_call(folder)
    got = read_contact(folder / "contact.npz")
    assert set(want) <= set(got)
    for k, v in want.items():
        assert_same(got[k], v, k)
    with ContactFile(folder / "contact.npz") as f:
        assert f.chunk == 50 and f.frames == 240
    left = want["left_part"]
    ok = np.isfinite(want["left_distance"][:, 0])
    assert 0 < (~ok).sum() and stats["left"]["valid"] == ok.sum()
    assert stats["left"]["contact_frames"] == int(((left > 0).sum(axis=1) > 0).sum()) > 0


def test_a_range_of_frames_in_windows_equals_one_call_over_those_frames(windowed, tmp_path):
    from solved_folder import FIRST_FRAME

    import articap.pipelines.operations.contact as op
    from articap.pipelines.cli.contact import contact_folder

    folder, _ = windowed
    part = tmp_path / "part"
    shutil.copytree(folder, part)
    saved = op.WINDOW_FRAMES
    op.WINDOW_FRAMES = 64
    try:
        contact_folder(part, frames=f"{FIRST_FRAME + 17}:{FIRST_FRAME + 230}")
    finally:
        op.WINDOW_FRAMES = saved
    got = read_contact(part / f"contact_{FIRST_FRAME + 17}-{FIRST_FRAME + 229}.npz")   # beside contact.npz
    assert int(got["frame_start"]) == FIRST_FRAME + 17 and int(got["frame_stop"]) == FIRST_FRAME + 230
    for k, v in _one_call(folder).items():
        assert_same(got[k], v[17:230] if np.ndim(v) == 2 else v, k)


def _legacy_copy(folder, dst):
    """The folder with its contact.npz rewritten in the format before (every array whole, np.savez)."""
    shutil.copytree(folder, dst)
    arrays = read_contact(folder / "contact.npz")
    (dst / "contact.npz").unlink()
    np.savez(dst / "contact.npz", **arrays)
    return dst


def test_evaluate_and_the_report_read_the_new_format_as_the_old(windowed, tmp_path):
    from articap.pipelines.demo.run import contact_f1
    from articap.pipelines.files.sequence_folder import read_sequence
    from articap.pipelines.operations.evaluate import _stored_fields
    from articap.pipelines.outputs.report_page import report_html

    folder, _ = windowed
    old = _legacy_copy(folder, tmp_path / "old")
    want = {k: v for k, v in _one_call(folder).items() if k.startswith(("field_", "index_"))}
    for f in (folder, old):
        seq = read_sequence(f)
        got = _stored_fields(seq, seq.hand_tracks)
        assert set(got) == set(want)
        for k, v in want.items():
            assert_same(got[k], v, k)
    pages = [re.sub(r"<p class=\"meta\">.*?</p>", "", report_html(f)) for f in (folder, old)]
    assert pages[0] == pages[1] and 'id="contact-left"' in pages[0]
    f1 = contact_f1(folder / "contact.npz", old / "contact.npz")
    assert all(v["f1"] in (None, 1.0) for v in f1.values()) and f1["left_part"]["f1"] == 1.0


def test_the_truth_is_labelled_in_windows_as_in_one_call(tmp_path):
    import articap.pipelines.operations.contact as op
    from articap.pipelines.demo.truth import truth_tracks, write_truth_sequence
    from articap.sim.interaction import simulate_interaction
    from articap.sim.objects import procedural_objects
    from articap.solvers.contact import contact_sequence
    from articap.solvers.fields import interaction_fields

    _, truth = simulate_interaction(procedural_objects()["box"], 70, 60.0, np.random.default_rng(3))
    truth["hands_npz"]["right_valid"][20:30] = False
    saved = op.WINDOW_FRAMES
    op.WINDOW_FRAMES = 32
    try:
        written = write_truth_sequence(tmp_path / "seq", truth, contact="articap")
    finally:
        op.WINDOW_FRAMES = saved
    hands, parts = truth_tracks(truth)
    want = {**contact_sequence(hands, parts), **interaction_fields(hands, parts)}
    got = read_contact(written["contact.npz"])
    for k, v in want.items():
        assert_same(got[k], v, k)


def test_the_contact_operation_reads_and_writes_nothing_its_callers_write_what_it_yields(windowed, tmp_path):
    """operations.contact.contact takes an opened sequence and yields the windows' arrays; the CLI and the runner
    write them (outputs.contact_outputs): reading them all leaves the folder as it was, and they are the
    arrays contact.npz holds (as stored)."""
    from articap.pipelines.files.sequence_folder import read_sequence
    from articap.pipelines.operations.contact import contact

    folder, stats = windowed
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    run = contact(read_sequence(folder))
    got = {}
    for arrays in run.windows():
        for k, v in arrays.items():
            got.setdefault(k, []).append(v)
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == before
    stored = read_contact(folder / "contact.npz")
    for k, parts in got.items():
        assert_same(stored[k], np.concatenate(parts), k)
    assert run.stats()["left"] == stats["left"] and run.names[0] == "contact.npz"
    assert [title for title, _ in run.heatmaps()] == [f"{run.name}: hand vertices in contact with the object",
                                                      f"{run.name}: object vertices in contact with a hand"]
    with pytest.raises(RuntimeError, match="read once"):
        next(run.windows())
