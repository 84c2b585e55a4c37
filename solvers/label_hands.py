"""Labelling the markers of a marker rig, a hand's or a body's, among anonymous points (articap.solvers.labelling
runs it after the rigid parts). What differs between a hand and a body (gates, how far a marker's neighbours
reach, the solver's settings) is the entity's RigSettings; the machinery is one.

Prediction per marker, best first: constant velocity from its two previous frames (gate `hand_gate`); its
previous position (1.5 x); its position when last seen carried by the rigid motion of its neighbours on the
hand (the markers nearest it on the rest hand, seen both then and now: `carry_gate`); the subject's stage-I
rig fitted to the hand's labelled markers of the frame (a gap the neighbours cannot bridge: a finger that
bent meanwhile). A hand lost (too few markers left) is found again from its pose relative to the object's
base when it was last seen, else by a coarse search: the wrist and back-of-hand markers (those skinned to
the root joint alone, rigid) by their rest geometry (articap.solvers.label_rigid), then the rig posed there,
assigned, fitted and assigned again in narrowing gates (all hypotheses in one batch). Markers near each other on
the rest hand (a thumb tip's two) can be explained by the rig either way round: when a hand is found, and when
the rig brings one back beside its twin, each exchange is fitted too (`_unswap`) and kept when it gathers more;
an exchange as good leaves that pair out. A body's segments that what is seen does not pin (a thorax beside an
arm, a pelvis) are searched for near where the rig's fit puts them (`_find_groups`). The per-frame arithmetic is
in articap.solvers.label_kernels.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .label_assign import (
    AMBIGUOUS,
    BAD_FIT,
    FOREIGN,
    LABELLED,
    NEARER_OTHER,
    NONE_NEAR,
    NOT_FOUND,
    assign_gated,
    pairwise,
)
from .label_kernels import accept_codes, hand_predict
from .label_rigid import best_unique, find_rigid, kabsch, spread

#: a hand with fewer labelled markers than this in the previous frame is searched for again
LOST_BELOW = 4
#: frames between rig refits for markers the neighbours cannot bring back
RIG_EVERY = 6
#: the coarse search's gates, widest first (metres)
COARSE_GATES = (0.03, 0.02, 0.012)
#: a hand's rig-predicted marker's gate, and the residual at which the rig disowns a labelled marker (metres)
RIG_GATE = 0.012
RIG_DISOWN = 0.008
#: a hand's marker that hangs from a pinned joint (RigSettings.free_gate) is looked for this far from the rig's
#: fit (a fingertip's miss under a bent last joint: 8-34 mm, 15 typical, in synth's grasps)
FREE_GATE = 0.02
#: LM iterations of the rig pass's fit, warm from the hand's last fit
RIG_ITERATIONS = 4
#: a point nobody claimed this near a labelled marker of the hand (metres) calls for the rig pass
NEAR_HAND = 0.04
#: frames between updates of the hand's pose relative to the object (what finds a lost hand again)
RELATE_EVERY = 4
#: a point whose run begins this near one of the hand's labelled markers (metres) challenges that label (_challenge)
CHALLENGE_NEAR = 0.025
#: a segment searched for by its geometry (RigSettings.group) is looked for among the free points this near
#: (metres) where the rig's fit puts its markers
GROUP_NEAR = 0.25
#: ... and its markers not labelled, when two of them are, this near their own predictions
PARTIAL_NEAR = 0.06
#: point triples tried per segment search (its candidates are many and its tolerance wide)
GROUP_TRIPLES = 3000
#: a small segment's search (`_fit_group`): how far its inter-marker distances may be from the rest rig's (a
#: fraction of its widest: Daphnee's pelvis, 28 cm wide, is 3.6 cm narrower seated), the matches fitted, the fit's
#: iterations
GROUP_LOOSE = 0.16
GROUP_HYPOTHESES = 16
GROUP_ITERATIONS = 16
#: the gate of a marker whose point a search found (metres): that point, the assignment's checks still made
EXACT = 1e-4
#: core hypotheses judged by the rig when finding a hand
HYPOTHESES = 4
#: markers nearer than this on the rest hand (metres) may be taken for each other (thumb-tip pairs): the rig
#: tests each exchange when it finds a hand
SWAP_NEAR = 0.026


@dataclass(frozen=True)
class RigSettings:
    """What a rig's labelling needs to know of its rig, metres (the defaults are a hand's).

    rig_gate    : a marker predicted by the rig's fit is looked for within this of it
    rig_disown  : a labelled marker this far from the rig's fit to the frame is disowned
    explains    : a fit leaving a marker it was given farther than this predicts nothing
    carry_sigma : how far (rest pose) a marker's neighbours count for carrying it over a gap (None: the
                  LabelConfig's, a hand's)
    near        : a point nobody claimed within this of a labelled marker calls for the rig pass
    swap_near   : markers nearer than this on the rest rig may be taken for each other (exchanges tested)
    fit         : the marker solver's settings (articap.solvers.marker_solve.FitConfig; None: its defaults)
    core        : "root": the core (what finds a lost rig by geometry) is the markers skinned to the root joint
                  alone (a hand's wrist and back); "largest": those of the joint that has the most markers
                  skinned to it alone (a body's head: its pelvis markers blend with the spine and hips)
    coarse_gates: the coarse search's gates, widest first
    constrained : a coarse search's hypothesis predicts only markers whose segment and those hanging from it have
                  two markers among what it gathered (a body's limb none of whose markers is seen stays at the model's
                  mean pose, and one alone the fit bends it to: a guess either way, in gates up to 12 cm)
    free_gate   : a marker the fit places only by the prior (no marker of its segment or below it in the fit) while
                  a marker of the segment above pins its joint is looked for within this instead (a fingertip: the
                  fit leaves the last joint near the mean pose, 1-3 cm off the bent finger's tip); 0: rig_gate
    group       : segments with at least this many markers skinned most to them, fewer than two of them labelled,
                  are searched for by their rest geometry near where the rig's fit puts them (`_find_groups`: a
                  body's thorax, which nothing the arm pins brings back), those of three up to this many, not all
                  labelled, by loose matches the rig's fit judges (a pelvis); 0: none
    group_tol   : metres, how far the searched segment's inter-marker distances may be from the rest rig's
    both_ways   : the rig's markers labelled forward and backward in time as well, the passes merged
                  (articap.solvers.labelling.merge_passes: twice the time; a body's markers lost in one direction,
                  a pelvis only found once seen whole, are held by the other)
    """

    rig_gate: float = RIG_GATE
    rig_disown: float = RIG_DISOWN
    explains: float = 0.01
    carry_sigma: float | None = None
    near: float = NEAR_HAND
    swap_near: float = SWAP_NEAR
    fit: object = None
    core: str = "root"
    coarse_gates: tuple = COARSE_GATES
    constrained: bool = False
    free_gate: float = FREE_GATE
    group: int = 0
    group_tol: float = 0.01
    both_ways: bool = False


#: a body's: skin markers over a whole person (tens of centimetres apart, a stage-I fit leaving some of them
#: 5-15 mm off on a real capture: the upper arm's over the biceps and triceps)
BODY_SETTINGS = RigSettings(rig_gate=0.02, rig_disown=0.025, explains=0.03, carry_sigma=0.08, near=0.08,
                            core="largest", coarse_gates=(0.12, 0.06, 0.03, 0.02, 0.012), constrained=True,
                            free_gate=0.0, group=6, both_ways=True)


@dataclass(frozen=True, eq=False)
class HandEntity:
    """A marker rig to label (a hand, a body): name ("hand:right", "body"), labels (M,), rest (M, 3) metres: the
    markers on the subject's rig at its mean pose, root at the origin; core (M,) bool: markers skinned to the
    root joint alone (a hand's wrist and back, a body's pelvis), rigid with it; rig : the
    articap.solvers.marker_rig.MarkerRig (stage I), or None; settings : RigSettings."""

    name: str
    labels: tuple
    rest: np.ndarray
    core: np.ndarray
    rig: object = None
    settings: RigSettings = RigSettings()


def rig_entity(rig, name: str, settings: RigSettings = RigSettings()) -> HandEntity:
    """The entity labelling a MarkerRig's markers (its shape and offsets: the subject's stage I when fitted):
    a hand's (the default settings) or a body's (BODY_SETTINGS, the rig of articap.solvers.body_fit.BodyRig)."""
    from articap.geometry.rotations import axis_angle_to_matrix

    from .kinematics import positions

    kin = rig.kinematics()
    R = axis_angle_to_matrix(kin.pose_mean)[None]
    rest = positions(kin, R, np.zeros((1, 3)))[0]
    alone = kin.W > 0.99
    core = alone[:, 0] if settings.core == "root" else alone[:, int(np.argmax(alone.sum(0)))]
    return HandEntity(name, tuple(rig.labels), rest, core, rig, settings)


def hand_entity(rig, name: str, *, fitted: bool = True) -> HandEntity:
    """A hand's entity (rig_entity with a hand's settings). fitted False: the rig is the layout's mean shape (no
    stage I yet), whose predictions are off everywhere: no free_gate (it would take the next finger's points)."""
    return rig_entity(rig, name, RigSettings() if fitted else RigSettings(free_gate=0.0))


class HandTracker:
    """One hand over the frames (see the module docstring)."""

    def __init__(self, hand: HandEntity, index, cfg, T: int, base=None):
        self.hand, self.index, self.cfg = hand, np.asarray(index, int), cfg
        self.rest = np.asarray(hand.rest, float)
        self.M = len(self.rest)
        self.core = np.asarray(hand.core, bool)
        self.last = np.full(self.M, -1)        # frame each marker was last labelled
        d = np.sqrt(((self.rest[:, None] - self.rest[None]) ** 2).sum(-1))
        from .marker_solve import FitConfig

        self.set = hand.settings
        self.fit_cfg = self.set.fit if self.set.fit is not None else FitConfig()
        self.W = np.exp(-(d / (self.set.carry_sigma or cfg.carry_sigma)) ** 2)
        np.fill_diagonal(self.W, 0.0)
        self.base = base                        # the object's base tracker (object-relative re-finding)
        self.rel = None                         # hand core pose in the base's frame, when last both seen
        self.rig_fit = None                     # (R, t) of the last rig fit, for warm starts
        self.rig_at = -RIG_EVERY
        self.lost_at = 0
        self.searches = 0
        self.rig_fits = 0
        self.disowned = 0
        self.challenged = 0
        self.res_prev = np.zeros((self.M, 3))   # each marker's residual from the rig at its last rig pass (`_off`)
        self.res_at = np.full(self.M, -10 ** 9)  # and that pass's frame
        self.need_search = True
        self.points = None   # (T, P, 3) the points labelled (set by label_points)
        a, b = np.nonzero((d < self.set.swap_near) & ~np.eye(self.M, dtype=bool))
        self.pairs = np.stack([a, b], 1)        # (n, 2) both orders: a's point tried as b's

    # -- prediction ---------------------------------------------------------------------------------
    def predict(self, f, lab_pos):
        cfg = self.cfg
        return hand_predict(lab_pos, f, self.index, self.last, self.W, cfg.hand_gate, cfg.carry_gate, LOST_BELOW)

    # -- assignment ---------------------------------------------------------------------------------
    def step(self, f, frame, pred, gate, cont, prior, column, why):
        """Tracking: the predicted markers assigned (else the input's own labels where they are free)."""
        got = self._assign(frame, pred, gate, cont, column, why)
        if got < LOST_BELOW and (prior >= 0).any():
            got += self._take_prior(f, frame, prior, column, why)
        self.need_search = got < LOST_BELOW

    def search(self, f, frame, cont, column, why):
        """A hand (nearly) lost: found again among the points nobody claimed (`_refind`), at a slowing pace."""
        since = f - self.lost_at
        if since < 8 or since % self.cfg.refind_every == 0:
            self._refind(f, frame, cont, column, why)
        if not (column[self.index] >= 0).any():
            if self.last.max() >= f - 1:
                self.lost_at = f
            why[self.index] = NOT_FOUND

    def late(self, f, frame, cont, column, why):
        """A labelled marker challenged by a point whose run begins beside it (_challenge); the rig pass, every
        RIG_EVERY frames while a marker of the hand is unlabelled and a point nobody claimed lies near the hand."""
        if self.hand.rig is None:
            return
        self._challenge(f, frame, column, why)
        if f - self.rig_at < RIG_EVERY:
            return
        mine = column[self.index]
        if (mine >= 0).sum() < 6 or (mine >= 0).all():
            return
        free = frame.free.nonzero()[0]
        if not len(free):
            return
        near = pairwise(frame.pts[free], frame.pts[mine[mine >= 0]]).min(1) < self.set.near
        if near.any():
            self._rig_pass(f, frame, cont, column, why, self.set.rig_gate)

    def _challenge(self, f, frame, column, why):
        """A point whose run begins this frame within CHALLENGE_NEAR of a labelled marker may be that marker coming
        back while another point holds its label (a body's finger marker taken for a hidden index base marker,
        16 mm from it, kept since by the tracking): the rig fitted to the hand's other labelled markers predicts
        the marker, and the new point takes the label when it lies within rig_gate of that prediction and the held
        point more than twice as far and beyond rig_disown. Markers the others do not pin (none seen on their
        segment or below it: a fingertip, which the fit leaves at the prior) are not challenged."""
        if frame.begun is None:
            return
        new = (frame.begun & frame.free).nonzero()[0]
        if not len(new):
            return
        mine = column[self.index]
        seen = mine >= 0
        if seen.sum() < 6:
            return
        rows = seen.nonzero()[0]
        near = pairwise(frame.pts[new], frame.pts[mine[rows]]).min(0) < CHALLENGE_NEAR
        if not near.any():
            return
        below = self._segments()[0]
        for m in rows[near][:2]:                                # at most two fits a frame
            others = seen.copy()
            others[m] = False
            if not (below[m] & others).any() and not self.core[m]:
                continue
            obs = np.full((self.M, 3), np.nan)
            obs[seen] = frame.pts[mine[seen]]
            obs[m] = np.nan
            pred = self._rig_predict(obs, check=False)
            if pred is None:
                continue
            k = self.index[m]
            d_new = np.linalg.norm(frame.pts[new] - pred[m], axis=1)
            c = int(np.argmin(d_new))
            d_held = np.linalg.norm(frame.pts[column[k]] - pred[m])
            ok = d_new[c] < self.set.rig_gate and d_held > max(self.set.rig_disown, 2 * d_new[c])
            if ok and (d_new < 2 * d_new[c]).sum() == 1 and not frame.foreign([k], [new[c]])[0]:
                frame.free[column[k]] = True
                column[k] = new[c]
                frame.free[new[c]] = False
                frame.pred[k] = frame.pts[new[c]]
                why[k] = LABELLED
                self.challenged += 1
                mine = column[self.index]

    def finish(self, f, column):
        done = column[self.index] >= 0
        self.last[done] = f
        self._relate(f, column)

    def _accept(self, frame, rows, cols, d, s_row, s_col, column, why):
        """The clear assignments of (rows, cols) claimed (label_kernels.accept_codes), the others' reasons kept."""
        if not len(rows):
            return 0
        ks = self.index[rows]
        code = accept_codes(frame.pts, cols, ks, d, s_row, s_col, self.cfg.margin, frame.pred, frame.others,
                            AMBIGUOUS, NEARER_OTHER)
        code[(code == 0) & frame.foreign(ks, cols)] = FOREIGN
        ok = code == 0
        if not ok.all():
            why[ks[~ok]] = code[~ok]
            ks, cols = ks[ok], cols[ok]
        column[ks] = cols
        why[ks] = LABELLED
        frame.free[cols] = False
        frame.pred[ks] = frame.pts[cols]
        return len(ks)

    def _assign(self, frame, pred, gate, cont, column, why):
        rows, cols, d, s_row, s_col = assign_gated(pred, gate, frame.pts, frame.free.nonzero()[0], cont, self.cfg)
        return self._accept(frame, rows, cols, d, s_row, s_col, column, why)

    def _take_prior(self, f, frame, prior, column, why):
        """The input's own labels where they are free: a hand found again from them (checked by the rig)."""
        rows = ((prior >= 0) & (column[self.index] < 0)).nonzero()[0]
        rows = rows[frame.free[prior[rows]]]
        if len(rows) < 3:
            return 0
        pred = np.full((self.M, 3), np.nan)
        pred[rows] = frame.pts[prior[rows]]
        return self._assign(frame, pred, np.full(self.M, 1e-4), prior, column, why)

    def _refind(self, f, frame, cont, column, why):
        """Find the hand again: relative to the object's base, or its core by geometry (the wrist and back of
        the hand of either hand look alike: each hypothesis is judged by how many markers the rig posed there
        gathers), then the rig fitted. Two hypotheses gathering as many markers: left alone."""
        cfg = self.cfg
        self.searches += 1
        poses = []
        if self.rel is not None and self.base is not None and np.isfinite(self.base.t[f, 0]):
            Rr, tr = self.rel
            Rb, tb = self.base.R[f], self.base.t[f]
            poses.append((Rb @ Rr, Rb @ tr + tb))
        core = self.core.nonzero()[0]
        cand = frame.free.nonzero()[0]
        if len(core) >= 3 and len(cand) >= 3:
            hits = find_rigid(self.rest[core], frame.pts[cand], tol=cfg.signature_tol, fit_gate=cfg.signature_tol,
                              min_found=min(cfg.min_found, len(core)))
            poses += [(h.R, h.t) for h in hits[:HYPOTHESES]]
        scored = self._coarse(frame, poses, cont)
        if not scored:
            return 0
        scored.sort(key=lambda s: (-s[0], s[1]))
        if len(scored) > 1 and scored[1][0] >= scored[0][0] - 1 and \
                not np.allclose(scored[1][2], scored[0][2], atol=cfg.hand_gate):
            return 0
        _, _, pred, self.rig_fit = self._settle(frame, cont, scored[0])
        self._drop_guesses(pred, np.isfinite(scored[0][4][:, 0]))
        return self._assign(frame, pred, np.full(self.M, cfg.hand_gate), cont, column, why)

    def _coarse(self, frame, poses, cont):
        """The rig at its mean pose where each of `poses` puts the root, assigned in narrowing gates and fitted to
        what it gathered (all hypotheses in one batch per gate) -> per hypothesis that holds [markers gathered,
        rms metres, (M, 3) the fitted rig's markers, its fit (R, t), (M, 3) the points gathered]."""
        from .kinematics import positions
        from .marker_solve import FrameProblem, solve_frames
        from .tracking import init_frames

        if not poses or self.hand.rig is None:
            return []
        kin = self._kinematics()
        cfg = self.fit_cfg
        preds = np.stack([self.rest @ R.T + t for R, t in poses])
        alive = np.arange(len(poses))
        R = t = None
        for level, g in enumerate(self.set.coarse_gates):
            obs, got = self._gather_all(frame, preds, g, cont)
            keep = got >= 6
            alive, obs = alive[keep], obs[keep]
            if not len(alive):
                return []
            self.rig_fits += 1
            if level == 0:
                R, t = init_frames(None, obs, cfg, kin=kin)
            else:
                R, t, _ = solve_frames(FrameProblem(kin, obs, cfg), R[keep], t[keep], 6)
            fine = np.isfinite(t).all(1)
            alive, R, t = alive[fine], R[fine], t[fine]
            if not len(alive):
                return []
            preds = positions(kin, R, t)
        obs, got = self._gather_all(frame, preds, self.cfg.hand_gate, cont)
        rows = np.isfinite(obs[..., 0])
        rms = np.sqrt(np.nansum(((preds - obs) ** 2).sum(-1), 1) / np.maximum(rows.sum(1), 1))
        out = [[int(got[h]), float(rms[h]), preds[h], (R[h:h + 1], t[h:h + 1]), obs[h]] for h in range(len(alive))]
        return out

    def _segments(self):
        """(below (M, M) bool: marker j on marker i's segment or below it, i itself included; above (M, M) bool:
        marker j on the segment i's hangs from; near (M, M) bool: marker j on i's segment or on one hanging from it),
        by each marker's most weighted joint, worked out once."""
        if not hasattr(self, "_seg"):
            kin = self._kinematics()
            dom = np.argmax(kin.W, 1)
            self._seg = (kin.subtree[dom][:, dom] > 0, kin.parents[dom][:, None] == dom[None, :],
                         (dom[None, :] == dom[:, None]) | (kin.parents[dom][None, :] == dom[:, None]))
        return self._seg

    def _drop_guesses(self, pred, seen):
        """With `constrained` settings: NaN (in place) the predictions (M, 3) of markers the seen ones (M,) bool do not
        pin: fewer than two seen on their segment or the segments hanging from it. (One alone: the fit bends the limb
        to it. Markers further below pin a segment's joint, not its turn.) A coarse search's hypotheses only: what
        they gathered in its wide gates may be a neighbour's point."""
        if not self.set.constrained:
            return
        pred[~(self._segments()[2][:, seen].sum(1) >= 2)] = np.nan

    def _find_groups(self, frame, pred, mine):
        """Segments of three markers or more not all labelled (mine (M,): each marker's point, -1 none) searched for
        among the free points within GROUP_NEAR of where the rig's fit pred (M, 3) puts their markers -> (markers
        (n,), their points (n, 3)). The fit alone cannot place them: what it sees (an arm) pins their joint, not
        their turn. A segment of `group` markers or more (a thorax), fewer than two of them labelled, by its rest
        geometry (find_rigid; a match another one is as good as is left alone); a smaller one (a pelvis, whose
        spacing the seated hips' blend changes by up to 4 cm) by the rig (`_fit_group`)."""
        rows, at = [], []
        if not self.set.group:
            return np.zeros(0, int), np.zeros((0, 3))
        seen = mine >= 0
        free = frame.free.nonzero()[0]
        for g in self._groups():
            big = len(g) >= self.set.group
            if seen[g].all() or (big and seen[g].sum() >= 2):
                continue
            # a segment partly labelled looks for the rest near their own predictions only
            near, reach = (pred[g], GROUP_NEAR) if seen[g].sum() < 2 else (pred[g[~seen[g]]], PARTIAL_NEAR)
            cand = free[pairwise(frame.pts[free], near).min(1) < reach]
            if not len(cand) or len(cand) + seen[g].sum() < 3:
                continue
            if big:
                tol = self.set.group_tol
                hit = best_unique(find_rigid(self.rest[g], frame.pts[cand], tol=tol, fit_gate=tol,
                                             min_found=max(3, -(-2 * len(g) // 3)), limit=GROUP_TRIPLES),
                                  margin=self.cfg.tie_rms)
                got = None if hit is None else np.where(hit.points >= 0, cand[np.maximum(hit.points, 0)], -1)
            else:
                got = self._fit_group(frame, g, cand, mine)
            if got is not None:
                on = (got >= 0) & ~seen[g]
                rows.append(g[on])
                at.append(frame.pts[got[on]])
        if not rows:
            return np.zeros(0, int), np.zeros((0, 3))
        return np.concatenate(rows), np.concatenate(at)

    def _fit_group(self, frame, g, cand, mine):
        """A small segment g (markers) among the points cand and those its labelled markers hold (mine (M,)): the
        loose matches of its rest geometry (GROUP_LOOSE) that keep those labels and add a marker, each added to the
        labels and the rig fitted to them (one batch, from the last fit, plain squares first: the robust loss would
        give up points the last fit leaves 10 cm off); the one whose fit leaves g's markers within group_tol of
        their points (and the others within rig_disown), the only one with as many markers -> (len(g),) the point
        of each marker (-1 none), or None."""
        from .kinematics import positions
        from .marker_solve import FrameProblem, solve_frames

        held = mine[g]
        pool = np.concatenate([cand, held[held >= 0]])
        rest = self.rest[g]
        tol = max(GROUP_LOOSE * np.sqrt(((rest[:, None] - rest[None]) ** 2).sum(-1)).max(), self.set.group_tol)
        hits = find_rigid(rest, frame.pts[pool], tol=tol, fit_gate=tol, min_found=3, limit=GROUP_TRIPLES)
        pts = np.array([np.where(h.points >= 0, pool[np.maximum(h.points, 0)], -1) for h in hits]).reshape(-1, len(g))
        # the labels kept, a marker added; found from scratch, every marker shown (three leave a pelvis free to
        # slide a hip's width along the bent spine's fit)
        whole = (pts >= 0).all(1) if (held < 0).all() else True
        keeps = ((pts == held) | (held < 0)).all(1) & ((pts >= 0) & (held < 0)).any(1) & whole
        pts = pts[keeps][:GROUP_HYPOTHESES]
        if not len(pts):
            return None
        obs = np.where((mine >= 0)[:, None], frame.pts[np.maximum(mine, 0)], np.nan)
        hyp = np.repeat(obs[None], len(pts), 0)
        hyp[:, g] = np.where((pts >= 0)[..., None], frame.pts[pts], np.nan)
        kin = self._kinematics()
        R, t = (np.repeat(a, len(pts), 0) for a in self.rig_fit)
        for robust in (False, True):
            R, t, _ = solve_frames(FrameProblem(kin, hyp, self.fit_cfg, robust=robust), R, t, GROUP_ITERATIONS)
        self.rig_fits += 1
        res = np.linalg.norm(positions(kin, R, t) - hyp, axis=-1)             # (H, M), NaN unseen
        others = np.delete(res, g, axis=1)
        ok = (np.nanmax(res[:, g], 1) < self.set.group_tol) & (np.nanmax(others, 1) < self.set.rig_disown)
        if not ok.any():
            return None
        n = (pts >= 0).sum(1)
        best = int(np.argmax(np.where(ok, n, -1)))
        rivals = ok & (n == n[best]) & (pts != pts[best]).any(1)
        return None if rivals.any() else pts[best]

    def _groups(self):
        """The rig's markers by their most weighted joint, the segments with at least three of them."""
        if not hasattr(self, "_grp"):
            dom = np.argmax(self._kinematics().W, 1)
            self._grp = [g for j in np.unique(dom) if len(g := np.flatnonzero(dom == j)) >= 3]
        return self._grp

    def _hanging(self, seen) -> np.ndarray:
        """(M,) bool: markers with none of the seen ones (M,) bool on their segment or below it, and one on the
        segment above (its joint pinned, its turn about that joint the prior's)."""
        below, above, _ = self._segments()
        return ~below[:, seen].any(1) & above[:, seen].any(1)

    def _settle(self, frame, cont, hyp):
        """The chosen hypothesis of `_coarse` with its near markers' exchanges tested (`_unswap`)."""
        self.rig_fit = hyp[3]
        got, rms, pred, _ = self._unswap(frame, cont, hyp[4])
        return got, rms, pred, self.rig_fit

    def _gather_all(self, frame, preds, gate, cont):
        """Each prediction (H, M, 3) assigned within `gate` among the frame's free points, nothing claimed ->
        ((H, M, 3) the points gathered, NaN none; (H,) how many)."""
        obs = np.full(preds.shape, np.nan)
        got = np.zeros(len(preds), int)
        K = len(frame.pred)
        sub = _Scratch(frame)
        for h, pred in enumerate(preds):
            sub.reset()
            col = np.full(K, -1)
            got[h] = self._assign(sub, pred, np.full(self.M, gate), cont, col, np.zeros(K, np.int8))
            rows = (col[self.index] >= 0).nonzero()[0]
            obs[h, rows] = frame.pts[col[self.index[rows]]]
        return obs, got

    def _gathered(self, frame, pred, cont):
        """(markers the prediction (M, 3) gathers within the hand gate, their rms metres, their points (M, 3))."""
        sub = _Scratch(frame)
        K = len(frame.pred)
        col = np.full(K, -1)
        got = self._assign(sub, pred, np.full(self.M, self.cfg.hand_gate), cont, col, np.zeros(K, np.int8))
        rows = (col[self.index] >= 0).nonzero()[0]
        obs = np.full((self.M, 3), np.nan)
        obs[rows] = frame.pts[col[self.index[rows]]]
        rms = float(np.sqrt(np.mean(np.sum((pred[rows] - obs[rows]) ** 2, -1)))) if len(rows) else 1.0
        return got, rms, obs

    def _unswap(self, frame, cont, obs, ties=True):
        """The rig fitted to what it gathered can explain a marker on its neighbour's point (a thumb tip's two
        markers) as well as the truth: the labels as they are (obs (M, 3), NaN unseen) and each exchange of near
        markers (self.pairs) are fitted in one batch from the last fit, each judged by the markers its fit gathers
        within the hand gate and their rms. -> (gathered, rms, (M, 3) prediction, changed); a hypothesis as good
        as the best that labels a pair otherwise leaves that pair out (NaN in the prediction) when `ties`."""
        from .kinematics import positions
        from .marker_solve import FrameProblem, solve_frames

        seen = np.isfinite(obs[:, 0])
        a, b = self.pairs.T
        pairs = self.pairs[seen[a] & (~seen[b] | (a < b))]   # an exchange of two seen markers once
        B = len(pairs) + 1
        hyp = np.repeat(obs[None], B, 0)
        n = np.arange(1, B)
        hyp[n, pairs[:, 1]] = obs[pairs[:, 0]]
        hyp[n, pairs[:, 0]] = obs[pairs[:, 1]]
        R, t = self.rig_fit
        R, t, _ = solve_frames(FrameProblem(self._kinematics(), hyp, self.fit_cfg), np.repeat(R[:1], B, 0),
                               np.repeat(t[:1], B, 0), 12)
        self.rig_fits += 1
        preds = positions(self._kinematics(), R, t)
        scores = [self._gathered(frame, p, cont)[:2] for p in preds]
        g0, r0 = scores[0]
        best = 0
        for i in range(1, B):
            g, r = scores[i]
            if g > scores[best][0] or (g == scores[best][0] and r < 0.5 * scores[best][1]):
                best = i
        g, r = scores[best]
        # another exchange as good as the best: that pair could be either way, left out
        out = pairs[[i - 1 for i in range(1, B) if ties and i != best and scores[i][0] >= g and scores[i][1] < 2 * r]]
        self.rig_fit = (R[best:best + 1], t[best:best + 1])
        pred = preds[best]
        if len(out):
            pred = pred.copy()
            pred[out.ravel()] = np.nan
        return g, r, pred, bool(best) or bool(len(out))

    def _kinematics(self):
        if not hasattr(self, "_kin"):   # the solver's compiled path (rig_kernels): the hand rigs have no correctives
            self._kin = replace(self.hand.rig, compiled=True).kinematics()
        return self._kin

    def _rig_predict(self, obs, cold=False, check=True):
        """All markers from the rig fitted to obs (M, 3) (NaN unseen); None when the fit fails."""
        from .kinematics import positions
        from .marker_solve import FrameProblem, solve_frames
        from .tracking import init_frames

        self.rig_fits += 1
        kin = self._kinematics()
        cfg = self.fit_cfg
        if cold or self.rig_fit is None:
            R, t = init_frames(None, obs[None], cfg, kin=kin)
        else:
            R, t = self.rig_fit
            R, t, _ = solve_frames(FrameProblem(kin, obs[None], cfg), R, t, RIG_ITERATIONS)
        if not np.isfinite(t).all():
            return None
        self.rig_fit = (R, t)
        x = positions(kin, R, t)[0]
        res = np.linalg.norm(x - obs, axis=1)
        if check and np.nanmax(res) > self.set.explains:   # the fit does not explain what was gathered: no prediction from it
            return None
        return x

    def _rig_explain(self, f, obs, rows):
        """The rig fitted to obs (M, 3) from its last fit, and again from scratch when that leaves more than two of
        the seen markers `rows` off (`_off`: a warm start far off, a segment found meanwhile) -> (the fit's markers
        (M, 3) or None, the rows it leaves off)."""
        for cold in (False, True):
            pred = self._rig_predict(obs, cold=cold, check=False)
            if pred is None:
                continue
            off = self._off(f, pred, obs, rows)
            if len(off) <= 2:
                break
        return pred, (off if pred is not None else rows)

    def _off(self, f, pred, obs, rows):
        """The rows (seen markers) the fit pred (M, 3) leaves beyond rig_disown of obs (M, 3), but for those whose
        residual moved less than half that since their last rig pass (at most 2 RIG_EVERY frames ago): a skin
        marker the stage-I rig models 1-3 cm off in a fast turn (Daphnee's over the biceps), its residual changing
        by 1-27 mm a pass, where a label carried onto a neighbour (49 mm or more away on her arm) jumps."""
        res = pred[rows] - obs[rows]
        far = np.linalg.norm(res, axis=1) > self.set.rig_disown
        recent = f - self.res_at[rows] <= 2 * RIG_EVERY
        steady = np.linalg.norm(res - self.res_prev[rows], axis=1) < 0.5 * self.set.rig_disown
        return rows[far & ~(recent & steady)]

    def _keep_residuals(self, f, pred, obs, rows):
        """The labelled rows' residuals of this pass, for `_off` at the next."""
        self.res_prev[rows] = pred[rows] - obs[rows]
        self.res_at[rows] = f

    def _rig_pass(self, f, frame, cont, column, why, gate):
        """The rig fitted to this frame's labels: a labelled marker it leaves far off is disowned (a wrong
        label the tracking carried), and markers the neighbours could not bring back are predicted by it, all of
        them, so that neighbours compete for their points (a marker the fit places by the prior alone may find none
        in its gate; leaving its prediction out let its neighbour take its point: Daphnee's SCAPl on SCAP_AA's).
        A fit that does not explain the labelled markers predicts nothing (`_rig_explain`); segments nothing seen
        pins are searched for by their geometry (`_find_groups`)."""
        self.rig_at = f
        obs = np.full((self.M, 3), np.nan)
        rows = (column[self.index] >= 0).nonzero()[0]
        obs[rows] = frame.pts[column[self.index[rows]]]
        pred, off = self._rig_explain(f, obs, rows)
        if pred is None or len(off) > 2:
            return 0
        if len(off):
            k = self.index[off]
            frame.free[column[k]] = True
            column[k] = -1
            why[k] = BAD_FIT
            self.last[off] = -1
            self.disowned += len(off)
            rows = np.setdiff1d(rows, off)
        self._keep_residuals(f, pred, obs, rows)
        seen = column[self.index] >= 0
        found = self._find_groups(frame, pred, column[self.index])
        pred[rows] = np.nan
        gates = np.full(self.M, gate)
        if self.set.free_gate:
            gates[self._hanging(seen)] = self.set.free_gate
        pred[found[0]] = found[1]
        gates[found[0]] = EXACT
        before = seen
        got = self._assign(frame, pred, gates, cont, column, why)
        new = ((column[self.index] >= 0) & ~before).nonzero()[0]
        if np.isin(new, self.pairs[:, 0]).any():   # a marker brought back beside its near twin: exchanges tested
            self._check_swaps(frame, cont, column, why)
        return got

    def _check_swaps(self, frame, cont, column, why):
        """The hand's labels of this frame tested against their near markers' exchanges (`_unswap`): an exchange
        whose fit gathers more relabels the hand from that fit (an as good one keeps the labels tracked so far)."""
        k = self.index[column[self.index] >= 0]
        if len(k) < 6 or not len(self.pairs):
            return
        cols = column[k]
        obs = np.full((self.M, 3), np.nan)
        obs[k - self.index[0]] = frame.pts[cols]
        frame.free[cols] = True
        _, _, pred, changed = self._unswap(frame, cont, obs, ties=False)
        if not changed:
            frame.free[cols] = False
            return
        column[k] = -1
        why[k] = AMBIGUOUS
        self._assign(frame, pred, np.full(self.M, self.cfg.hand_gate), cont, column, why)

    def _relate(self, f, column):
        """The hand core's pose in the object's base frame, kept for finding the hand again."""
        if self.base is None or not np.isfinite(self.base.t[f, 0]) or (f % RELATE_EVERY and self.rel is not None):
            return
        rows = (self.core & (column[self.index] >= 0)).nonzero()[0]
        if len(rows) < 3 or spread(self.rest[rows]) < 2e-3:
            return
        R, t = kabsch(self.rest[rows], self.points[f, column[self.index[rows]]])
        Rb, tb = self.base.R[f], self.base.t[f]
        self.rel = (Rb.T @ R, Rb.T @ (t - tb))


class _Scratch:
    """A frame's view whose claims are undone (the coarse search's trial assignments)."""

    def __init__(self, frame):
        self.frame = frame
        self.pts = frame.pts
        self.reset()

    #: trial assignments do not compare with the other markers' predictions
    others = False

    def foreign(self, ks, cols):
        return self.frame.foreign(ks, cols)

    def reset(self):
        self.free = self.frame.free.copy()
        self.pred = self.frame.pred.copy()


__all__ = ["BODY_SETTINGS", "HandEntity", "HandTracker", "RigSettings", "hand_entity", "rig_entity", "LABELLED",
           "NONE_NEAR"]
