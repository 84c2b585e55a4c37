"""The contact verb: contact labels and interaction fields of a solved sequence, from its cached fits
(object.npz, hands.npz), without refitting.

`contact(seq, ...)` takes an opened sequence (articap.pipelines.files.sequence_folder.Sequence), checks the
settings, the frames and that the sequence has both hands and a meshed object, and returns a ContactRun:
its windows() label WINDOW_FRAMES frames at a time (labelled_windows) and yield each window's arrays
(articap.solvers.contact's labels and signed distances, articap.solvers.fields's interaction fields), so a
caller writes them as they come and the memory does not grow with the capture's length; then its stats()
and heatmaps() (the contact frequency per vertex). Nothing is read or written here beyond the sequence
given: `articap contact` and the runner's contact stage write contact.npz and the heatmaps
(articap.pipelines.outputs.contact_outputs), with the names output_names gives.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from articap import __version__
from articap.errors import ArticapError
from articap.pipelines.files.contact_file import CHUNK_FRAMES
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


class ContactRun:
    """The contact verb's result for rows of a sequence, made as it is read (contact() builds it).

    frames, scalars (contact.npz's 0-d members: the settings, frame_start, frame_stop, articap_version),
    names (the output file names, output_names), window (frames a window holds), config (ContactConfig);
    windows() yields {key: (n, V) array} per window of frames, in order, once; after them stats() (per hand:
    valid frames, frames in contact, mean vertices; frames; label and field seconds) and heatmaps() ->
    [(title, [(name, vertices, faces, frequency)])] for the hands and the object, in HEATMAP_FILES' order."""

    def __init__(self, seq, rows: slice, cfg: ContactConfig, *, threads: int, progress=None):
        self.name = seq.name
        self.config, self.threads, self.progress = cfg, threads, progress
        self.hands, self.parts, self.hand_data, self.obj_track = sequence_scene(seq, rows)
        self.frames = rows.stop - rows.start
        self.names = output_names(seq, rows)
        self.window = WINDOW_FRAMES
        self.scalars = {**settings(cfg), "frame_start": np.int64(seq.first_frame + rows.start),
                        "frame_stop": np.int64(seq.first_frame + rows.stop), "articap_version": np.array(__version__)}
        self.tally = ContactTally()
        self.seconds = [0.0, 0.0]
        self._read = False

    def windows(self):
        if self._read:
            raise RuntimeError("a ContactRun's windows are read once")
        self._read = True
        label = lambda h, p: contact_sequence(h, p, self.config, progress=self.progress, threads=self.threads)
        for _, arrays, (t_label, t_fields) in labelled_windows(self.hands, self.parts, label, threads=self.threads,
                                                               window=self.window):
            self.tally.add(arrays)
            self.seconds[0] += t_label
            self.seconds[1] += t_fields
            yield arrays

    def stats(self) -> dict:
        return {**self.tally.stats(), "frames": self.frames, "label_seconds": self.seconds[0],
                "field_seconds": self.seconds[1]}

    def heatmaps(self) -> list:
        hands = [(f"{side} hand", _rest_hand(d), d.model.faces, self.tally.frequency(f"{side}_part", d.model.n_vertices))
                 for side, d in self.hand_data.items()]
        obj = [(f"{self.obj_track.obj.name} {part}", np.asarray(mesh.vertices), np.asarray(mesh.faces),
                self.tally.frequency(f"{part}_hand", len(mesh.vertices)))
               for part, mesh in self.obj_track.obj.meshes.items()]
        return [(f"{self.name}: hand vertices in contact with the object", hands),
                (f"{self.name}: object vertices in contact with a hand", obj)]


def contact(seq, *, threshold_mm: float | None = None, frames: str | None = None,
            config: ContactConfig | None = None, progress=None, threads: int | None = None) -> ContactRun:
    """The verb's checks, then its run over a sequence's rows (ContactRun; the labelling happens as its
    windows are read). seq : an opened Sequence; frames : --frames A:B (None: every frame);
    threads : frames split across this many threads (None: $ARTICAP_THREADS, else every core)."""
    cfg = config or ContactConfig()
    threads = thread_count(threads)   # a bad --threads or $ARTICAP_THREADS fails before any reading
    if threshold_mm is not None:
        if not 0 < threshold_mm < 1000 * cfg.max_distance_m:
            raise ArticapError(f"--threshold-mm must be > 0 and below the distance cap "
                               f"{1000 * cfg.max_distance_m:g} mm, got {threshold_mm}")
        cfg = ContactConfig(**{**cfg.__dict__, "threshold_m": threshold_mm / 1000.0})
    rows = parse_frames(frames, seq.first_frame, seq.frames)
    return ContactRun(seq, rows, cfg, threads=threads, progress=progress)


def _rest_hand(data) -> np.ndarray:
    """The hand's own shape in the flat rest pose (where a heatmap reads best)."""
    v, _ = shaped_rest(data.model, data.shape)
    return v[0]
