"""`articap contact` as a function: contact labels and interaction fields of a solved sequence, from its
cached fits (object.npz, hands.npz), without refitting.

Writes SEQUENCE/contact.npz (articap.solvers.contact's labels and signed distances, articap.solvers.fields's
interaction fields, the settings and the frames they cover; articap.pipelines.files.contact_file) and the
contact-frequency heatmaps contact_hands.png and contact_object.png beside it, all three atomically and
together. The capture is labelled WINDOW_FRAMES frames at a time (labelled_windows), each window written
to contact.npz as it is done, so the memory does not grow with the capture's length.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from articap import __version__
from articap.capture.formats.atomic import atomic_paths
from articap.errors import ArticapError
from articap.pipelines.files.contact_file import CHUNK_FRAMES, ContactWriter
from articap.pipelines.files.sequence_folder import opened
from articap.pipelines.outputs.heatmaps import write_heatmap
from articap.solvers.contact import (
    ContactConfig,
    HandSurface,
    HandTrack,
    PartSurface,
    PartTrack,
    contact_sequence,
    settings,
)
from articap.solvers.fields import group_slots, interaction_fields
from articap.solvers.frame_threads import thread_count
from articap.solvers.lbs import shaped_rest

CONTACT_FILE = "contact.npz"
HEATMAP_FILES = ("contact_hands.png", "contact_object.png")
WINDOW_FRAMES = CHUNK_FRAMES   # frames posed and labelled at once (one chunk of contact.npz)


def parse_frames(text: str | None, first_frame: int, frames: int) -> slice:
    """--frames A:B in the capture's own frame numbers (B exclusive, either may be empty) -> rows."""
    if text is None:
        return slice(0, frames)
    a, sep, b = text.partition(":")
    try:
        start = int(a) if a.strip() else first_frame
        stop = int(b) if b.strip() else first_frame + frames
    except ValueError:
        start = stop = None
    last = first_frame + frames
    if not sep or start is None or not first_frame <= start < stop <= last:
        raise ArticapError(f"--frames {text!r}: expected A:B with {first_frame} <= A < B <= {last} "
                           "(the capture's frame numbers, B exclusive)")
    return slice(start - first_frame, stop - first_frame)


@dataclass(frozen=True, eq=False)
class HandSource:
    """One hand as the windows pose it: faces, vertex count, valid (T,) and pose(rows) -> (n, V, 3) metres,
    NaN in invalid frames (any rows give the same numbers as posing them all at once)."""

    faces: np.ndarray
    n_vertices: int
    valid: np.ndarray
    pose: Callable[[np.ndarray], np.ndarray]


def sequence_scene(seq, rows: slice):
    """({side: HandSource}, {part: PartTrack}, hand data, object track) of a sequence's rows, or an
    ArticapError saying which half is missing. Nothing is posed here: the windows pose their own rows."""
    obj_track = seq.object_track
    hand_data = seq.hand_tracks
    missing = [what for what, absent in (("the object (object.npz: run `articap object`)", obj_track is None),
                                         ("the hands (hands.npz: run `articap hands`)", not hand_data)) if absent]
    if missing:
        raise ArticapError(f"{seq.folder}: contact needs both hands and object; this sequence lacks "
                           + " and ".join(missing))
    from articap.pipelines.files.project import require_meshes

    require_meshes(obj_track.obj, "contact", seq.object_dir)
    parts = {}
    for part, mesh in obj_track.obj.meshes.items():
        R, t = obj_track.part_pose(part)
        parts[part] = PartTrack(mesh=mesh, R=R[rows], t=t[rows], valid=obj_track.valid[rows])
    hands = {side: HandSource(faces=d.model.faces, n_vertices=d.model.n_vertices, valid=d.valid[rows],
                              pose=lambda r, d=d: d.vertices_at(np.asarray(r) + rows.start))
             for side, d in hand_data.items()}
    return hands, parts, hand_data, obj_track


def output_names(seq, rows: slice) -> list[str]:
    """contact.npz and its heatmaps for every frame; for a part of the frames (--frames A:B) the same names
    with "_A-B" before the suffix, beside them: a partial run never replaces the whole sequence's labels."""
    if rows.start == 0 and rows.stop == seq.frames:
        return [CONTACT_FILE, *HEATMAP_FILES]
    tag = f"_{seq.first_frame + rows.start}-{seq.first_frame + rows.stop - 1}"
    return [f"{Path(n).stem}{tag}{Path(n).suffix}" for n in (CONTACT_FILE, *HEATMAP_FILES)]


