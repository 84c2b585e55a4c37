"""Labelling raw captures: anonymous points (trajectory pieces, swaps, ghosts) become the markers of an
object's rigid parts and of the hands, frame by frame.

Each entity (a rigid part, a hand) predicts where its markers are in the next frame from the frames
labelled so far; the free points of that frame within a marker's gate are assigned to its markers by the
Hungarian method (scipy's linear_sum_assignment), a small bonus keeping a marker on the trajectory it was
on (or on the column the input's own label gives). An assignment is kept only when it is clear: when a
second point is within `margin` of the best for that marker, or the point is as near another marker's
prediction (of any entity), the sample is left unlabelled rather than guessed. Rigid parts go first (their
fitted pose predicts to a fraction of a millimetre and they claim their points), then the hands.

* Rigid part: constant-velocity prediction of its markers from the two previous poses, assignment in the
  prediction gate, Kabsch on the assigned markers with the residual check, then every marker's nearest
  point within the fit gate of the fitted pose (on raw columns the clear nearest points of the prediction itself
  are taken when their fit holds, the assignment skipped). A part not found (too few markers, or a lost track) is
  searched for among the free points by its rest geometry (articap.solvers.label_rigid.find_rigid); a
  symmetric match is left alone. The moving part of an articulated object is tied to the base by the
  calibrated axis: with fewer than three of its markers assigned, its angle is fitted to those it has.
* Hand: articap.solvers.label_hands.

Pure: arrays in, a Labelling out. Metres, frames first.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .label_assign import (
    AMBIGUOUS,
    BAD_FIT,
    DISAGREE,
    FOREIGN,
    LABELLED,
    NEARER_OTHER,
    NONE_NEAR,
    NOT_FOUND,
    Frame,
    LabelConfig,
    assign_gated,
)
from .label_hands import HandTracker
from .label_identity import TrajectoryIdentity
from .label_kernels import clear_nearest, fit_dropping
from .label_rigid import best_unique, find_rigid, kabsch, model_triples, spread

#: frames of a run a rigid part's marker joins that are checked against the part's poses (label_identity)
RUN_LOOKBACK = 30
#: the second principal spread (metres) of the markers a pose was claimed with for it to place the part's other
#: markers (a nearly collinear set leaves the rotation about its line to chance: a closed scissors' half)
BRACED = 0.01
#: the reasons clear_nearest gives, in its order
_CODES = np.array([BAD_FIT, NONE_NEAR, AMBIGUOUS, NEARER_OTHER], np.int8)


@dataclass(frozen=True, eq=False)
class RigidPart:
    """A rigid cluster of markers: name ("box:base"), labels (M,), rest (M, 3) metres in the part's frame."""

    name: str
    labels: tuple
    rest: np.ndarray


@dataclass(frozen=True, eq=False)
class Hinge:
    """The axis tying an object's moving part to its base: both part names, axis point (3,) and unit
    direction (3,) in the canonical frame (the parts' rest positions are canonical, articulation 0), and the
    articulation range (radians) a part is looked for in (what tells congruent halves, scissors', apart)."""

    base: str
    moving: str
    point: np.ndarray
    direction: np.ndarray
    range: tuple = (-np.pi, np.pi)


@dataclass(frozen=True, eq=False)
class Labelling:
    """What labelling found.

    labels : (K,) the markers ; column : (T, K) int, the point (column of the input) each marker is at,
    -1 where unlabelled ; why : (T, K) int8, LABELLED or the reason (WHY) it was left out
    poses : {part name: (R (T, 3, 3), t (T, 3))} NaN where the part was not found
    """

    labels: tuple
    column: np.ndarray
    why: np.ndarray
    poses: dict = field(default_factory=dict)

    def positions(self, points: np.ndarray) -> np.ndarray:
        """(T, K, 3) metres of the labelled markers, NaN where unlabelled; points : (T, P, 3) as labelled."""
        T = len(points)
        out = np.full((T, len(self.labels), 3), np.nan)
        t, k = np.nonzero(self.column >= 0)
        out[t, k] = points[t, self.column[t, k]]
        return out


