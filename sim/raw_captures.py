"""Raw captures made from labelled ones, with the true labels kept: what a lab's system gives before anyone
labels it. Every trajectory is cut into pieces (at its gaps and at random points, where a tracker loses a
marker's identity) that land in anonymous slots (`*0`, `*1`, ... as Vicon names unlabelled trajectories,
a slot reused once free), some pieces continue on a neighbour's marker (a tracker's swap), and ghost
points (reflections) appear near the markers for a few frames.

`make_raw(stream, rng)` -> (raw MarkerStream, truth {"labels" (K,), "column" (T, K) int: the raw column each
marker is in at each frame, -1 where unseen; "ghosts" (T, P) bool: samples that are no marker}).
`score_labels(column, truth_column)` gives recall and wrong-label rates. Metres, frames first.
"""
from __future__ import annotations

import numpy as np

from articap.capture.anonymous import anonymous_name
from articap.capture.stream import MarkerStream


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the True runs of a (T,) bool."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def make_raw(stream: MarkerStream, rng: np.random.Generator, *, labels=None, piece_s: float = 1.0,
             swaps: int = 4, ghosts_per_s: float = 2.0, ghost_s=(0.02, 0.3), ghost_distance=(0.01, 0.04),
             keep=()):
    """Make `stream` raw (see the module docstring).

    labels : the columns made anonymous (default: all but `keep`); keep : labels left as they are
    piece_s : mean length (seconds, exponential) of a piece between two identity losses
    swaps : pieces that continue on the nearest other marker (within 3 cm, both seen) from a random frame
    ghosts_per_s : ghost pieces per second of capture, each ghost_s (min, max) seconds long and
        ghost_distance (min, max) metres from a random anonymised marker, moving with it
    """
    T = stream.n_frames
    names = [s for s in stream.labels if s not in set(keep)] if labels is None else list(labels)
    cols = stream.index(names)
    K = len(names)
    pos = np.where(stream.visible[..., None], stream.positions, np.nan)[:, cols]
    seen = np.isfinite(pos[..., 0])
    # pieces: (marker, start, stop), cut at gaps and at random points
    pieces = []
    for k in range(K):
        for a, b in _runs(seen[:, k]):
            while a < b:
                n = max(2, int(rng.exponential(piece_s * stream.rate)))
                pieces.append([k, a, min(b, a + n)])
                a += n
    owner = np.full((T, K), -1)   # piece index holding marker k at frame t
    for i, (k, a, b) in enumerate(pieces):
        owner[a:b, k] = i
    data = [{k: (a, b)} for k, a, b in pieces]   # piece -> {marker: (start, stop)} segments it carries
    for _ in range(swaps):
        f = int(rng.integers(1, max(T - 1, 2)))
        on = np.flatnonzero(owner[f] >= 0)
        if len(on) < 2:
            continue
        k = int(rng.choice(on))
        d = np.linalg.norm(pos[f, on] - pos[f, k], axis=1)
        d[on == k] = np.inf
        j = int(on[np.argmin(d)])
        if not d.min() < 0.03:
            continue
        pi, pj = owner[f, k], owner[f, j]
        (ka, kb), (ja, jb) = data[pi][k], data[pj][j]
        if pi == pj or j in data[pi] or k in data[pj] or not (ka < f < kb and ja < f < jb):
            continue
        # piece pi carries k up to f, then j; piece pj the other way round
        data[pi][k], data[pj][j] = (ka, f), (ja, f)
        data[pi][j], data[pj][k] = (f, jb), (f, kb)
        owner[f:jb, j] = pi
        owner[f:kb, k] = pj
    # slots: each piece (its whole span) into a free anonymous slot; ghosts the same way
    spans = [(min(a for a, _ in seg.values()), max(b for _, b in seg.values())) for seg in data]
    rate = stream.rate
    n_ghosts = int(round(ghosts_per_s * T / rate))
    ghost_pieces = []
    for _ in range(n_ghosts):
        n = max(2, int(rng.uniform(*ghost_s) * rate))
        a = int(rng.integers(0, max(T - n, 1)))
        k = int(rng.integers(K))
        ok = seen[a:a + n, k]
        if not ok.any():
            continue
        v = rng.normal(size=3)
        off = v / np.linalg.norm(v) * rng.uniform(*ghost_distance)
        ghost_pieces.append((a, a + n, k, off))
        spans.append((a, a + n))
    order = np.argsort([s for s, _ in spans], kind="stable")
    slot_free_at: list[int] = []
    slot_of = np.zeros(len(spans), int)
    for i in order:
        a, b = spans[i]
        free = [s for s, until in enumerate(slot_free_at) if until < a]   # a frame between two pieces
        if free:
            s = int(rng.choice(free))
            slot_free_at[s] = b
        else:
            s = len(slot_free_at)
            slot_free_at.append(b)
        slot_of[i] = s
    P = len(slot_free_at)
    raw = np.full((T, P, 3), np.nan)
    column = np.full((T, K), -1)
    ghosts = np.zeros((T, P), bool)
    for i, seg in enumerate(data):
        for k, (a, b) in seg.items():
            raw[a:b, slot_of[i]] = pos[a:b, k]
            column[a:b, k] = slot_of[i]
    for g, (a, b, k, off) in enumerate(ghost_pieces):
        s = slot_of[len(data) + g]
        x = pos[a:b, k] + off + rng.normal(scale=0.0005, size=(b - a, 3))
        ok = np.isfinite(x[:, 0])
        raw[a:b][ok, s] = x[ok]
        ghosts[a:b, s] = ok
    others = [s for s in stream.labels if s not in set(names)]
    if others:   # the columns kept as they are, after the anonymous ones
        oc = stream.index(others)
        raw = np.concatenate([raw, np.where(stream.visible[:, oc, None], stream.positions[:, oc], np.nan)], axis=1)
        ghosts = np.concatenate([ghosts, np.zeros((T, len(oc)), bool)], axis=1)
    slot_labels = tuple(anonymous_name(s) for s in range(P)) + tuple(others)
    out = MarkerStream(raw, labels=slot_labels, rate=stream.rate, first_frame=stream.first_frame,
                       meta={**stream.meta, "raw": True})
    return out, {"labels": np.array(names), "column": column, "ghosts": ghosts}


def save_raw_truth(path, truth: dict):
    """The raw capture's true labels as an npz (labels (K,), column (T, K), ghosts (T, P)), atomically."""
    from articap.capture.formats.atomic import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, labels=np.asarray(truth["labels"], dtype=str), column=truth["column"],
                            ghosts=truth["ghosts"])
    return path


def load_raw_truth(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {"labels": [str(s) for s in z["labels"]], "column": z["column"], "ghosts": z["ghosts"]}


def score_labels(column: np.ndarray, truth_column: np.ndarray) -> dict:
    """Recall (labelled right / truly seen samples) and wrong (labelled wrong / labelled samples) of a labelling
    `column` (T, K) against the truth (T, K), both raw column indices with -1 for none, same marker order."""
    column, truth_column = np.asarray(column), np.asarray(truth_column)
    seen = truth_column >= 0
    lab = column >= 0
    right = lab & (column == truth_column)
    wrong = lab & ~right
    return {"samples": int(seen.sum()), "labelled": int(lab.sum()), "right": int(right.sum()),
            "wrong": int(wrong.sum()), "recall": float(right.sum() / max(seen.sum(), 1)),
            "wrong_rate": float(wrong.sum() / max(lab.sum(), 1))}