def labelled_windows(hands: dict, parts: dict, label, *, fields: bool = True, threads: int | None = None,
                     window: int | None = None):
    """Contact labels and interaction fields of a capture, WINDOW_FRAMES frames at a time: each window's
    hands are posed, labelled and dropped before the next, so memory does not grow with the capture.

    hands {side: HandSource}, parts {part: PartTrack} over the whole capture; label(hands, parts) -> the
    labels of a window (articap.solvers.contact.contact_sequence or the brute force). Frames are labelled
    independently, and what a call keeps from its first frame is kept across the windows (the parts'
    and hands' prepared surfaces, the hands' face clusters and the fields' vertex groups of the first
    valid pose), so the arrays equal one call over every frame, bit for bit.
    Yields (rows slice, {key: (n, V) array}, (label seconds, field seconds)) per window of `window` frames
    (default WINDOW_FRAMES)."""
    window = window or WINDOW_FRAMES
    T = len(next(iter(hands.values())).valid) if hands else 0
    psurf = {p: tr.surface or PartSurface.from_mesh(tr.mesh, p) for p, tr in parts.items()}
    hsurf = {side: HandSurface.from_faces(h.faces, h.n_vertices, f"{side} hand") for side, h in hands.items()}
    obj_valid = np.ones(T, dtype=bool) if parts else np.zeros(T, dtype=bool)
    for tr in parts.values():
        obj_valid &= np.asarray(tr.valid, dtype=bool)
    slots = {}
    for side, h in hands.items():   # the fields' groups from the hand's first valid pose, as one call makes them
        first = np.flatnonzero(np.asarray(h.valid, dtype=bool) & obj_valid)[:1]
        if len(first):
            slots[side] = group_slots(np.ascontiguousarray(h.pose(first)[0], dtype=np.float64))
    for a in range(0, max(T, 1), window):
        b = min(a + window, T)
        rows = np.arange(a, b)
        win_hands = {side: HandTrack(vertices=h.pose(rows), faces=h.faces, valid=np.asarray(h.valid)[a:b],
                                     surface=hsurf[side]) for side, h in hands.items()}
        win_parts = {p: PartTrack(mesh=tr.mesh, R=tr.R[a:b], t=tr.t[a:b], valid=np.asarray(tr.valid)[a:b],
                                  surface=psurf[p]) for p, tr in parts.items()}
        t0 = time.perf_counter()
        labels = label(win_hands, win_parts)
        t1 = time.perf_counter()
        more = interaction_fields(win_hands, win_parts, threads=threads, hand_slots=slots) if fields else {}
        t2 = time.perf_counter()
        yield slice(a, b), {k: v for k, v in {**labels, **more}.items() if np.ndim(v) == 2}, (t1 - t0, t2 - t1)


class ContactTally:
    """What the heatmaps and the statistics need, summed window by window: per label array the frames valid
    (distance not NaN) and, per vertex, those in contact; per hand the frames touching and the vertices."""

    def __init__(self):
        self.valid, self.hits, self.touch = {}, {}, {}

    def add(self, arrays: dict) -> None:
        for key, label in arrays.items():
            if not key.endswith(("_part", "_hand")):
                continue
            dist = arrays[key.rsplit("_", 1)[0] + "_distance"]
            ok = np.isfinite(dist[:, 0]) if dist.size else np.zeros(len(label), bool)
            self.valid[key] = self.valid.get(key, 0) + int(ok.sum())
            self.hits[key] = self.hits.get(key, 0) + (label[ok] > 0).sum(axis=0)
            if key.endswith("_part"):
                touching = (label > 0).sum(axis=1)
                frames, vertices = self.touch.get(key, (0, 0))
                self.touch[key] = (frames + int((touching > 0).sum()), vertices + int(touching.sum()))

    def frequency(self, key: str, n_vertices: int) -> np.ndarray:
        """Fraction of the valid frames in which each vertex is in contact (label > 0)."""
        if not self.valid.get(key):
            return np.zeros(n_vertices)
        return self.hits[key] / self.valid[key]

    def stats(self) -> dict:
        """Per hand: valid frames, frames with any vertex in contact, mean contact vertices in those frames."""
        out = {}
        for key in sorted(self.touch):
            frames, vertices = self.touch[key]
            out[key[: -len("_part")]] = {"valid": self.valid[key], "contact_frames": frames,
                                         "mean_vertices": vertices / frames if frames else 0.0}
        return out


