"""Per-marker statistics of a MarkerStream (visibility, gaps) and runs of frames, shared by `articap info`,
calib.json and the commands' reports."""
from __future__ import annotations

import numpy as np

from .clean import find_gaps
from .stream import MarkerStream


def summarize(stream: MarkerStream) -> dict:
    """A JSON-ready summary of a stream.

    Keys: source, rate (Hz), frames, first_frame, duration (s, frames / rate), markers (count),
    labels (list), units (as found in the file, meta['units'], or None), writer (str, the software that wrote
    the file, meta['writer']; '' when unknown, for every format),
    visible (fraction of all samples), visible_fraction {label: float in [0, 1]},
    filled_fraction {label: float}, n_gaps {label: int} (runs of unseen frames, the leading and trailing
    ones included), longest_gap {label: {"frames": int, "seconds": float, "start": int row or None}}.
    """
    T, M = stream.n_frames, stream.n_markers
    vis = stream.visible
    gm, gs, gl = find_gaps(~vis)
    n_gaps = np.bincount(gm, minlength=M)
    longest = np.zeros(M, dtype=np.intp)
    start = np.full(M, -1, dtype=np.intp)
    if len(gl):
        # the longest run per marker: sort by (marker, length desc, start asc) and take each marker's first
        order = np.lexsort((gs, -gl, gm))
        firsts = order[np.r_[True, gm[order][1:] != gm[order][:-1]]]
        longest[gm[firsts]] = gl[firsts]
        start[gm[firsts]] = gs[firsts]
    vf = vis.mean(axis=0) if T else np.zeros(M)
    ff = stream.filled.mean(axis=0) if T else np.zeros(M)
    labels = list(stream.labels)
    return {
        "source": stream.meta.get("source"),
        "rate": stream.rate,
        "frames": T,
        "first_frame": stream.first_frame,
        "duration": T / stream.rate,
        "markers": M,
        "labels": labels,
        "units": stream.meta.get("units"),
        "writer": str(stream.meta.get("writer") or ""),
        "visible": float(vis.mean()) if vis.size else 0.0,
        "visible_fraction": {lab: float(v) for lab, v in zip(labels, vf)},
        "filled_fraction": {lab: float(v) for lab, v in zip(labels, ff)},
        "n_gaps": {lab: int(n) for lab, n in zip(labels, n_gaps)},
        "longest_gap": {
            lab: {"frames": int(n), "seconds": float(n / stream.rate), "start": int(s) if s >= 0 else None}
            for lab, n, s in zip(labels, longest, start)
        },
    }


def format_summary(summary: dict) -> str:
    """A readable text table of `summarize`'s output (one line per marker)."""
    s = summary
    head = [
        f"file        {s['source'] or '(in memory)'}",
        f"writer      {s['writer'] or 'unknown'}",
        f"units       {s['units'] or 'unknown'} (read as metres)",
        f"rate        {s['rate']:g} Hz",
        f"frames      {s['frames']} (first frame {s['first_frame']}, {s['duration']:.3f} s)",
        f"markers     {s['markers']}, {s['visible']:.1%} of samples visible",
        "",
    ]
    shown = {lab: lab if lab.isprintable() else ascii(lab) for lab in s["labels"]}  # no raw control codes
    width = max([len("label")] + [len(v) for v in shown.values()])
    rows = [f"{'label':<{width}}  {'visible':>8}  {'gaps':>5}  {'longest gap':>20}"]
    for lab in s["labels"]:
        g = s["longest_gap"][lab]
        gap = f"{g['frames']} fr / {g['seconds']:.3f} s" if g["frames"] else "-"
        rows.append(f"{shown[lab]:<{width}}  {s['visible_fraction'][lab]:>8.1%}  {s['n_gaps'][lab]:>5}  {gap:>20}")
    return "\n".join(head + rows)


def frame_ranges(mask) -> list[list[int]]:
    """The runs of True in a (T,) bool mask: [[start, stop), ...] rows (stop exclusive), JSON-ready ints."""
    _, start, length = find_gaps(np.asarray(mask, bool)[:, None])
    return [[int(a), int(a + n)] for a, n in zip(start, length)]


def format_ranges(mask, most: int = 8, more: str = ", ... ({n} runs)", *, first: int = 0, none: str = "") -> str:
    """The runs of True in a (T,) bool mask as text with inclusive ends, numbered from `first` (0: rows; a
    capture's first frame number: its frames): '3, 40-79, 100-119'; `none` when there is no run.

    most : runs shown; when there are more, `more` is appended with {n} the number of runs and {extra}
    the number not shown.
    """
    runs = [f"{a + first}" if b - a == 1 else f"{a + first}-{b - 1 + first}" for a, b in frame_ranges(mask)]
    if not runs:
        return none
    return ", ".join(runs[:most]) + (more.format(n=len(runs), extra=len(runs) - most) if len(runs) > most else "")
