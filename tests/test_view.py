"""`articap view` and export_rrd: the Rerun recording of a solved sequence, read back with rerun's own reader
(rerun.chunk.RrdReader): entities, the capture's timeline, and the numbers against the folder's files."""
import json
import sys

import numpy as np
import pytest
from solved_folder import FIRST_FRAME, LEFT_INVALID, OBJECT_INVALID, solved_folder

from articap.pipelines.cli import main

pytest.importorskip("rerun", reason="the view extra: pip install 'articap[view]'")
from rerun.chunk import RrdReader  # noqa: E402

FRAMES = 240
KEY = "s01/box_use_01"


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return solved_folder(tmp_path_factory.mktemp("seq"), frames=FRAMES)


@pytest.fixture(scope="module")
def recording(folder):
    from articap.pipelines.operations.view import record

    stats = record(folder)
    return stats, Recording(stats["path"])


class Recording:
    """An .rrd as rerun reads it: per entity and component, the temporal rows by the `frame` index."""

    def __init__(self, path):
        self.store = RrdReader(path).store()
        self.chunks = list(self.store.stream())

    def entities(self) -> set:
        return {c.entity_path for c in self.chunks}

    def static(self, entity, component):
        for c in self.chunks:
            if c.entity_path == entity and c.is_static:
                rb = c.to_record_batch()
                if component in rb.schema.names:
                    return rb.column(component).to_pylist()[0]
        return None

    def rows(self, entity, component) -> tuple[np.ndarray, np.ndarray, list]:
        """(frame (n,), time in seconds (n,), [values of each row as a numpy array]) over every chunk."""
        frames, times, values = [], [], []
        for c in self.chunks:
            if c.entity_path != entity or c.is_static:
                continue
            rb = c.to_record_batch()
            if component not in rb.schema.names:
                continue
            col = rb.column(component)
            frames.append(rb.column("frame").to_numpy())
            times.append(rb.column("time").cast("int64").to_numpy() / 1e9)
            offsets = col.offsets.to_numpy()
            flat = col.values
            width = getattr(flat.type, "list_size", None)
            flat = (flat.flatten() if width else flat).to_numpy(zero_copy_only=False)
            flat = flat.reshape(-1, width) if width else flat
            values += [flat[a:b] for a, b in zip(offsets[:-1], offsets[1:])]
        order = np.argsort(np.concatenate(frames), kind="stable")
        return np.concatenate(frames)[order], np.concatenate(times)[order], [values[i] for i in order]

    def at(self, entity, component, frame):
        """The latest value at `frame` (as the viewer shows it)."""
        f, _, v = self.rows(entity, component)
        i = np.searchsorted(f, frame, side="right") - 1
        return v[i] if i >= 0 else None


def rgba(packed) -> np.ndarray:
    p = np.asarray(packed, dtype=np.uint32)
    return np.stack([(p >> 24) & 255, (p >> 16) & 255, (p >> 8) & 255, p & 255], axis=-1).astype(np.uint8)


def test_entities_timeline_and_frame_count(folder, recording):
    stats, rec = recording
    labels = [str(s) for s in np.load(folder / "markers.npz")["labels"]]
    ents = rec.entities()
    for want in ("/world", "/world/object/base", "/world/object/moving", "/world/object/base/axis",
                 "/world/hands/left", "/world/hands/right", "/plots/object/articulation_deg",
                 "/plots/object/residual_mm", "/plots/object/valid", "/plots/left/fitting_err_mm",
                 "/plots/right/valid", "/plots/markers/seen", "/plots/markers/filled",
                 "/plots/contact/left_vertices"):
        assert want in ents, (want, sorted(ents))
    assert {e for e in ents if e.startswith("/world/markers/")} == {f"/world/markers/{lab}" for lab in labels}
    assert stats["frames"] == FRAMES and stats["markers"] == len(labels) and stats["contact"]
    # every frame on both timelines: the capture's frame numbers and seconds from the rate
    frame, time, _ = rec.rows(f"/world/markers/{labels[0]}", "Points3D:positions")
    assert np.array_equal(frame, FIRST_FRAME + np.arange(FRAMES))
    assert np.allclose(time, np.arange(FRAMES) / 120.0, atol=1e-9)
    frame, _, _ = rec.rows("/world/hands/right", "Mesh3D:vertex_positions")
    assert len(frame) == FRAMES
    assert rec.static(f"/world/markers/{labels[3]}", "Points3D:labels") == [labels[3]]


