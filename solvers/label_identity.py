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

#: a run beginning this near (metres) where the only run that ended in the frame before was heading goes on from it;
#: after a gap of g frames (up to LINK_FRAMES) within LINK + LINK_GROWTH (g - 1), when none of ours ever held the
#: ended run (on simulated hand takes at 120 Hz a marker came back within 1.2-1.6 mm of that line a frame of its gap,
#: another marker's run at 7.6 mm or more: a neighbour of ours, whose link would lock our marker out, is left alone)
LINK, LINK_GROWTH, LINK_FRAMES = 0.003, 0.001, 10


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
        self.ended = []       # runs ended lately: (column, last frame, first frame, velocity, one of ours held it)
        self.claimed = np.zeros(P, bool)         # one of ours has held the column's current run
        self.f = 0

    def begin(self, f: int):
        """Frame f is being labelled: the runs that begin here noted, each linked to a run that ended in the
        LINK_FRAMES before where it goes on (a tracker that cut one marker's trajectory, or lost it for a few frames:
        near its constant-velocity extrapolation, the only one either way). Ended runs are kept by their frames, not
        their column: a raw capture's slot may hold another trajectory by then."""
        self.f = f
        if not f:
            return
        if self.points is not None and f >= 2:
            gone = (self.present[f - 1] & ~self.present[f] & self.present[f - 2]).nonzero()[0]
            # a run ours held is linked only across a tracker's cut (the frame before), another's across a gap too
            self.ended = [e for e in self.ended if e[1] >= f - LINK_FRAMES and not e[4]] + [
                (int(c), f - 1, int(self.start[c]), self.points[f - 1, c] - self.points[f - 2, c], bool(self.claimed[c]))
                for c in gone]
        new = self.begun[f].nonzero()[0]
        self.start[new] = f
        self.before[new] = -1
        self.claimed[new] = False
        if not len(new) or not self.ended:
            return
        cols = np.array([e[0] for e in self.ended])
        last = np.array([e[1] for e in self.ended])
        gap = (f - last)[:, None]
        ahead = self.points[last, cols] + gap * np.array([e[3] for e in self.ended])
        d = np.sqrt(((self.points[f, new][:, None] - ahead[None]) ** 2).sum(-1))
        near = d < (LINK + LINK_GROWTH * (gap[:, 0] - 1))[None]
        for i in range(len(new)):
            j = near[i].nonzero()[0]
            if len(j) == 1 and near[:, j[0]].sum() == 1:
                c, e, a = self.ended[j[0]][:3]
                self.before[new[i]] = c
                self.before_run[new[i]] = (a, e + 1)

    def end(self, f: int):
        """Frame f labelled: each labelled marker's column kept."""
        col = self.column[f]
        ks = (col >= 0).nonzero()[0]
        self.last_col[ks] = col[ks]
        self.last_at[ks] = f
        self.claimed[col[ks]] = True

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
