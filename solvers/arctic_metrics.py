"""ARCTIC's evaluation metrics (Table 2 of the paper, as its released code computes them), on arrays.

Pure functions, no files. Metres, radians and seconds in; each returned number is in the unit its name
says (``_mm``, ``_deg``, ``_pct``, ``_ms2`` = m/s^2). Frames first. Definitions follow
../shared/specs/arctic-metrics.md (zc-alexfan/arctic: src/utils/eval_modules.py, mdev.py,
loss_modules.py::contact_deviation, common/metrics.py, scripts_method/evaluate_metrics.py).

Every metric is first a PER-FRAME array (MDev: per contact window), NaN where the frame cannot be
scored; `reduce_mean` then averages the concatenation over sequences, skipping NaN, so the result is
weighted by frame (window), not by sequence, as ARCTIC's `np.nanmean` over `cat_dl` is.

Validity. ARCTIC scores a prediction on every frame its ground truth calls valid (`is_valid`, times
`left_valid` / `right_valid` for a hand term); its methods predict every frame. articap's solvers mark
frames they could not solve, so a frame is scored when BOTH prediction and truth are valid for every
track the term uses (a hand term: that hand; an object term: the object; a cross term: both). Frames a
prediction left invalid are therefore not scored; `sequence_metrics` counts them so a report can show
them. A hand that is absent (on either side) makes its terms NaN; the other hand still counts in the
per-frame mean over hands (ARCTIC's `nanmean(dim=1)` over the stacked hands does the same).

Where articap deliberately differs from ARCTIC's code:
- ACC uses the capture's own rate (h = 1 / rate), not 30 fps. The MDev window (15) and the end skip (10)
  stay in FRAMES, as ARCTIC's code counts them; at 120 Hz 15 frames are 0.125 s, not 0.5 s, and MDev,
  being metres per frame, shrinks with a higher rate: compare MDev only between captures of one rate.
- A sequence with no MDev window gives no MDev samples (its MDev is NaN and `mdev_windows` is 0), where
  ARCTIC's `torch.stack([])` raises.
- MDev's sliding test takes the object's vertices at the first frame where the truth object is valid
  (ARCTIC: frame 0, which its data always has valid). A tie for the most frequent nearest object vertex
  is broken by the smaller index (ARCTIC: whatever `torch.mode` returns).
- Field errors and field ACC of a hand direction need that hand valid too (ARCTIC scores them on
  `is_valid` alone, expecting a field network to predict far distances for an unseen hand); articap's
  fields come from fitted meshes and are NaN where a hand is not solved.
- AAE of an object without a moving part is NaN (no articulation to score), not |0 - 0|.
- A sequence of at most 2 x 10 frames has nothing left after the end skip: all its metrics are NaN.
- A contact run that starts at the first frame counts like any other (ARCTIC's own check of its windows
  reads frame -1, i.e. the last frame, and fails when that one is in contact too).

The end skip crops the sequence BEFORE anything is computed, as ARCTIC's dataset drops those frames
before its metrics see them: ACC is NaN at the first and last kept frame, and MDev's windows, and the
reference frame of its sliding test, are found within the kept frames.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from articap.capture.layout import SIDES

from .evaluation import mpjpe

CONTACT_M = 0.003        # contact threshold of CDev and MDev (strict "<" for MDev, "<=" for CDev, as ARCTIC)
WINDOW_FRAMES = 15       # MDev: least run length, and the side of the masked block of the sliding test
SKIP_FRAMES = 10         # ARCTIC evaluates range(10, N - 10) of each sequence
SR_ALPHA = 0.05          # success: vertex error < 5 % of the object's diameter
FIELD_CLAMP_M = 0.10     # interaction fields saturate at 10 cm (ground truth clamped, prediction not)

METRICS = ("mpjpe_mm", "mrrpe_rl_mm", "mrrpe_ro_mm", "aae_deg", "success_rate_pct", "cdev_mm", "mdev_mm",
           "acc_h_ms2", "acc_o_ms2", "field_ho_mm", "field_oh_mm", "field_acc_ho_ms2", "field_acc_oh_ms2")


# ---------------------------------------------------------------------------------------------- helpers

def nanmean(a, axis=None) -> np.ndarray | float:
    """Mean skipping NaN, NaN (no warning) where nothing is finite. Returns a float when axis is None."""
    a = np.asarray(a, dtype=np.float64)
    ok = np.isfinite(a)
    n = ok.sum(axis=axis)
    s = np.where(ok, a, 0.0).sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(n > 0, s / np.maximum(n, 1), np.nan)
    return float(m) if axis is None else m


def hands_mean(*per_hand) -> np.ndarray:
    """Per-frame NaN-mean over the hands' (T,) arrays; None (an absent hand) is left out.
    Returns (T,) float, NaN where no hand has a value; (0,) when every hand is None."""
    arrays = [np.asarray(a, dtype=np.float64) for a in per_hand if a is not None]
    if not arrays:
        return np.zeros(0)
    return nanmean(np.stack(arrays, axis=1), axis=1)


def skip_ends(n_frames: int, skip: int = SKIP_FRAMES) -> slice:
    """The frames ARCTIC evaluates: range(skip, n_frames - skip); empty when n_frames <= 2 * skip."""
    if skip < 0:
        raise ValueError(f"skip must be >= 0, got {skip}")
    return slice(skip, n_frames - skip) if n_frames > 2 * skip else slice(0, 0)


def reduce_mean(samples) -> tuple[float, int]:
    """ARCTIC's reduction: the NaN-skipping mean of all samples concatenated (frames, or MDev windows, of
    any number of sequences), so weighted by frame, not by sequence.
    samples : iterable of (n_k,) float arrays.  Returns (mean, number of finite samples); (NaN, 0) when none."""
    arrays = [np.asarray(s, dtype=np.float64).ravel() for s in samples]
    a = np.concatenate(arrays) if arrays else np.zeros(0)
    n = int(np.isfinite(a).sum())
    return nanmean(a), n


def _valid(valid, T: int) -> np.ndarray:
    v = np.ones(T, bool) if valid is None else np.asarray(valid, bool)
    if v.shape != (T,):
        raise ValueError(f"Expected valid to have shape ({T},), got {v.shape}")
    return v


def _points(x, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise ValueError(f"Expected {name} to have shape (T, N, 3), got {x.shape}")
    return x


def object_root(vertices, base_mask) -> np.ndarray:
    """ARCTIC's object root: the mean of the posed BASE vertices (not a bounding-box centre).
    vertices : (T, V, 3) float, metres ; base_mask : (V,) bool.  Returns (T, 3)."""
    return _points(vertices, "vertices")[:, np.asarray(base_mask, bool)].mean(axis=1)


def object_diameter(vertices) -> float:
    """The largest distance between two vertices of the object at articulation 0 (ARCTIC precomputes it;
    this is its definition). vertices : (V, 3) float, metres, both parts in their canonical (arti = 0)
    frame. Exact: the farthest pair lies on the convex hull, so only hull vertices are compared."""
    from scipy.spatial import ConvexHull, QhullError

    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(v) < 2:
        return 0.0
    try:
        v = v[ConvexHull(v).vertices]
    except QhullError:      # flat or degenerate: every vertex is a candidate
        pass
    best = 0.0
    for k in range(0, len(v), 1024):   # blocks keep the pair matrix small
        d = np.linalg.norm(v[k:k + 1024, None] - v[None], axis=-1)
        best = max(best, float(d.max()))
    return best


# ------------------------------------------------------------------------------------- pose metrics

def mpjpe_ra_mm(pred_joints, gt_joints, valid=None) -> np.ndarray:
    """Root-aligned MPJPE of ONE hand per frame: each hand translated to its own joint 0 (prediction from
    prediction, truth from truth), no Procrustes, mean over the joints (ARCTIC: 21 = 16 + 5 fingertips)
    of ||pred - gt||. pred_joints, gt_joints : (T, K, 3) float, metres ; valid : (T,) bool or None.
    Returns (T,) mm, NaN where not valid. (The per-frame average over hands is `hands_mean`.)"""
    pred_joints, gt_joints = _points(pred_joints, "pred_joints"), _points(gt_joints, "gt_joints")
    _, e = mpjpe(pred_joints, gt_joints)
    out = 1000.0 * e.mean(axis=1)
    out[~_valid(valid, len(out))] = np.nan
    return out


def mrrpe_mm(pred_from, pred_to, gt_from, gt_to, valid=None) -> np.ndarray:
    """Mean relative-root position error per frame: ||(to - from)_pred - (to - from)_gt||.
    r->l: from = right wrist (joint 0), to = left wrist; r->o: to = the object root (`object_root`).
    All (T, 3) float, metres ; valid : (T,) bool (both tracks valid) or None. Returns (T,) mm, NaN where
    not valid."""
    rel_p = np.asarray(pred_to, float) - np.asarray(pred_from, float)
    rel_g = np.asarray(gt_to, float) - np.asarray(gt_from, float)
    out = 1000.0 * np.linalg.norm(rel_p - rel_g, axis=-1)
    out[~_valid(valid, len(out))] = np.nan
    return out


def aae_deg(pred_arti, gt_arti, valid=None) -> np.ndarray:
    """Articulation angle error per frame: |deg(pred) - deg(gt)|, no wrapping (a prediction off by 360 deg
    is 360 deg wrong), as ARCTIC. pred_arti, gt_arti : (T,) radians. Returns (T,) degrees, NaN where not valid."""
    out = np.abs(np.degrees(np.asarray(pred_arti, float)) - np.degrees(np.asarray(gt_arti, float)))
    out[~_valid(valid, len(out))] = np.nan
    return out


def success_rate_pct(pred_vertices, gt_vertices, pred_root, gt_root, diameter: float, valid=None,
                     alpha: float = SR_ALPHA) -> np.ndarray:
    """Object success rate per frame: both meshes aligned at their OWN object root (prediction's vertices
    minus the prediction's root, truth's minus truth's), then the fraction of vertices whose error is
    strictly below alpha x diameter, x 100. pred_vertices, gt_vertices : (T, V, 3) metres, all parts ;
    pred_root, gt_root : (T, 3) ; diameter : metres (`object_diameter`). Returns (T,) %, NaN where not valid."""
    p, g = _points(pred_vertices, "pred_vertices"), _points(gt_vertices, "gt_vertices")
    e = np.linalg.norm((p - np.asarray(pred_root, float)[:, None]) - (g - np.asarray(gt_root, float)[:, None]),
                       axis=-1)
    out = 100.0 * (e < alpha * diameter).mean(axis=1)
    out[~_valid(valid, len(out))] = np.nan
    return out


# ---------------------------------------------------------------------------------- contact metrics

def cdev_mm(pred_hand_vertices, pred_object_vertices, gt_field, gt_index, valid=None,
            threshold: float = CONTACT_M) -> np.ndarray:
    """Contact deviation of ONE hand per frame. Pairs come from the truth: hand vertex i with truth field
    F^{h->o}[i] <= threshold, paired with its truth nearest object vertex j = gt_index[i]. The value is the
    mean over pairs of the PREDICTED distance ||v_o,pred[j] - v_h,pred[i]|| (not root-aligned).
    pred_hand_vertices : (T, Vh, 3) ; pred_object_vertices : (T, Vo, 3) metres ; gt_field : (T, Vh) metres,
    NaN on invalid truth frames ; gt_index : (T, Vh) int (-1 where invalid) ; valid : (T,) bool.
    Returns (T,) mm, NaN where not valid or where the frame has no contact pair."""
    ph, po = _points(pred_hand_vertices, "pred_hand_vertices"), _points(pred_object_vertices, "pred_object_vertices")
    f = np.asarray(gt_field, float)
    idx = np.asarray(gt_index)
    pair = np.isfinite(f) & (f <= threshold) & (idx >= 0)
    vo = np.take_along_axis(po, np.clip(idx, 0, po.shape[1] - 1)[..., None], axis=1)
    d = np.where(pair, np.linalg.norm(vo - ph, axis=-1), np.nan)
    out = 1000.0 * nanmean(d, axis=1)
    out[~_valid(valid, len(out))] = np.nan
    return out


def contact_windows(gt_distance, gt_index, object_vertices0, *, threshold: float = CONTACT_M,
                    min_frames: int = WINDOW_FRAMES) -> np.ndarray:
    """MDev's stable-contact windows of ONE hand, from the truth only (ARCTIC's mdev.find_windows).

    contact[t, i] = gt_distance[t, i] < threshold (strict; NaN is no contact, so an invalid truth frame
    ends a run). Only vertices in contact for >= min_frames frames in total are searched. A window is a
    maximal run of consecutive contact frames, emitted when it CLOSES: a run still open at the last frame
    is dropped. Runs shorter than min_frames are dropped. A run is dropped as sliding when the mean
    pairwise distance of its nearest object vertices (positions object_vertices0, the object at one
    reference frame) exceeds threshold, the mean taken over the run's L x L distance matrix with the upper
    triangle (diagonal included) of its first min_frames x min_frames block masked, as ARCTIC does (so
    for L > min_frames the rest of the upper triangle still counts). j is the run's most frequent nearest
    object vertex (ties: the smaller index).

    gt_distance : (T, Vh) metres ; gt_index : (T, Vh) int ; object_vertices0 : (Vo, 3) metres.
    Returns (N, 4) int64 rows [first frame m, last frame n (inclusive), hand vertex i, object vertex j],
    ordered by i then m; (0, 4) when there is none."""
    from scipy.spatial.distance import cdist

    d = np.asarray(gt_distance, float)
    idx = np.asarray(gt_index)
    vo = np.asarray(object_vertices0, float)
    contact = np.isfinite(d) & (d < threshold)
    block = np.zeros((min_frames, min_frames), bool)
    block[np.triu_indices(min_frames)] = True
    rows = []
    for i in np.flatnonzero(contact.sum(axis=0) >= min_frames):
        c = contact[:, i].astype(np.int8)
        step = np.diff(c)
        starts = np.flatnonzero(np.concatenate([c[:1] == 1, step == 1]))
        ends = np.flatnonzero(step == -1)          # last contact frame of each run that closes before T
        for m, n in zip(starts, ends):             # an open last run has a start and no end: dropped
            L = n - m + 1
            if L < min_frames:
                continue
            js = idx[m:n + 1, i]
            D = cdist(vo[js], vo[js])
            mask = np.zeros((L, L), bool)
            mask[:min_frames, :min_frames] = block
            if nanmean(np.where(mask, np.nan, D)) > threshold:
                continue
            rows.append((m, n, i, int(np.bincount(js).argmax())))
    return np.asarray(rows, dtype=np.int64).reshape(-1, 4)


def mdev_mm(windows, pred_hand_vertices, pred_object_vertices, valid=None) -> np.ndarray:
    """Motion deviation of each window [m, n, i, j]: the mean over steps t in [m, n) of
    ||(v_h[t+1, i] - v_h[t, i]) - (v_o[t+1, j] - v_o[t, j])|| on the PREDICTION, a step counted when frames
    t and t+1 are both valid. Metres per FRAME (no division by the frame time, as ARCTIC), x 1000.
    windows : (N, 4) int (`contact_windows`) ; pred_hand_vertices : (T, Vh, 3) ; pred_object_vertices :
    (T, Vo, 3) metres ; valid : (T,) bool. Returns (N,) mm per frame, NaN for a window with no valid step;
    (0,) when there is no window (the sequence then adds nothing to MDev)."""
    ph, po = _points(pred_hand_vertices, "pred_hand_vertices"), _points(pred_object_vertices, "pred_object_vertices")
    v = _valid(valid, len(ph))
    out = np.full(len(windows), np.nan)
    for k, (m, n, i, j) in enumerate(np.asarray(windows, dtype=np.int64).reshape(-1, 4)):
        dh, do = np.diff(ph[m:n + 1, i], axis=0), np.diff(po[m:n + 1, j], axis=0)
        e = np.linalg.norm(dh - do, axis=1)
        e[~(v[m:n] & v[m + 1:n + 1])] = np.nan
        out[k] = 1000.0 * nanmean(e)
    return out


# ------------------------------------------------------------------------------------- smoothness

def acc_error(pred, gt, rate: float, valid=None) -> np.ndarray:
    """Acceleration error per frame: the second central difference (x[t-1] - 2 x[t] + x[t+1]) / h^2 with
    h = 1 / rate (articap: the capture's own rate; ARCTIC: 30 fps) of prediction and truth, then the mean
    over points of ||a_pred - a_gt||. For ARCTIC's pose ACC pass ROOT-RELATIVE vertices (a hand minus its
    wrist joint, the object minus its root); for field ACC pass the (T, V) scalar fields.
    pred, gt : (T, V, 3) metres or (T, V) ; rate : frames per second ; valid : (T,) bool.
    Returns (T,) m/s^2 (units of the input per s^2): NaN at the first and last frame and wherever any of
    t-1, t, t+1 is not valid."""
    p, g = np.asarray(pred, float), np.asarray(gt, float)
    if p.shape != g.shape or p.ndim not in (2, 3):
        raise ValueError(f"Expected pred and gt of one shape (T, V) or (T, V, 3), got {p.shape} and {g.shape}")
    if p.ndim == 2:
        p, g = p[..., None], g[..., None]
    T = len(p)
    v = _valid(valid, T)
    out = np.full(T, np.nan)
    if T < 3:
        return out
    h2 = (1.0 / float(rate)) ** 2
    a = ((p[:-2] - 2 * p[1:-1] + p[2:]) - (g[:-2] - 2 * g[1:-1] + g[2:])) / h2
    out[1:-1] = np.linalg.norm(a, axis=-1).mean(axis=1)
    out[1:-1][~(v[:-2] & v[1:-1] & v[2:])] = np.nan
    return out


# ------------------------------------------------------------------------------------------ fields

def field_error_mm(pred_field, gt_field, valid=None, clamp_m: float = FIELD_CLAMP_M) -> np.ndarray:
    """Interaction-field average error of ONE direction per frame: mean over vertices of
    |min(F_gt, clamp) - F_pred|; the truth is clamped, the prediction is not (ARCTIC).
    pred_field, gt_field : (T, V) metres ; valid : (T,) bool. Returns (T,) mm, NaN where not valid
    (or where a field is NaN)."""
    p, g = np.asarray(pred_field, float), np.minimum(np.asarray(gt_field, float), clamp_m)
    out = 1000.0 * np.abs(g - p).mean(axis=1)
    out[~_valid(valid, len(out))] = np.nan
    return out


# ------------------------------------------------------------------------------- one sequence's frames

@dataclass(frozen=True)
class HandFrames:
    """One hand of a sequence. joints : (T, 21, 3) metres (16 joints + 5 fingertips; joint 0 = wrist) ;
    vertices : (T, V, 3) metres ; valid : (T,) bool."""
    joints: np.ndarray
    vertices: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class ObjectFrames:
    """The object of a sequence. vertices : (T, V, 3) metres, all parts (base first, as the fields index
    them) ; base_mask : (V,) bool, the base part's vertices (ARCTIC's root) ; arti : (T,) radians, or None
    for an object without a moving part ; valid : (T,) bool."""
    vertices: np.ndarray
    base_mask: np.ndarray
    arti: np.ndarray | None
    valid: np.ndarray

    def root(self) -> np.ndarray:
        return object_root(self.vertices, self.base_mask)


@dataclass(frozen=True)
class SequenceFrames:
    """What the metrics read of one sequence (prediction or truth). hands : {"right"|"left": HandFrames},
    either may be absent ; object : ObjectFrames or None ; fields : solvers/fields.interaction_fields's
    arrays (field_r2o, field_l2o (T, Vh), field_o2r, field_o2l (T, Vo), index_* int), possibly empty."""
    hands: dict = field(default_factory=dict)
    object: ObjectFrames | None = None
    fields: dict = field(default_factory=dict)

    def crop(self, s: slice) -> SequenceFrames:
        """The frames s of every array (the end skip)."""
        hands = {k: HandFrames(h.joints[s], h.vertices[s], np.asarray(h.valid, bool)[s]) for k, h in self.hands.items()}
        obj = None if self.object is None else replace(
            self.object, vertices=self.object.vertices[s], valid=np.asarray(self.object.valid, bool)[s],
            arti=None if self.object.arti is None else np.asarray(self.object.arti)[s])
        return SequenceFrames(hands, obj, {k: np.asarray(v)[s] for k, v in self.fields.items()})


def _frames_of(seq: SequenceFrames) -> int | None:
    for h in seq.hands.values():
        return len(h.valid)
    return None if seq.object is None else len(seq.object.valid)


def sequence_metrics(pred: SequenceFrames, truth: SequenceFrames, rate: float, *, diameter: float | None = None,
                     skip: int = SKIP_FRAMES, window_frames: int = WINDOW_FRAMES) -> dict:
    """Every metric of ARCTIC's Table 2 for one sequence, as per-frame arrays (MDev: per window).

    pred, truth : SequenceFrames of the same frames ; rate : frames per second (ACC's h = 1 / rate) ;
    diameter : metres (`object_diameter` of the truth object at articulation 0; needed for the success
    rate, NaN without it) ; skip : frames dropped at each end before anything is computed (ARCTIC: 10;
    0 keeps all) ; window_frames : MDev's least window length.

    Returns dict with each name of METRICS -> (T',) float array in its unit (T' = frames after the skip;
    mdev_mm -> (N,) over windows), and counts: frames (T'), hand_frames {side: frames where the truth is
    valid}, missing {track: frames the truth has valid and the prediction not}, mdev_windows (N).
    A term whose tracks are absent is all NaN (length T'); a sequence with no window has mdev_mm (0,).
    Validity per term: hand terms (MPJPE, ACC h) the hand; MRRPE r->l both hands; object terms (AAE, SR,
    ACC o) the object; cross terms (MRRPE r->o, CDev, MDev, fields) the hand and the object; each "valid"
    meaning valid in both prediction and truth."""
    T = _frames_of(truth)
    if T is None:
        raise ValueError("the truth has neither hands nor an object")
    s = skip_ends(T, skip)
    pred, truth = pred.crop(s), truth.crop(s)
    T = _frames_of(truth)
    nan = np.full(T, np.nan)

    hv, missing, hand_frames = {}, {}, {}
    for side in SIDES:
        if side in truth.hands:
            tv = np.asarray(truth.hands[side].valid, bool)
            hand_frames[side] = int(tv.sum())
            pv = np.asarray(pred.hands[side].valid, bool) if side in pred.hands else np.zeros(T, bool)
            missing[side] = int((tv & ~pv).sum())
            if side in pred.hands:
                hv[side] = tv & pv
    ov = None
    if truth.object is not None:
        tv = np.asarray(truth.object.valid, bool)
        pv = np.asarray(pred.object.valid, bool) if pred.object is not None else np.zeros(T, bool)
        missing["object"] = int((tv & ~pv).sum())
        if pred.object is not None:
            ov = tv & pv

    out = {}
    per_hand = {k: [] for k in ("mpjpe_mm", "acc_h_ms2", "cdev_mm", "field_ho_mm", "field_oh_mm",
                                "field_acc_ho_ms2", "field_acc_oh_ms2")}
    mdev, n_windows = [], 0
    if ov is not None:
        po, to = pred.object, truth.object
        p_root, t_root = po.root(), to.root()
        first = np.flatnonzero(np.asarray(to.valid, bool))
    for side, v in hv.items():
        ph, th = pred.hands[side], truth.hands[side]
        per_hand["mpjpe_mm"].append(mpjpe_ra_mm(ph.joints, th.joints, v))
        per_hand["acc_h_ms2"].append(acc_error(ph.vertices - ph.joints[:, :1], th.vertices - th.joints[:, :1], rate, v))
        if ov is None:
            continue
        vb = v & ov
        s2o, o2s, ix = f"field_{side[0]}2o", f"field_o2{side[0]}", f"index_{side[0]}2o"
        if s2o in truth.fields:
            per_hand["cdev_mm"].append(cdev_mm(ph.vertices, po.vertices, truth.fields[s2o], truth.fields[ix], vb))
            if len(first):
                w = contact_windows(truth.fields[s2o], truth.fields[ix], to.vertices[first[0]],
                                    min_frames=window_frames)
                n_windows += len(w)
                mdev.append(mdev_mm(w, ph.vertices, po.vertices, vb))
        for name, key, accname in (("field_ho_mm", s2o, "field_acc_ho_ms2"), ("field_oh_mm", o2s, "field_acc_oh_ms2")):
            if key in truth.fields and key in pred.fields:
                per_hand[name].append(field_error_mm(pred.fields[key], truth.fields[key], vb))
                gt_clamped = np.minimum(np.asarray(truth.fields[key], float), FIELD_CLAMP_M)
                per_hand[accname].append(acc_error(pred.fields[key], gt_clamped, rate, vb))
    for k, arrays in per_hand.items():
        out[k] = hands_mean(*arrays) if arrays else nan.copy()

    if "right" in hv and "left" in hv:
        r, l = (pred.hands["right"], truth.hands["right"]), (pred.hands["left"], truth.hands["left"])
        out["mrrpe_rl_mm"] = mrrpe_mm(r[0].joints[:, 0], l[0].joints[:, 0], r[1].joints[:, 0], l[1].joints[:, 0],
                                      hv["right"] & hv["left"])
    else:
        out["mrrpe_rl_mm"] = nan.copy()
    if ov is not None:
        if "right" in hv:
            out["mrrpe_ro_mm"] = mrrpe_mm(pred.hands["right"].joints[:, 0], p_root, truth.hands["right"].joints[:, 0],
                                          t_root, hv["right"] & ov)
        else:
            out["mrrpe_ro_mm"] = nan.copy()
        out["aae_deg"] = nan.copy() if to.arti is None or po.arti is None else aae_deg(po.arti, to.arti, ov)
        out["success_rate_pct"] = nan.copy() if diameter is None else success_rate_pct(
            po.vertices, to.vertices, p_root, t_root, diameter, ov)
        out["acc_o_ms2"] = acc_error(po.vertices - p_root[:, None], to.vertices - t_root[:, None], rate, ov)
    else:
        for k in ("mrrpe_ro_mm", "aae_deg", "success_rate_pct", "acc_o_ms2"):
            out[k] = nan.copy()
    out["mdev_mm"] = np.concatenate(mdev) if mdev else np.zeros(0)
    out = {k: out[k] for k in METRICS}
    out.update(frames=T, hand_frames=hand_frames, missing=missing, mdev_windows=n_windows)
    return out


def reduce_sequences(per_sequence: list[dict]) -> dict:
    """ARCTIC's reduction of several sequences' `sequence_metrics`: each metric the NaN-skipping mean of
    all frames (MDev: windows) concatenated. Returns {metric: float} plus frames (sum) and mdev_windows
    (sum); a metric with no finite sample is NaN."""
    out = {k: reduce_mean(m[k] for m in per_sequence)[0] for k in METRICS}
    out["frames"] = int(sum(m["frames"] for m in per_sequence))
    out["mdev_windows"] = int(sum(m["mdev_windows"] for m in per_sequence))
    return out
