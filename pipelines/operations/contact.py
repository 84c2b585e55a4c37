"""`articap contact` as a function: contact labels and interaction fields of a solved sequence, from its
cached fits (object.npz, hands.npz), without refitting.

Writes SEQUENCE/contact.npz (articap.solvers.contact's labels and signed distances, articap.solvers.fields's
interaction fields, the settings and the frames they cover) and the contact-frequency heatmaps
contact_hands.png and contact_object.png beside it, all three atomically and together.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from articap import __version__
from articap.capture.formats.atomic import atomic_paths
from articap.errors import ArticapError
from articap.pipelines.files.sequence_folder import opened
from articap.pipelines.outputs.heatmaps import write_heatmap
from articap.solvers.contact import ContactConfig, HandTrack, PartTrack, contact_sequence
from articap.solvers.fields import interaction_fields
from articap.solvers.frame_threads import thread_count
from articap.solvers.lbs import shaped_rest

CONTACT_FILE = "contact.npz"
HEATMAP_FILES = ("contact_hands.png", "contact_object.png")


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


def sequence_tracks(seq, rows: slice):
    """(hands {side: HandTrack}, parts {part: PartTrack}, hand data, object track) of a sequence's rows,
    or an ArticapError saying which half is missing."""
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
    hands = {side: HandTrack(vertices=d.vertices()[rows], faces=d.model.faces, valid=d.valid[rows])
             for side, d in hand_data.items()}
    return hands, parts, hand_data, obj_track


def output_names(seq, rows: slice) -> list[str]:
    """contact.npz and its heatmaps for every frame; for a part of the frames (--frames A:B) the same names
    with "_A-B" before the suffix, beside them: a partial run never replaces the whole sequence's labels."""
    if rows.start == 0 and rows.stop == seq.frames:
        return [CONTACT_FILE, *HEATMAP_FILES]
    tag = f"_{seq.first_frame + rows.start}-{seq.first_frame + rows.stop - 1}"
    return [f"{Path(n).stem}{tag}{Path(n).suffix}" for n in (CONTACT_FILE, *HEATMAP_FILES)]


def run_contact(sequence_dir, *, threshold_mm: float | None = None, frames: str | None = None,
                config: ContactConfig | None = None, progress=None, threads: int | None = None) -> dict:
    """Compute and write contact.npz and the heatmaps (for --frames A:B, contact_A-<B-1>.npz and its heatmaps
    beside them: output_names). -> {"written": [paths], "stats": {...}}.
    threads: frames split across this many threads (None: $ARTICAP_THREADS, else every core)."""
    cfg = config or ContactConfig()
    threads = thread_count(threads)   # a bad --threads or $ARTICAP_THREADS fails before any reading
    if threshold_mm is not None:
        if not 0 < threshold_mm < 1000 * cfg.max_distance_m:
            raise ArticapError(f"--threshold-mm must be > 0 and below the distance cap "
                               f"{1000 * cfg.max_distance_m:g} mm, got {threshold_mm}")
        cfg = ContactConfig(**{**cfg.__dict__, "threshold_m": threshold_mm / 1000.0})
    seq = opened(sequence_dir)
    rows = parse_frames(frames, seq.first_frame, seq.frames)
    hands, parts, hand_data, obj_track = sequence_tracks(seq, rows)

    t0 = time.perf_counter()
    labels = contact_sequence(hands, parts, cfg, progress=progress, threads=threads)
    t1 = time.perf_counter()
    fields = interaction_fields(hands, parts, threads=threads)
    t2 = time.perf_counter()

    n = rows.stop - rows.start
    out = Path(seq.folder)
    arrays = {**labels, **fields,
              "frame_start": np.int64(seq.first_frame + rows.start), "frame_stop": np.int64(seq.first_frame + rows.stop),
              "articap_version": np.array(__version__)}
    stats = contact_stats(labels, n)
    stats.update(frames=n, label_seconds=t1 - t0, field_seconds=t2 - t1)
    paths = [out / name for name in output_names(seq, rows)]
    with atomic_paths(*paths) as (tmp_npz, tmp_hands, tmp_obj):
        with open(tmp_npz, "wb") as fh:
            np.savez(fh, **arrays)
        hand_meshes = [(f"{side} hand", _rest_hand(d), d.model.faces, frequency(labels[f"{side}_part"],
                                                                                labels[f"{side}_distance"]))
                       for side, d in hand_data.items()]
        write_heatmap(tmp_hands, hand_meshes, f"{seq.name}: hand vertices in contact with the object")
        obj_meshes = [(f"{obj_track.obj.name} {part}", np.asarray(mesh.vertices), np.asarray(mesh.faces),
                       frequency(labels[f"{part}_hand"], labels[f"{part}_distance"]))
                      for part, mesh in obj_track.obj.meshes.items()]
        write_heatmap(tmp_obj, obj_meshes, f"{seq.name}: object vertices in contact with a hand")
    return {"written": paths, "stats": stats, "config": cfg}


def frequency(label: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Fraction of the valid frames (distance not NaN) in which each vertex is in contact (label > 0)."""
    valid = np.isfinite(distance[:, 0]) if distance.size else np.zeros(0, bool)
    if not valid.any():
        return np.zeros(label.shape[1])
    return (label[valid] > 0).mean(axis=0)


def contact_stats(labels: dict, n: int) -> dict:
    """Per hand: valid frames, frames with any vertex in contact, mean contact vertices in those frames."""
    stats = {}
    for key in sorted(k for k in labels if k.endswith("_part")):
        side = key[: -len("_part")]
        valid = np.isfinite(labels[f"{side}_distance"][:, 0])
        touching = (labels[key] > 0).sum(axis=1)
        stats[side] = {"valid": int(valid.sum()), "contact_frames": int((touching > 0).sum()),
                       "mean_vertices": float(touching[touching > 0].mean()) if (touching > 0).any() else 0.0}
    return stats


def _rest_hand(data) -> np.ndarray:
    """The hand's own shape in the flat rest pose (where a heatmap reads best)."""
    v, _ = shaped_rest(data.model, data.shape)
    return v[0]