class RigidTracker:
    """One rigid part over the frames (see the module docstring)."""

    def __init__(self, part: RigidPart, index: np.ndarray, cfg: LabelConfig, T: int):
        self.part, self.index, self.cfg = part, np.asarray(index, int), cfg
        self.rest = np.asarray(part.rest, float)
        self.M = len(self.rest)
        self.min_found = min(cfg.min_found, self.M)
        self.triples = model_triples(self.rest)
        self.R = np.full((T, 3, 3), np.nan)
        self.t = np.full((T, 3), np.nan)
        self.braced = np.zeros(T, bool)   # the frame's pose claimed with markers spread in two directions
        self.hinge = None        # (Hinge, base tracker) for a moving part
        self._angle = None       # last articulation angle (radians) of a moving part, or
        self._angle_at = None    # the frame it is to be worked out from
        self.lost_at = 0
        self.searches = 0
        self.need_search = True
        self._gate = np.full(self.M, cfg.gate)
        self._at, self._x = (-1, -1), (None, None)

    def _posed(self, f):
        if self._at[0] != f:   # the last two frames' posed markers are kept: each is asked for twice
            self._at = (f, self._at[0])
            self._x = (self.rest @ self.R[f].T + self.t[f], self._x[0])
        return self._x[0]

    def predict(self, f):
        """(M, 3) predicted positions and (M,) gates (NaN rows when the part was not found at f-1)."""
        if f >= 1 and np.isfinite(self.t[f - 1, 0]):
            if f >= 2 and np.isfinite(self.t[f - 2, 0]):
                x2 = self._x[0] if self._at[0] == f - 2 else self.rest @ self.R[f - 2].T + self.t[f - 2]
                return 2 * self._posed(f - 1) - x2, self._gate
            return self._posed(f - 1), 1.5 * self._gate
        return np.full((self.M, 3), np.nan), np.zeros(self.M)

    def step(self, f, frame: Frame, cont, prior, column, why, predicted=None):
        """Track the part into frame f; predicted : this frame's `predict(f)` when made already."""
        cfg = self.cfg
        pred, gate = self.predict(f) if predicted is None else predicted
        pts = frame.pts
        pose = None
        if gate is self._gate and not (prior >= 0).any() and self._quick(f, frame, pred, column, why):
            return   # (the input's own labels, where it has them, go through the assignment's continuity)
        cand = frame.free.nonzero()[0]
        if np.isfinite(pred[0, 0]):
            r, c, d, _, _ = assign_gated(pred, gate, pts, cand, cont, cfg)
            pose = self._fit(r, c, pts)
        if pose is None and (prior >= 0).sum() >= 3:
            ok = ((prior >= 0) & frame.free[np.maximum(prior, 0)]).nonzero()[0]
            pose = self._fit(ok, prior[ok], pts)
        if pose is None and self.hinge is not None:
            pose = self._hinged(f, frame, cont)
        self.need_search = pose is None
        if pose is None:
            if f and np.isfinite(self.t[f - 1, 0]):
                self.lost_at = f
            why[self.index] = NOT_FOUND
            return
        self._final(f, frame, pose, column, why)

    def _quick(self, f, frame, pred, column, why) -> bool:
        """Tracked with a constant-velocity prediction: each marker's clear nearest point (`_final`'s rule) taken
        straight from the prediction, kept when enough markers are found and their fit leaves none beyond the fit
        gate; else False and the gated assignment decides."""
        cfg = self.cfg
        cand = frame.free.nonzero()[0]
        if not len(cand):
            return False
        cols, why_m = self._own(frame, *clear_nearest(pred, frame.pts, cand, self.index, frame.pred, cfg.fit_gate,
                                                      cfg.gate, cfg.margin, _CODES))
        rows = (cols >= 0).nonzero()[0]
        if len(rows) < self.min_found:
            return False
        R, t, keep, ok = fit_dropping(self.rest, frame.pts, rows, cols[rows], cfg.fit_gate, 1e-3)
        if not (ok and keep.all()):
            return False
        self.need_search = False
        self.R[f], self.t[f] = R, t
        why[self.index] = why_m
        self._claim(f, frame, rows, cols[rows], column, why)
        return True

    def _own(self, frame, cols, why_m):
        """The nearest points cols (M,) (-1 none) less those whose trajectory another marker held (label_identity),
        and the reasons why_m (M,)."""
        rows = (cols >= 0).nonzero()[0]
        bad = frame.foreign(self.index[rows], cols[rows])
        if frame.identity is not None:
            for i, fr, x in frame.identity.moved_runs(self.index[rows], cols[rows], RUN_LOOKBACK):
                bad[i] |= self._off_part(rows[i], fr, x)
        if bad.any():
            cols, why_m = cols.copy(), why_m.copy()
            cols[rows[bad]] = -1
            why_m[rows[bad]] = FOREIGN
        return cols, why_m

    def _off_part(self, m, frames, x) -> bool:
        """A run of points x (n, 3) at `frames` (n,) that moved against the part: off marker m's place on it by more
        than the fit gate in a frame where the part was found (a rigid marker keeps its place; a passing forearm's
        or a ghost's does not)."""
        ok = np.isfinite(self.t[frames, 0]) & np.isfinite(x[:, 0]) & self.braced[frames]
        if not ok.any():
            return False
        R, t = self.R[frames[ok]], self.t[frames[ok]]
        local = np.einsum("nji,nj->ni", R, x[ok] - t)   # R.T (x - t): the points in the part's frame
        return bool(np.sqrt(((local - self.rest[m]) ** 2).sum(1)).max() > self.cfg.fit_gate)

    def _claim(self, f, frame, rows, cols, column, why):
        column[self.index[rows]] = cols
        why[self.index[rows]] = LABELLED
        self.braced[f] = len(rows) >= 3 and spread(self.rest[rows]) >= BRACED
        frame.free[cols] = False
        frame.pred[self.index[rows]] = frame.pts[cols]   # found: the others compare with where it is
        if self.hinge is not None and np.isfinite(self.hinge[1].t[f, 0]):
            self._angle_at = f   # the articulation angle of this frame, worked out when asked for (`angle`)

    def search(self, f, frame: Frame, cont, column, why, others=()):
        """A part not tracked into this frame, looked for among the points nobody tracked claimed. A match that
        fits another part of the same object as well (congruent halves) is left alone while that part is lost."""
        cfg = self.cfg
        cand = frame.free.nonzero()[0]
        partner = self.hinge_partner()
        if partner is not None and np.isfinite(partner.t[f, 0]):
            pose = self._from_partner(f, frame)   # the other part is found: the hinge's angles say where this is
            if pose is not None:
                self.need_search = False
                self._final(f, frame, pose, column, why)
                return
        due = f - self.lost_at < 8 or (f - self.lost_at) % cfg.refind_every == 0
        if not due or len(cand) < self.min_found:
            return
        self.searches += 1
        hits = find_rigid(self.rest, frame.pts[cand], tol=cfg.signature_tol, fit_gate=cfg.fit_gate,
                          min_found=self.min_found, triples=self.triples)
        hit = best_unique(hits, margin=cfg.tie_rms)
        if hit is None and hits and self.hinge_partner() is not None:
            # as good hypotheses (congruent halves): the one whose partner part sits where the hinge says
            alike = [h for h in hits if h.n == hits[0].n and h.rms - hits[0].rms <= cfg.tie_rms]
            counts = [self.partner_count(h.R, h.t, frame.pts[np.setdiff1d(cand, cand[h.points[h.points >= 0]])])
                      for h in alike]
            order = np.argsort(counts)[::-1]
            if counts[order[0]] > (counts[order[1]] if len(order) > 1 else 0):
                hit = alike[order[0]]
        if hit is None:
            return
        mine = cand[hit.points[hit.points >= 0]]
        for other in others:
            if other is self or not other.need_search or other.M < hit.n:
                continue
            twin = find_rigid(other.rest, frame.pts[mine], tol=cfg.signature_tol, fit_gate=cfg.fit_gate,
                              min_found=hit.n, triples=other.triples)
            if twin and twin[0].rms <= hit.rms + cfg.tie_rms:
                # congruent parts: the hinge tells them apart, when the rest of the object is where it says
                if self.hinge_partner() is not other:
                    return
                free = np.setdiff1d(cand, mine)
                as_me = self.partner_count(hit.R, hit.t, frame.pts[free])
                as_other = other.partner_count(twin[0].R, twin[0].t, frame.pts[free])
                if not as_me > as_other:
                    return
        self.need_search = False
        self._final(f, frame, (hit.R, hit.t, None), column, why)

    def _fit(self, rows, cols, pts):
        """Kabsch on (rows, cols), dropping the worst marker while any is off by more than the fit gate."""
        rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
        if len(rows) < 3:
            return None
        R, t, keep, ok = fit_dropping(self.rest, pts, rows, cols, self.cfg.fit_gate, 1e-3)
        return (R, t, rows[keep]) if ok else None

    def _final(self, f, frame, pose, column, why):
        """Every marker's nearest free point within the fit gate of `pose`, when clear; the pose refitted."""
        cfg = self.cfg
        R, t, fitted = pose
        pred = self.rest @ R.T + t
        cand = frame.free.nonzero()[0]
        if not len(cand):
            why[self.index] = NONE_NEAR
            return
        cols, why_m = self._own(frame, *clear_nearest(pred, frame.pts, cand, self.index, frame.pred, cfg.fit_gate,
                                                      cfg.gate, cfg.margin, _CODES))
        why[self.index] = why_m
        rows = (cols >= 0).nonzero()[0]
        cols = cols[rows]
        if len(rows) >= 3 and (fitted is None or not np.array_equal(rows, fitted)) and (len(rows) > 4 or spread(self.rest[rows]) > 1e-3):
            R, t = kabsch(self.rest[rows], frame.pts[cols])
        elif len(rows) == 0:
            return
        self.R[f], self.t[f] = R, t
        self._claim(f, frame, rows, cols, column, why)

    # -- the moving part of an articulated object --------------------------------------------------
    def hinge_partner(self):
        """The other part of this part's articulated object (None for a rigid part)."""
        if self.hinge is not None:
            return self.hinge[1]
        return getattr(self, "moving_part", None)

    def _from_partner(self, f, frame, steps: int = 720):
        """This part's pose from its hinge partner's at f: the articulation angle at which most of this part's
        markers land on free points (at least two, or all of a part of fewer), None when no angle does."""
        partner = self.hinge_partner()
        cand = frame.free.nonzero()[0]
        if not len(cand):
            return None
        n, R, t = partner._partner_poses(partner.R[f], partner.t[f], frame.pts[cand], steps)
        if n < min(2, self.M):
            return None
        return R, t, None

    def _partner_poses(self, R, t, pts, steps):
        """(most partner markers on pts, the partner's R, t at that angle) over a grid of angles."""
        from articap.geometry.rotations import axis_angle_to_matrix

        partner = self.hinge_partner()
        hinge = (self.hinge or partner.hinge)[0]
        p, d = hinge.point, hinge.direction
        lo, hi = hinge.range
        Ra = axis_angle_to_matrix(np.linspace(lo, hi, steps)[:, None] * d)
        if self.hinge is not None:
            Rq = R @ np.swapaxes(Ra, 1, 2)
            tq = t - np.einsum("sij,sj->si", Rq, p - Ra @ p)
        else:
            Rq = R @ Ra
            tq = (p - Ra @ p) @ R.T + t
        x = np.einsum("sij,mj->smi", Rq, partner.rest) + tq[:, None]
        dist = np.sqrt(((x[:, :, None] - pts[None, None]) ** 2).sum(-1)).min(-1)
        within = dist < 2 * self.cfg.fit_gate
        count = within.sum(1)
        score = count - 1e-3 * np.where(within, dist, 0).sum(1) / np.maximum(count, 1)
        s = int(np.argmax(score))
        return int(count[s]), Rq[s], tq[s]

    def partner_count(self, R, t, pts, steps: int = 180) -> int:
        """With this part at (R, t): the most markers of its hinge partner that land within twice the fit gate
        of `pts` (N, 3) over the articulation angles (a grid of `steps`)."""
        if self.hinge_partner() is None or not len(pts):
            return 0
        return self._partner_poses(R, t, pts, steps)[0]

    @property
    def angle(self):
        """The last articulation angle (radians) of a moving part, None before one is known."""
        if self._angle_at is not None:
            self._angle, self._angle_at = self._angle_of(self._angle_at), None
        return self._angle

    @angle.setter
    def angle(self, value):
        self._angle, self._angle_at = value, None

    def _angle_of(self, f):
        hinge, base = self.hinge
        Rrel = base.R[f].T @ self.R[f]
        d = hinge.direction
        s = 0.5 * d @ np.array([Rrel[2, 1] - Rrel[1, 2], Rrel[0, 2] - Rrel[2, 0], Rrel[1, 0] - Rrel[0, 1]])
        c = 0.5 * (np.trace(Rrel) - 1)
        return float(np.arctan2(s, c))

    def _hinge_pose(self, Rb, tb, angle):
        from articap.geometry.rotations import axis_angle_to_matrix

        hinge, _ = self.hinge
        Ra = axis_angle_to_matrix(angle * hinge.direction)
        return Rb @ Ra, Rb @ (hinge.point - Ra @ hinge.point) + tb

    def _hinged(self, f, frame, cont):
        """The moving part from the base's pose at f and the axis: the last angle predicts its markers, the
        angle is fitted to those assigned (one suffices)."""
        hinge, base = self.hinge
        if self.angle is None or not np.isfinite(base.t[f, 0]):
            return None
        Rb, tb = base.R[f], base.t[f]
        R, t = self._hinge_pose(Rb, tb, self.angle)
        pred = self.rest @ R.T + t
        r, c, d, s_row, s_col = assign_gated(pred, np.full(self.M, self.cfg.gate), frame.pts,
                                             frame.free.nonzero()[0], cont, self.cfg)
        clear = (s_row - d > self.cfg.margin) & (s_col - d > self.cfg.margin)
        r, c = r[clear], c[clear]
        if not len(r):
            return None
        # the angle about the axis that best carries the rest markers onto the assigned points (closed form)
        p, dirn = hinge.point, hinge.direction
        x = self.rest[r] - p
        y = (frame.pts[c] - tb) @ Rb - p
        xp = x - np.outer(x @ dirn, dirn)
        A = (y * xp).sum()
        B = (y * np.cross(dirn, xp)).sum()
        angle = float(np.arctan2(B, A))
        R, t = self._hinge_pose(Rb, tb, angle)
        res = np.linalg.norm(self.rest[r] @ R.T + t - frame.pts[c], axis=1)
        if res.max() > self.cfg.fit_gate:
            return None
        self.angle = angle
        return R, t, None


