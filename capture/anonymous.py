"""Trajectories nobody labelled: the names capture systems give them (Vicon `*12`, Motive `Unlabeled 1234`,
Qualisys `Unnamed 3` or an empty label, read as M000..), and articap's own for anonymous points (`*0`, ...:
MCAP point clouds). A raw capture is one holding such columns; articap.pipelines.operations.label names them."""
from __future__ import annotations

import re

import numpy as np

ANONYMOUS = re.compile(r"^(\*\d+|unlabell?ed([ _-]?\d+)?|unnamed([ _-]?\d+)?|m\d{3,})$", re.IGNORECASE)


def anonymous_name(i: int) -> str:
    """articap's name for the i-th anonymous trajectory (Vicon's convention)."""
    return f"*{int(i)}"


def is_anonymous(label: str) -> bool:
    """A label of an unlabelled trajectory (a subject prefix `Sub:` before it is ignored)."""
    return bool(ANONYMOUS.match(str(label).split(":")[-1].strip()))


def anonymous_columns(stream) -> np.ndarray:
    """(n,) int column indices of the stream's anonymous trajectories seen at least once."""
    seen = stream.visible.any(axis=0)
    return np.array([i for i, s in enumerate(stream.labels) if seen[i] and is_anonymous(s)], int)


def link_points(frames, gate: float = 0.02):
    """Anonymous points with no identity (a point cloud per frame) linked into trajectories: each frame's
    points assigned to the previous frame's trajectories by the Hungarian method on distance within `gate`
    (metres), a point left over starting a new one in a column free since an earlier frame (as Vicon reuses its
    `*N` slots). frames : list of (n_i, 3) arrays -> (list of (n_i,) int columns, number of columns)."""
    from scipy.optimize import linear_sum_assignment

    last = np.zeros((0, 3))          # each column's position in the previous frame, NaN when free
    out = []
    for pts in frames:
        pts = np.asarray(pts, float).reshape(-1, 3)
        cols = np.full(len(pts), -1)
        live = np.flatnonzero(np.isfinite(last[:, 0]))
        if len(live) and len(pts):
            D = np.sqrt(((last[live, None] - pts[None]) ** 2).sum(-1))
            r, c = linear_sum_assignment(np.where(D < gate, D, 1e6))
            ok = D[r, c] < gate
            cols[c[ok]] = live[r[ok]]
        new = np.flatnonzero(cols < 0)
        if len(new):
            free = np.flatnonzero(~np.isfinite(last[:, 0]))   # empty in the previous frame at least
            grow = max(0, len(new) - len(free))
            last = np.concatenate([last, np.full((grow, 3), np.nan)])
            slots = np.concatenate([free, np.arange(len(last) - grow, len(last))])[:len(new)]
            cols[new] = slots
        nxt = np.full_like(last, np.nan)
        nxt[cols] = pts
        last = nxt
        out.append(cols)
    return out, len(last)
