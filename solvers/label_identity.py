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

#: a run beginning this near (metres) where the only run that ended in the frame before was heading goes on from it
LINK = 0.003


class TrajectoryIdentity:
    """Which columns are known not to be which of our markers, as the frames are labelled.

    present : (T, P) bool, a point in the column at the frame ; begun : (T, P) bool, the column's run begins at the
    frame (present, and not in the frame before; none at frame 0) ; column : (T, K) int, the labelling being made
    (the column each marker is on, -1 none), read up to the current frame ; points : (T, P, 3) metres, the columns'
    points (what `moved_runs` gives)."""

    def __init__(self, present: np.ndarray, begun: np.ndarray, column: np.ndarray, points: np.ndarray | None = None):
        self.present, self.begun, self.column, self.points = present, begun, column, points
        P, K = present.shape[1], column.shape[1]
        self.start = np.zeros(P, np.int64)       # the frame the column's current run began
        self.last_col = np.full(K, -1, np.int64)  # the column each marker was on when last labelled, and when
        self.last_at = np.full(K, -1, np.int64)
        self.before = np.full(P, -1, np.int64)   # the run (column) each run goes on from, -1 none
        self.before_run = [(0, 0)] * P           # and that run's frames
        self.f = 0

    def begin(self, f: int):
        """Frame f is being labelled: the runs that begin here noted, each linked to a run that ended in the frame
        before where it goes on (a tracker that cut one marker's trajectory: within LINK of its constant-velocity
        extrapolation, the only one)."""
        self.f = f
        if not f:
            return
        new = self.begun[f].nonzero()[0]
        self.start[new] = f
        self.before[new] = -1
        if not len(new) or self.points is None or f < 2:
            return
        ended = (self.present[f - 1] & ~self.present[f] & self.present[f - 2]).nonzero()[0]
        if not len(ended):
            return
        ahead = 2 * self.points[f - 1, ended] - self.points[f - 2, ended]
        d = np.sqrt(((self.points[f, new][:, None] - ahead[None]) ** 2).sum(-1))
        for i in range(len(new)):
            j = (d[i] < LINK).nonzero()[0]
            if len(j) == 1 and (d[:, j[0]] < LINK).sum() == 1:
                self.before[new[i]] = ended[j[0]]
                self.before_run[new[i]] = (self.start[ended[j[0]]], f)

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
            if a >= f and self.before[c] < 0:
                continue
            run = self.column[a:f, k]
            alien = ((run >= 0) & (run != c)).any()
            b = self.before[c]
            if not alien and b >= 0:   # the run it goes on from
                run = self.column[self.before_run[c][0]:self.before_run[c][1], k]
                alien = ((run >= 0) & (run != b)).any() and not (run == b).any()
            if not alien:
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