def candidate_prior(n_frames, labels, prior):
    """(T, K) int of the input's own labels: prior {label: column} -> -1 where none."""
    out = np.full((n_frames, len(labels)), -1, int)
    for k, lab in enumerate(labels):
        if lab in prior:
            out[:, k] = prior[lab]
    return out


def label_points(points: np.ndarray, parts=(), hinges=(), hands=(), *, prior=None,
                 cfg: LabelConfig = LabelConfig()) -> Labelling:
    """Label anonymous points.

    points : (T, P, 3) metres, NaN where a column holds no point (the candidate columns of a capture)
    parts : RigidPart per rigid part (an object's base and moving part), labelled first
    hinges : Hinge per articulated object (its parts among `parts`)
    hands : articap.solvers.label_hands.HandEntity per hand
    prior : (T, K) int, the column the input's own label puts each marker on (-1 none), K = the markers of
        parts then hands in order; kept where it agrees with the geometry
    -> Labelling; an entity whose settings ask (RigSettings.both_ways: a body) is labelled backward in time too,
    the passes merged for its markers (`merge_passes`)
    """
    fwd = _label_pass(points, parts, hinges, hands, prior, cfg)
    two = np.concatenate([np.zeros(0, bool), *(np.zeros(len(p.labels), bool) for p in parts),
                          *(np.full(len(h.labels), h.settings.both_ways) for h in hands)])
    if not two.any():
        return fwd
    back = _label_pass(np.asarray(points)[::-1], parts, hinges, hands, None if prior is None else prior[::-1], cfg)
    return merge_passes(fwd, back, two)


