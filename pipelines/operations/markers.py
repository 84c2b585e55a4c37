"""The read and clean verbs of a capture's markers: is it this sequence's capture (read), spikes, swaps and
short gaps (clean), and the measured samples the solvers fit (fills are for display and the gap report)."""
from __future__ import annotations

import numpy as np

from articap.capture.anonymous import anonymous_columns
from articap.capture.layout import match_labels
from articap.errors import MarkerDataError

#: how to go on without a marker of object.json or subject.json the capture lacks (object and hands alike)
MISSING_HINT = ("add --allow-missing (in a dataset: allow_missing_markers = true in articap.toml [settings], or "
                "--set) to go on without them")


def measured(stream):
    """The stream with only measured samples: filled ones dropped (solvers fit what the cameras saw;
    a cleaned stream's fills are for display and the gap report)."""
    if not stream.filled.any():
        return stream
    pos = np.where(stream.visible[..., None], stream.positions, np.nan)
    return stream.replace(positions=pos, filled=np.zeros_like(stream.filled))


def check_markers(stream, obj, subject) -> dict:
    """The read stage: which of the object's and the subject's markers the capture holds -> statistics.
    A capture holding neither is the wrong capture: MarkerDataError naming it. (A marker of object.json or of
    a hand in the take that the capture lacks is the object's and the hands' operations to refuse.)"""
    src = stream.meta.get("source", "capture")
    seen = stream.visible.any(axis=0)
    obj_seen = [lab for lab, i in match_labels(obj.marker_labels, stream.labels, subject=obj.name).items() if seen[i]]
    hand_cols = match_labels(list(subject.markers), stream.labels)
    hand_seen = [lab for lab, i in hand_cols.items() if seen[i]]
    unlabelled = len(anonymous_columns(stream))
    if not obj_seen and not hand_seen and not unlabelled:
        raise MarkerDataError(f"{src}: none of object {obj.name}'s {len(obj.marker_labels)} markers nor of the "
                              f"subject's {len(subject.markers)} hand markers is seen in it (it has "
                              f"{', '.join(stream.labels[:4])}{', ...' if stream.n_markers > 4 else ''}); "
                              "is it this sequence's capture?")
    return {"frames": stream.n_frames, "rate": stream.rate, "first_frame": stream.first_frame,
            "markers": stream.n_markers, "seen_fraction": float(stream.visible.mean()) if stream.visible.size else 0.0,
            "object_markers": f"{len(obj_seen)}/{len(obj.marker_labels)}",
            "hand_markers": f"{len(hand_seen)}/{len(subject.markers)}",
            "hands": sorted({subject.markers[lab]["side"] for lab in hand_seen}), "unlabelled_trajectories": unlabelled}


def clean_markers(stream, *, max_gap_s: float):
    """The clean stage: spikes, swaps and short gaps (articap.capture.clean) -> (stream, report)."""
    from articap.capture.clean import clean

    return clean(stream, max_gap=max_gap_s)
