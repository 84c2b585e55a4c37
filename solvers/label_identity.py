"""Trajectory identity in labelling: a trajectory (a column's run of frames, a `*N` piece) that has been another
physical marker than one of ours is not taken for it when ours is hidden.

A point does not jump between physical markers, so a column that held a point while our marker k was labelled on
another column is, for the rest of its run, some other marker (another subject's, a body's beside a hand, an
object's, a ghost). The one exception is a tracker's exchange: two trajectories that swap their markers both go on,
so when k's own last trajectory still runs, the column may be k's now. Nothing is said of a trajectory that began
while k was hidden (its run has never met k): the gates and the ambiguity rule decide there.
"""
from __future__ import annotations

import numpy as np


class TrajectoryIdentity:
    """Which columns are known not to be which of our markers, as the frames are labelled.

    present : (T, P) bool, a point in the column at the frame ; column : (T, K) int, the labelling being made (the
    column each marker is on, -1 none), read up to the current frame ; points : (T, P, 3) metres, the columns' points
    (what `moved_runs` gives)."""

    def __init__(self, present: np.ndarray, column: np.ndarray, points: np.ndarray | None = None):
        self.present, self.column, self.points = present, column, points
        P, K = present.shape[1], column.shape[1]
        self.start = np.zeros(P, np.int64)       # the frame the column's current run began
        self.last_col = np.full(K, -1, np.int64)  # the column each marker was on when last labelled, and when
        self.last_at = np.full(K, -1, np.int64)
        self.f = 0

    def begin(self, f: int):
        """Frame f is being labelled: the runs that begin here noted."""
        if f:
            self.start[self.present[f] & ~self.present[f - 1]] = f
        self.f = f

    def end(self, f: int):
        """Frame f labelled: each labelled marker's column kept."""
        col = self.column[f]
        ks = (col >= 0).nonzero()[0]
        self.last_col[ks] = col[ks]
        self.last_at[ks] = f

    def foreign(self, ks: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(n,) bool: marker ks[i] may not take column cols[i] this frame (its run held another marker while ks[i]
        was labelled elsewhere, and ks[i]'s own last trajectory has ended)."""
        f = self.f
        out = np.zeros(len(ks), bool)
        if not f:
            return out
        moved = (self.column[f - 1, ks] != cols).nonzero()[0]   # a marker staying on its trajectory is itself
        for i in moved:
            k, c = ks[i], cols[i]
            a = self.start[c]
            if a >= f:
                continue
            run = self.column[a:f, k]
            if not ((run >= 0) & (run != c)).any():
                continue
            own = self.last_col[k]
            if own >= 0 and self.present[f, own] and self.start[own] <= self.last_at[k]:
                continue   # its own trajectory goes on: an exchange of two trajectories' markers
            out[i] = True
        return out

    def moved_runs(self, ks: np.ndarray, cols: np.ndarray, lookback: int):
        """The claims (ks[i] on cols[i]) that join a run begun before this frame which ks[i] was not on in the last one
        -> [(i, frames (n,) of the run before this one, at most `lookback`, its points (n, 3))]."""
        f = self.f
        if not f:
            return []
        out = []
        for i in (self.column[f - 1, ks] != cols).nonzero()[0]:
            a = max(int(self.start[cols[i]]), f - lookback)
            if a < f:
                out.append((i, np.arange(a, f), self.points[a:f, cols[i]]))
        return out