def merge_passes(fwd: Labelling, back: Labelling, two=None) -> Labelling:
    """A forward pass and a backward one (its frames reversed) made one for the markers `two` (K,) bool (None: all;
    the others keep the forward pass's labels): where the passes label a marker on two points it is left out
    (DISAGREE); a sample only the backward pass labels is added where its point is nobody else's in the frame and
    its stretch of such samples runs into a frame both passes label alike (else DISAGREE). Poses: the forward pass's,
    the backward's where it has none."""
    f, b = fwd.column, back.column[::-1]
    two = np.ones(f.shape[1], bool) if two is None else np.asarray(two, bool)
    split = two & (f >= 0) & (b >= 0) & (f != b)
    column = np.where(split, -1, f)
    why = np.where(split, DISAGREE, fwd.why).astype(np.int8)
    # (frame, point) keys: a backward-only sample whose point another marker holds, or two of them want, is not added
    P = int(max(f.max(), b.max())) + 1
    t, k = np.nonzero(two & (f < 0) & (b >= 0))
    key = t * P + b[t, k]
    ht, hk = np.nonzero(column >= 0)
    _, inv, n = np.unique(key, return_inverse=True, return_counts=True)
    ok = ~np.isin(key, ht * P + column[ht, hk]) & (n[inv] == 1)
    # ... and only a stretch that runs on, frame by frame, into a frame both passes agree on (a pass that lost the
    # marker found it again where the other held it): the backward pass's own mistakes elsewhere are not taken
    if len(t):
        agree = two & (f >= 0) & (f == b)
        only = np.zeros_like(agree)
        only[t, k] = True
        g = (agree | only).T                                          # (K, T)
        start = g & ~np.hstack([np.zeros((g.shape[0], 1), bool), g[:, :-1]])
        comp = np.cumsum(start.ravel()).reshape(g.shape)              # stretch ids, marker by marker
        touched = np.bincount(comp.ravel(), weights=agree.T.ravel(), minlength=comp.max() + 1) > 0
        ok &= touched[comp[k, t]]
    column[t[ok], k[ok]] = b[t[ok], k[ok]]
    why[t[ok], k[ok]] = LABELLED
    why[t[~ok], k[~ok]] = DISAGREE
    poses = {}
    for name, (R, tr) in fwd.poses.items():
        Rb, tb = (a[::-1] for a in back.poses[name])
        gap = ~np.isfinite(tr[:, 0])
        poses[name] = (np.where(gap[:, None, None], Rb, R), np.where(gap[:, None], tb, tr))
    return Labelling(fwd.labels, column, why, poses)