def run_contact(sequence_dir, *, threshold_mm: float | None = None, frames: str | None = None,
                config: ContactConfig | None = None, progress=None, threads: int | None = None,
                check: int | None = None) -> dict:
    """Compute and write contact.npz and the heatmaps, window by window (labelled_windows: the memory
    stays that of one window however long the capture); for --frames A:B, contact_A-<B-1>.npz and its
    heatmaps beside them (output_names). -> {"written": [paths], "stats": {...}}.
    threads: frames split across this many threads (None: $ARTICAP_THREADS, else every core).
    check: instead, recompute that many frames of the existing file with python-fcl and compare
    (check_contact; nothing is written) -> {"check": report, "config": the file's settings}."""
    if check is not None:
        if isinstance(check, bool) or not isinstance(check, int) or check < 1:
            raise ArticapError(f"--check must be a number of frames >= 1, got {check!r}")
        if threshold_mm is not None:
            raise ArticapError("--check compares with contact.npz as written, at its own threshold: "
                               "give no --threshold-mm")
    cfg = config or ContactConfig()
    threads = thread_count(threads)   # a bad --threads or $ARTICAP_THREADS fails before any reading
    if threshold_mm is not None:
        if not 0 < threshold_mm < 1000 * cfg.max_distance_m:
            raise ArticapError(f"--threshold-mm must be > 0 and below the distance cap "
                               f"{1000 * cfg.max_distance_m:g} mm, got {threshold_mm}")
        cfg = ContactConfig(**{**cfg.__dict__, "threshold_m": threshold_mm / 1000.0})
    seq = opened(sequence_dir)
    rows = parse_frames(frames, seq.first_frame, seq.frames)
    hands, parts, hand_data, obj_track = sequence_scene(seq, rows)
    if check is not None:
        report = check_contact(Path(seq.folder) / output_names(seq, rows)[0], seq, rows, hands, parts, check)
        return {"check": report, "config": report["config"]}

    n = rows.stop - rows.start
    out = Path(seq.folder)
    scalars = {**settings(cfg), "frame_start": np.int64(seq.first_frame + rows.start),
               "frame_stop": np.int64(seq.first_frame + rows.stop), "articap_version": np.array(__version__)}
    tally = ContactTally()
    seconds = [0.0, 0.0]
    label = lambda h, p: contact_sequence(h, p, cfg, progress=progress, threads=threads)
    paths = [out / name for name in output_names(seq, rows)]
    with atomic_paths(*paths) as (tmp_npz, tmp_hands, tmp_obj):
        with ContactWriter(tmp_npz, n, scalars, chunk_frames=WINDOW_FRAMES) as writer:
            for _, arrays, (t_label, t_fields) in labelled_windows(hands, parts, label, threads=threads):
                writer.add(arrays)
                tally.add(arrays)
                seconds[0] += t_label
                seconds[1] += t_fields
        hand_meshes = [(f"{side} hand", _rest_hand(d), d.model.faces,
                        tally.frequency(f"{side}_part", d.model.n_vertices)) for side, d in hand_data.items()]
        write_heatmap(tmp_hands, hand_meshes, f"{seq.name}: hand vertices in contact with the object")
        obj_meshes = [(f"{obj_track.obj.name} {part}", np.asarray(mesh.vertices), np.asarray(mesh.faces),
                       tally.frequency(f"{part}_hand", len(mesh.vertices)))
                      for part, mesh in obj_track.obj.meshes.items()]
        write_heatmap(tmp_obj, obj_meshes, f"{seq.name}: object vertices in contact with a hand")
    stats = tally.stats()
    stats.update(frames=n, label_seconds=seconds[0], field_seconds=seconds[1])
    return {"written": paths, "stats": stats, "config": cfg}


def _rest_hand(data) -> np.ndarray:
    """The hand's own shape in the flat rest pose (where a heatmap reads best)."""
    v, _ = shaped_rest(data.model, data.shape)
    return v[0]


CHECK_TOL_M = 1e-6   # --check: largest distance difference that agrees (contact.npz holds float32 metres)