def test_markers_are_the_capture_s_with_gaps_and_fills(folder, recording):
    from articap.pipelines.outputs.recording import FILLED_RGBA

    _, rec = recording
    z = np.load(folder / "markers.npz")
    pos, vis, filled, labels = z["positions"], z["visible"], z["filled"], [str(s) for s in z["labels"]]
    gap = ~vis & ~filled
    m = int(np.argmax(gap.sum(0)))            # the marker with the most gap frames
    assert gap[:, m].any()
    _, _, values = rec.rows(f"/world/markers/{labels[m]}", "Points3D:positions")
    for t in range(FRAMES):
        if gap[t, m]:
            assert len(values[t]) == 0                          # a gap: no point
        else:
            assert np.allclose(values[t][0], pos[t, m], atol=1e-6)
    _, _, colours = rec.rows(f"/world/markers/{labels[m]}", "Points3D:colors")
    mf = int(np.argmax(filled.sum(0)))
    assert filled[:, mf].any()
    _, _, colours = rec.rows(f"/world/markers/{labels[mf]}", "Points3D:colors")
    t = int(np.argmax(filled[:, mf]))
    assert tuple(rgba(colours[t])[0]) == FILLED_RGBA
    t = int(np.argmax(vis[:, mf]))
    assert tuple(rgba(colours[t])[0]) != FILLED_RGBA


def test_object_scalars_and_parts_equal_the_npz(folder, recording):
    from articap.pipelines.files.sequence_folder import read_sequence

    _, rec = recording
    o = np.load(folder / "object.npz")
    frame, _, values = rec.rows("/plots/object/articulation_deg", "Scalars:scalars")
    rows = frame - FIRST_FRAME
    valid = o["valid"].astype(bool)
    assert np.array_equal(rows, np.flatnonzero(valid))          # invalid frames are not plotted
    assert np.allclose(np.concatenate(values), np.degrees(o["arti"][valid]), atol=1e-9)
    for sl in OBJECT_INVALID:
        assert not np.isin(np.arange(FRAMES)[sl], rows).any()
    _, _, residual = rec.rows("/plots/object/residual_mm", "Scalars:scalars")
    assert np.allclose(np.concatenate(residual), o["residual_mm"][valid])
    # the moving part: its canonical vertices under the frame's transform are the posed part
    track = read_sequence(folder).object_track
    t = 150
    mat = rec.at("/world/object/moving", "Transform3D:mat3x3", FIRST_FRAME + t).reshape(3, 3).T   # column-major
    trans = rec.at("/world/object/moving", "Transform3D:translation", FIRST_FRAME + t)[0]
    verts = rec.at("/world/object/moving", "Mesh3D:vertex_positions", FIRST_FRAME + t)
    assert np.allclose(verts @ mat.T + trans, track.vertices("moving")[t], atol=1e-5)
    # an invalid frame: no mesh
    bad = OBJECT_INVALID[0].start + 3
    assert len(rec.at("/world/object/base", "Mesh3D:vertex_positions", FIRST_FRAME + bad)) == 0
    assert len(rec.at("/world/object/base", "Mesh3D:triangle_indices", FIRST_FRAME + bad)) == 0


