"""What the labellers of articap.solvers.labelling share: the settings, the reasons a sample is left out,
one frame's points and predictions, and the gated Hungarian assignment with its runner-up costs."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .label_kernels import gated_cost, pairwise, runner_up  # noqa: F401  (pairwise: the labellers')

#: why a marker's sample is not labelled (Labelling.why)
LABELLED, NONE_NEAR, AMBIGUOUS, NEARER_OTHER, NOT_FOUND, BAD_FIT, FOREIGN, DISAGREE = range(8)
WHY = {NONE_NEAR: "no point near its prediction", AMBIGUOUS: "two points as near (ambiguous)",
       NEARER_OTHER: "as near another marker's prediction", NOT_FOUND: "its part or hand not found",
       BAD_FIT: "off the fitted pose", FOREIGN: "its point's trajectory was another marker",
       DISAGREE: "the passes forward and backward in time disagree"}
BIG = 1e6


@dataclass(frozen=True)
class LabelConfig:
    """Labelling settings, metres.

    gate        : a tracked marker's gate around its constant-velocity prediction
    fit_gate    : a rigid part's marker around its fitted pose
    margin      : a second candidate this much farther than the best (at most) makes the sample ambiguous
    continuity  : the bonus (cost lowered) for staying on the same trajectory or on the input's label
    signature_tol : a point pair's distance against a marker pair's rest distance, when searching a part
    min_found   : markers a part must show to be found from scratch (all of them when it has fewer)
    hand_gate   : a hand marker's gate around its constant-velocity prediction
    carry_gate  : a hand marker's gate around its position carried by its neighbours (after a gap)
    carry_sigma : how far (rest pose) a hand marker's neighbours count for carrying it
    refind_every: frames between searches for a lost part or hand (every frame while it was just lost)
    tie_rms     : two hypotheses of a part whose RMS differ by less than this are as good (ambiguous)
    identity    : trajectory identity (label_identity): a run another marker held is not taken for ours. It trusts
                  the labels made so far, so it is off where they are 2-3 % wrong (hands from the layout's mean
                  shape, before stage I), where it would lock their mistakes in
    """

    gate: float = 0.012
    fit_gate: float = 0.003
    margin: float = 0.0015
    continuity: float = 0.001
    signature_tol: float = 0.004
    min_found: int = 4
    hand_gate: float = 0.008
    carry_gate: float = 0.015
    carry_sigma: float = 0.03
    refind_every: int = 4
    tie_rms: float = 0.0005
    identity: bool = True


class Frame:
    """One frame's points, which of them are still free, and every marker's prediction."""

    def __init__(self, pts, present, begun=None):
        self.pts = pts
        self.free = present.copy()
        self.begun = begun   # (P,) bool: the points whose run (a column's trajectory) begins in this frame, or None
        self.pred = None   # (K, 3) every entity's prediction, NaN none
        self.others = True   # an assignment is checked against the other markers' predictions (label_hands)
        self.identity = None   # articap.solvers.label_identity.TrajectoryIdentity: trajectories another marker held

    def foreign(self, ks, cols):
        """(n,) bool: marker ks[i] may not take point cols[i] (label_identity)."""
        if self.identity is None:
            return np.zeros(len(ks), bool)
        return self.identity.foreign(ks, cols)


def assign_gated(pred, gate, pts, cand, cont, cfg):
    """Hungarian assignment of predictions (M, 3) (NaN rows: none) to points pts[cand], each within its
    gate (M,), with the continuity bonus for cont (M,) (the column a marker is expected on, -1 none).
    -> (rows, cols into pts, distances, second-best distance for the row, nearest other row for the col)"""
    none = np.zeros(0, int), np.zeros(0, int), np.zeros(0), np.zeros(0), np.zeros(0)
    if not len(cand):
        return none
    cont = np.full(len(pred), -1) if cont is None else cont
    rows, cc, cost = gated_cost(pred, gate, pts, cand, cont, cfg.continuity, BIG)
    if not len(rows):
        return none
    r, c = linear_sum_assignment(cost)
    good = cost[r, c] < BIG / 2
    r, c = r[good], c[good]
    # runner-up costs: the same marker on another point, another marker on the same point
    second_row, second_col = runner_up(cost, r, c)
    return rows[r], cc[c], cost[r, c], second_row, second_col


