"""What a labelling did, per marker: samples labelled, kept from the input's labels, swaps fixed, pieces
joined and samples left out with why (articap.solvers.labelling.Labelling in, a plain dict out)."""
from __future__ import annotations

import numpy as np

from .label_assign import LABELLED, NONE_NEAR, WHY


def label_report(lab, columns: list[str], prior: np.ndarray, *, rate: float) -> dict:
    """lab : Labelling ; columns : (P,) the input's labels of the labelled columns ; prior : (T, K) int, the
    column the input's own label put each marker on (-1 none) ; rate : Hz.
    -> {"frames", "markers": {label: {"labelled", "kept", "swaps_fixed", "pieces_joined", "left_out":
    {reason: n}}}, "totals": {...}, "parts": {part: frames found}}"""
    col, why = lab.column, lab.why
    T, K = col.shape
    markers = {}
    # a swap fixed: an anonymous trajectory carrying one marker then, without a gap, another (a tracker's
    # swap), or a column the input labelled as a marker now given to another
    P = len(columns)
    owner = np.full((T, P), -1)
    t_idx, k_idx = np.nonzero(col >= 0)
    owner[t_idx, col[t_idx, k_idx]] = k_idx
    chg = (owner[1:] >= 0) & (owner[:-1] >= 0) & (owner[1:] != owner[:-1])
    swaps = np.zeros(K, int)
    for t, p in zip(*np.nonzero(chg)):
        swaps[owner[t + 1, p]] += 1
    relabelled = (prior >= 0) & (col >= 0) & (col != prior)
    for k, label in enumerate(lab.labels):
        c = col[:, k]
        got = c[c >= 0]
        left = {WHY[w]: int(n) for w, n in zip(*np.unique(why[c < 0, k], return_counts=True))
                if w not in (LABELLED, NONE_NEAR)}
        markers[label] = {
            "labelled": int(len(got)),
            "kept": int(((prior[:, k] >= 0) & (c == prior[:, k])).sum()),
            "swaps_fixed": int(swaps[k] + _runs(relabelled[:, k])),
            "pieces_joined": int(max(len(np.flatnonzero(np.diff(got) != 0)), 0)) if len(got) else 0,
            "left_out": left,
        }
    totals = {
        "labelled": sum(m["labelled"] for m in markers.values()),
        "kept": sum(m["kept"] for m in markers.values()),
        "swaps_fixed": sum(m["swaps_fixed"] for m in markers.values()),
        "pieces_joined": sum(m["pieces_joined"] for m in markers.values()),
        "left_out": int(sum(sum(m["left_out"].values()) for m in markers.values())),
    }
    parts = {name: int(np.isfinite(t[:, 0]).sum()) for name, (_, t) in lab.poses.items()}
    return {"frames": int(T), "seconds": float(T / rate), "markers": markers, "totals": totals, "parts": parts}


def _runs(mask: np.ndarray) -> int:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8)]))
    return int((d == 1).sum())