def test_hands_are_posed_and_coloured_by_contact(folder, recording):
    from articap.pipelines.files.contact_file import read_contact
    from articap.pipelines.files.sequence_folder import read_sequence
    from articap.pipelines.outputs.recording import ENTITY_RGBA, HAND_CONTACT

    _, rec = recording
    hands = read_sequence(folder).hand_tracks
    c = read_contact(folder / "contact.npz")
    _, _, verts = rec.rows("/world/hands/left", "Mesh3D:vertex_positions")
    for sl in LEFT_INVALID:
        assert all(len(verts[t]) == 0 for t in range(FRAMES)[sl])
    t = int(np.argmax((c["left_part"] > 0).sum(1)))             # the frame with most left contact
    assert (c["left_part"][t] > 0).any() and hands["left"].valid[t]
    assert np.allclose(verts[t], hands["left"].vertices_at([t])[0], atol=1e-6)
    colours = rgba(rec.at("/world/hands/left", "Mesh3D:vertex_colors", FIRST_FRAME + t))
    labels = c["left_part"][t]
    assert len(colours) == len(labels)
    for k, want in HAND_CONTACT.items():
        assert (colours[labels == k] == want).all()
    assert (colours[labels == 0] == ENTITY_RGBA["left"]).all()
    frame, _, n = rec.rows("/plots/contact/left_vertices", "Scalars:scalars")
    assert np.concatenate(n)[list(frame - FIRST_FRAME).index(t)] == (labels > 0).sum()