def check_contact(path: Path, seq, rows: slice, hands: dict, parts: dict, n: int) -> dict:
    """`articap contact SEQ --check N`: N frames of contact.npz (evenly spread over the frames with a valid
    hand) recomputed with python-fcl (articap.solvers.fcl_engine: unsigned distances by FCL, signs by
    articap's inside test, crossing triangle pairs by FCL's collide) at the file's own settings, and
    compared: the largest distance difference, the labels that differ, and per hand-part pair the ring
    vertices FCL's pairs give against articap's rings of the same frame.
    -> {"file", "config", "frames": [per frame], "max_diff_m", "label_diffs", "ring_diffs", "ok"}."""
    try:
        from articap.solvers import fcl_engine
        fcl_engine.bvh(np.zeros((3, 3)), np.array([[0, 1, 2]]))
    except ImportError:
        raise ArticapError("--check needs python-fcl: pip install 'articap[fcl]'") from None
    from articap.pipelines.files.contact_file import ContactFile

    if not path.is_file():
        raise ArticapError(f"{path}: no contact file to check; run `articap contact {seq.folder}` first")
    with ContactFile(path) as f:
        sc = f.scalars
        try:
            cfg = ContactConfig(threshold_m=float(sc["threshold_m"]), penetration_cutoff_m=float(sc["penetration_cutoff_m"]),
                                max_distance_m=float(sc["max_distance_m"]))
            span = (int(sc["frame_start"]), int(sc["frame_stop"]))
        except KeyError as e:
            raise ArticapError(f"{path}: lacks {e.args[0]!r} (a damaged contact.npz?)") from None
        want = (seq.first_frame + rows.start, seq.first_frame + rows.stop)
        if span != want or f.frames != rows.stop - rows.start:
            raise ArticapError(f"{path}: covers frames {span[0]}..{span[1] - 1}, the sequence's "
                               f"{want[0]}..{want[1] - 1}: written from other fits? run `articap contact` again")
        obj_valid = np.logical_and.reduce([np.asarray(tr.valid, bool) for tr in parts.values()])
        hand_valid = {side: np.asarray(h.valid, bool) & obj_valid for side, h in hands.items()}
        usable = np.flatnonzero(np.logical_or.reduce(list(hand_valid.values())))
        if not len(usable):
            raise ArticapError(f"{seq.folder}: no frame with a valid hand and object to check")
        picks = usable[np.unique(np.linspace(0, len(usable) - 1, min(n, len(usable))).round().astype(int))]
        hsurf = {side: HandSurface.from_faces(h.faces, h.n_vertices, f"{side} hand") for side, h in hands.items()}
        prepared = {p: fcl_engine.PreparedPart(PartSurface.from_mesh(tr.mesh, p)) for p, tr in parts.items()}
        report = []
        for r in picks:
            frame_hands = {side: (np.asarray(h.pose(np.array([r]))[0], dtype=np.float64), hsurf[side])
                           for side, h in hands.items() if hand_valid[side][r]}
            frame_parts = {p: (prepared[p], np.asarray(tr.R[r], np.float64), np.asarray(tr.t[r], np.float64))
                           for p, tr in parts.items()}
            got = fcl_engine.fcl_frame(frame_hands, frame_parts, cfg)
            row = slice(int(r), int(r) + 1)
            diff, labels, total = 0.0, 0, 0
            for key in [f"{s}_distance" for s in frame_hands] + [f"{p}_distance" for p in parts]:
                stored = f.read(key, row)[0].astype(np.float64)
                mine = got[key]
                both = np.isfinite(stored) & np.isfinite(mine)
                if (np.isfinite(stored) != np.isfinite(mine)).any():
                    diff = float("inf")
                elif both.any():
                    diff = max(diff, float(np.abs(stored[both] - mine[both]).max()))
                lab = key.replace("_distance", "_part" if key.split("_")[0] in hands else "_hand")
                labels += int((f.read(lab, row)[0] != got[lab]).sum())
                total += len(mine)
            pairs = {}
            for (side, p), ((fh, fp, k), (ah, ap)) in got["rings"].items():
                pairs[f"{side}-{p}"] = {"fcl_pairs": k, "fcl_vertices": int(fh.sum() + fp.sum()),
                                        "articap_vertices": int(ah.sum() + ap.sum()),
                                        "differ": int((fh != ah).sum() + (fp != ap).sum())}
            report.append({"frame": int(seq.first_frame + rows.start + r), "max_diff_m": diff,
                           "label_diffs": labels, "labels": total, "pairs": pairs})
    max_diff = max(x["max_diff_m"] for x in report)
    label_diffs = sum(x["label_diffs"] for x in report)
    ring_diffs = sum(v["differ"] for x in report for v in x["pairs"].values())
    return {"file": path, "config": cfg, "frames": report, "max_diff_m": max_diff, "label_diffs": label_diffs,
            "ring_diffs": ring_diffs, "ok": max_diff <= CHECK_TOL_M and label_diffs == 0 and ring_diffs == 0,
            "tolerance_m": CHECK_TOL_M}