def _label_pass(points, parts, hinges, hands, prior, cfg) -> Labelling:
    """One pass of label_points over the frames in their order."""
    points = np.asarray(points, float)
    T, P, _ = points.shape
    labels = tuple(lab for e in (*parts, *hands) for lab in e.labels)
    K = len(labels)
    if len(set(labels)) != K:
        raise ValueError("a marker label belongs to two entities")
    prior = np.full((T, K), -1, int) if prior is None else np.asarray(prior, int)
    column = np.full((T, K), -1, int)
    why = np.full((T, K), NONE_NEAR, np.int8)
    present = np.isfinite(points[..., 0])
    trackers, at = [], 0
    by_name = {}
    for part in parts:
        tr = RigidTracker(part, np.arange(at, at + len(part.labels)), cfg, T)
        by_name[part.name] = tr
        trackers.append(tr)
        at += len(part.labels)
    for h in hinges:
        if h.moving in by_name and h.base in by_name:
            by_name[h.moving].hinge = (h, by_name[h.base])
            by_name[h.base].moving_part = by_name[h.moving]
    rigid = list(trackers)
    base_of = by_name[hinges[0].base] if hinges else (trackers[0] if trackers else None)
    for hand in hands:
        trackers.append(HandTracker(hand, np.arange(at, at + len(hand.labels)), cfg, T, base=base_of))
        trackers[-1].points = points
        at += len(hand.labels)
    lab_pos = np.full((T, K, 3), np.nan)
    runs = [slice(tr.index[0], tr.index[-1] + 1) for tr in trackers]   # each entity's markers: a run of K
    is_rigid = [isinstance(tr, RigidTracker) for tr in trackers]
    hand_trackers = trackers[len(rigid):]
    begun = np.zeros_like(present)               # a point whose column's run begins in the frame
    begun[1:] = present[1:] & ~present[:-1]
    identity = TrajectoryIdentity(present, begun, column, points)
    for f in range(T):
        frame = Frame(points[f], present[f], begun[f])
        if cfg.identity:
            identity.begin(f)
            frame.identity = identity
        frame.pred = np.full((K, 3), np.nan)
        preds = [tr.predict(f) if r else tr.predict(f, lab_pos) for tr, r in zip(trackers, is_rigid)]
        for s, (p, _) in zip(runs, preds):
            frame.pred[s] = p
        cont = column[f - 1] if f else np.full(K, -1)
        cont = np.where(prior[f] >= 0, prior[f], cont)
        col_f, why_f = column[f], why[f]
        # tracked entities first, each claiming its points (and setting frame.pred of the markers it found to
        # their points: the others compare with where they are); then the lost ones search what is left; then
        # the hands' rig passes bring back markers among the points nobody claimed
        prior_f = prior[f]
        for tr, r, s, (p, g) in zip(trackers, is_rigid, runs, preds):
            if r:
                tr.step(f, frame, cont[s], prior_f[s], col_f, why_f, predicted=(p, g))
            else:
                tr.step(f, frame, p, g, cont[s], prior_f[s], col_f, why_f)
        for tr, r, s in zip(trackers, is_rigid, runs):
            if tr.need_search:
                if r:
                    tr.search(f, frame, cont[s], col_f, why_f, others=rigid)
                else:
                    tr.search(f, frame, cont[s], col_f, why_f)
        for tr, s in zip(hand_trackers, runs[len(rigid):]):
            tr.late(f, frame, cont[s], col_f, why_f)
        for tr in hand_trackers:
            tr.finish(f, col_f)
        if cfg.identity:
            identity.end(f)
        k = (col_f >= 0).nonzero()[0]
        lab_pos[f, k] = points[f, col_f[k]]
    poses = {tr.part.name: (tr.R, tr.t) for tr in trackers if isinstance(tr, RigidTracker)}
    return Labelling(labels, column, why, poses)