def test_the_cli_writes_and_says_how_to_open_it(folder, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "v.rrd"
    assert main(["view", str(folder), "--out", str(out), "--spawn"]) == 0
    said = capsys.readouterr().out
    assert out.is_file() and f"wrote {out}: {FRAMES} frames" in said
    assert f"open it with: rerun {out}" in said and "not opened" in said
    assert Recording(out).rows("/plots/object/valid", "Scalars:scalars")[0].size == FRAMES


def test_bad_input_is_one_line_naming_the_file(folder, tmp_path, capsys, monkeypatch):
    import shutil

    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(tmp_path / "sequence.json") in err
    broken = tmp_path / "broken"
    shutil.copytree(folder, broken)
    (broken / "markers.npz").write_bytes(b"not a zip")
    assert main(["view", str(broken)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(broken / "markers.npz") in err
    monkeypatch.setitem(sys.modules, "rerun", None)               # the extra not installed
    assert main(["view", str(folder)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "articap view: error: the Rerun recording needs rerun-sdk: pip install 'articap[view]'"


# -- the runner: export_rrd, kept like export_glb, linked from the batch's index ------------------------

@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from articap.pipelines.demo.dataset import write_dataset

    root = tmp_path_factory.mktemp("view") / "ds"
    write_dataset(root, seed=3, seconds=1.0, calib_seconds=4.0, rom_seconds=3.0, objects=("box",),
                  truth_contact=False)
    return root


def test_export_rrd_in_the_pipeline_kept_and_linked_from_the_index(dataset, capsys):
    seq = dataset / "out" / KEY
    rrd = seq / "box_use_01.rrd"
    assert main(["batch", str(dataset), "--workers", "1", "--set", "export_rrd=true"]) == 0
    assert rrd.is_file()
    index = (dataset / "out" / "index.html").read_text()
    assert 'href="s01/box_use_01/box_use_01.rrd"' in index
    rec = Recording(rrd)
    spec = json.loads((seq / "sequence.json").read_text())
    frame, _, _ = rec.rows("/plots/object/valid", "Scalars:scalars")
    assert np.array_equal(frame, spec["first_frame"] + np.arange(spec["frames"]))
    # the hand markers' colours come from the fit: their residuals average to hands.npz's fitting error
    from articap.pipelines.files.sequence_folder import read_sequence
    from articap.pipelines.outputs.meshes import sequence_markers
    from articap.pipelines.outputs.recording import _subject, hand_marker_residuals

    s = read_sequence(seq)
    m = sequence_markers(seq, s.first_frame, s.frames)
    r = hand_marker_residuals(s.hand_tracks, _subject(s), m["labels"], m["positions"])
    h = np.load(seq / "hands.npz")
    for side in s.hand_tracks:
        own = np.array([lab.startswith(side[0].upper() + "_") for lab in m["labels"]])
        mean = np.nanmean(np.where(m["visible"][:, own], r[:, own], np.nan), axis=1)
        ok = h[f"{side}_valid"].astype(bool)
        assert ok.any() and np.allclose(mean[ok], h[f"{side}_fitting_err"][ok], atol=1e-6)
    data = rrd.read_bytes()
    capsys.readouterr()
    # a later run that does not ask for it keeps it (and the index still links it)
    assert main(["batch", str(dataset), "--workers", "1"]) == 0
    assert rrd.read_bytes() == data
    assert 'href="s01/box_use_01/box_use_01.rrd"' in (dataset / "out" / "index.html").read_text()
    # the contact labels made again: kept, with a warning that it shows an earlier run's
    assert main(["contact", "--dataset", str(dataset), KEY, "--threshold-mm", "2"]) == 0
    err = capsys.readouterr().err
    assert rrd.read_bytes() == data and "box_use_01.rrd: kept from an earlier run" in err and "export_rrd is off" in err


def test_mesh_rate_poses_the_hands_at_fewer_frames(folder, recording, tmp_path):
    from articap.pipelines.files.sequence_folder import read_sequence
    from articap.pipelines.operations.view import record

    stats = record(folder, tmp_path / "30.rrd", mesh_rate=30.0)
    rec = Recording(stats["path"])
    frame, _, verts = rec.rows("/world/hands/left", "Mesh3D:vertex_positions")
    valid = read_sequence(folder).hand_tracks["left"].valid
    changes = np.flatnonzero(valid[1:] != valid[:-1]) + 1
    assert stats["hand_step"] == 4 and changes.size
    assert np.array_equal(frame - FIRST_FRAME, np.union1d(np.arange(0, FRAMES, 4), changes))
    assert all(len(v) == 0 for f, v in zip(frame - FIRST_FRAME, verts) if not valid[f])
    # the markers and plots keep every frame; the file is smaller
    assert rec.rows("/plots/markers/seen", "Scalars:scalars")[0].size == FRAMES
    assert stats["bytes"] < 0.6 * recording[0]["bytes"]


def test_the_body_is_posed_at_its_mesh_rate_and_its_markers_coloured_by_residual(tmp_path):
    """A folder with body.npz (the open body, a few frames): world/body holds the posed mesh at every
    BODY_MESH_RATE frame and where validity changes, empty where invalid; the body markers' colours are their
    body.npz residuals'; the body's plots are there."""
    from test_body_exports import _body_folder

    from articap.pipelines.files.body_file import read_body, save_body
    from articap.pipelines.operations.view import record
    from articap.pipelines.outputs.recording import residual_colours
    from articap.solvers.lbs import forward

    model, pose, shape, trans, stream = _body_folder(tmp_path, T=12)
    body = read_body(tmp_path)
    residual = np.random.default_rng(0).normal(scale=0.002, size=(12, len(stream.labels), 3))
    save_body(tmp_path, {**body, "body_residual": residual})
    stats = record(tmp_path, tmp_path / "b.rrd")
    rec = Recording(stats["path"])
    assert stats["body_step"] == 4 and "/world/body" in rec.entities()
    frame, _, verts = rec.rows("/world/body", "Mesh3D:vertex_positions")
    assert list(frame - 1) == [0, 3, 4, 8]                       # every 4th frame, and frame 3 where invalid
    assert len(verts[1]) == 0
    for f, v in zip(frame - 1, verts):
        if f != 3:
            np.testing.assert_allclose(v, forward(model, pose[f], shape, trans[f]).vertices, atol=1e-6)
    lab = stream.labels[0]
    c = rgba(rec.at(f"/world/markers/{lab}", "Points3D:colors", 1))
    want = residual_colours(np.linalg.norm(residual[0, 0]))
    assert (c[0] == want).all()
    assert rec.rows("/plots/body/valid", "Scalars:scalars")[0].size == 12
