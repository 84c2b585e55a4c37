"""Two-stage body marker fit, for any LBS body (the open body, SMPL-X from the user's file): stage I shape +
per-marker latent offsets once per subject, stage II pose per frame; the hands' machinery (marker_rig,
stage_one, tracking, rig_fit) with what is a body's own.

What is a body's own: a body layout marks some segments and not others (no finger markers, often no leg
markers). A joint none of whose descendants carries a marker's skinning weight cannot move a marker, so
the data leave it free and the pose prior alone would hold it at the mean pose: the fit leaves such
joints out of the solve (a rig on the sub-tree of marked joints, `marked_joints`, `sub_model`) and
reports them exactly at the mean pose (pose 0). That is the same answer, and a body with 50 finger joints
and no finger markers solves as fast as one without fingers.

Priors (no licensed data needed): an isotropic pose prior towards the model's mean pose
(FitConfig.pose_prior metres per radian: weak, it decides only what the markers leave open, such as the
twist of a segment with two markers), the velocity terms of stage II, and stage I's Tikhonov prior on
shape and the offsets' anisotropic prior (firm along the rest normal, loose across it).

Hands (`hand_joints`): where the hands' fits (hands.npz, MANO joint order, (T, 21, 3) metres, NaN where a
hand is not fitted) exist for a frame, stage II adds them as one more observation set: virtual markers at
the body's wrist joints, finger joints (MANO joints 1-15, matched by joint name, e.g. left_index1) and
fingertips (MANO joints 16-20, where the body has 10 tip vertices: the open body), each observed at the
hand's joint. A joint marker sits at the rest joint and is carried by its parent's bone, so it lands
exactly on the posed joint; its residual is scaled by MARKER_ERROR / coupling, i.e. a hand joint counts as
a body marker measured to `coupling` metres (HAND_COUPLING, 1 mm: as one more body marker; 0.25 mm: as 16).
The targets share the data term's robust loss, so a hand joint farther than about robust_scale * coupling /
MARKER_ERROR from the body's is down-weighted like a mislabelled marker. The joints that move the targets
(the wrists' and fingers' ancestors) join the solve even where no body marker is on them; in frames with no
hand fit they are held by the velocity and pose-prior terms. The targets never make a frame valid: validity
counts body markers only, and the residual, fitting_err and n_seen of a BodyFit are the body markers'.

Sequence estimate (cfg.sequence; the pipeline's body_sequence): after tracking, the hands' sequence estimate
(articap.solvers.hand_sequence: every frame at once under an acceleration prior whose weights come from the
capture) over the joints that move the body markers and, coupled, the arms down to the wrists, seeing the
body markers and every hand target (a finger's carried by the wrist at its tracked offset); the finger joints
keep their per-frame fit to the hands' targets (see _marked_sequence). Invalid frames stay invalid.

Conventions: pose (T, 3 J) axis-angle radians, the root's global orientation first, relative to the
model's pose_mean; trans (T, 3) metres as smplx's `transl`; joints (T, J + K, 3) metres (tips, if the model
has any, appended); frames with fewer than cfg.min_markers seen body markers are invalid: NaN, valid False.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from articap.capture.stream import MarkerStream
from articap.errors import LayoutError, ModelError

from .kinematics import Kinematics, chain, make_kinematics, positions
from .lbs import LBSModel
from .marker_rig import MarkerRig, make_rig
from .marker_solve import FitConfig
from .rig_fit import fit_stage_one, marker_rms, observations, seen_labels, solved_pose
from .stage_one import ShapeConfig
from .tracking import track, track_result

__all__ = ["BODY_FIT", "BODY_SHAPE", "BodyFit", "BodyRig", "joint_names", "marked_joints", "sub_model",
           "body_rig", "hand_targets", "HAND_COUPLING", "fit_body_shape", "fit_body_sequence", "fit_body"]

#: stage II settings of a body: a frame needs 10 seen body markers (a pelvis and a limb or two)
BODY_FIT = FitConfig(min_markers=10)
#: stage I settings of a body: every marker's offset from at least 3 frames that see it; the shape prior 2 mm
#: per coefficient (a coefficient is one standard deviation of a population: the open body's, SMPL-X's), about
#: the error of a skin marker, so that coefficients the markers barely see stay a person's (0.1 mm let a real
#: capture's, Vicon.c3d's, run to 12 standard deviations; simulated shapes are still recovered to ~1 mm)
BODY_SHAPE = ShapeConfig(n_frames=12, cover=3, shape_prior=0.002)
#: metres: a body marker's error the coupling is measured against (the residual unit of the data term)
MARKER_ERROR = 0.001
#: metres of equivalent marker error of a hand joint target (see the module docstring): one body marker's
HAND_COUPLING = 0.001
#: Gauss-Newton iterations of the body's sequence estimate (cfg.sequence): on a real capture (Vicon.c3d) the
#: tracked poses of weakly seen joints (a segment's twist) jump, and one step from them under the acceleration
#: prior overshoots; a few more settle
SEQUENCE_ITERATIONS = 4
#: the body joints whose hand targets the sequence estimate sees (a coupled fit): each hand's wrist and finger
#: bases, placed by the joints down to the wrist
HAND_BASES = tuple(f"_{n}" for n in ("wrist", "index1", "middle1", "pinky1", "ring1", "thumb1"))
#: MANO's 21 joints by name (0 wrist, 1-15 fingers in MANO order; 16-20 the tips thumb..pinky)
MANO_JOINTS = ("wrist", *(f"{f}{k}" for f in ("index", "middle", "pinky", "ring", "thumb") for k in (1, 2, 3)))


def joint_names(model: LBSModel) -> tuple:
    """The model's joint names (LBSModel.joint_names where the model has them, else joint0, joint1, ...)."""
    names = getattr(model, "joint_names", None)
    return tuple(names) if names is not None and len(names) == model.n_joints else \
        tuple(f"joint{j}" for j in range(model.n_joints))


#: a joint whose skinning weight on every marker's vertex is below this is left out of the solve: its turn
#: moves the markers too little to be seen (the open body's Plug-in Gait FIN marker carries 8 % of the index
#: finger's first joint, which then swung the finger by a centimetre at its tip, fitted to noise)
MIN_MARKED_WEIGHT = 0.1


def marked_joints(model: LBSModel, vertex: np.ndarray, min_weight: float = MIN_MARKED_WEIGHT) -> np.ndarray:
    """(J_r,) int, sorted: the joints that move at least one of the vertices `vertex` (M,) int, i.e. every
    joint with a skinning weight of at least `min_weight` on one of them (a lighter one is held at rest,
    sub_model gives its share to its parent), every joint whose mean pose is not zero (its pose correctives
    at the mean pose move every vertex), and all their ancestors (closed under parents, root included)."""
    parents = np.asarray(model.parents)
    mark = (np.asarray(model.weights)[np.asarray(vertex, np.intp)] >= max(min_weight, 1e-12)).any(0)
    mark |= np.asarray(model.pose_mean).reshape(-1, 3).any(1)
    mark[0] = True
    for j in range(model.n_joints - 1, 0, -1):   # parents[j] < j: one backward sweep marks the ancestors
        if mark[j]:
            mark[parents[j]] = True
    return np.flatnonzero(mark)


def sub_model(model: LBSModel, keep: np.ndarray) -> LBSModel:
    """The model restricted to the joints `keep` (closed under parents, see marked_joints), the others held
    at rest: a dropped joint's skinning weights go to its nearest kept ancestor (at rest the two move a vertex
    alike), so every vertex is where `model` puts it with the dropped joints at rest (their pose correctives
    vanish there, R - I = 0). A dropped joint must have a zero mean pose."""
    keep = np.asarray(keep, np.intp)
    J = model.n_joints
    if len(keep) == J:
        return model
    index = np.full(J, -1)
    index[keep] = np.arange(len(keep))
    parents = np.array([-1] + [int(index[model.parents[j]]) for j in keep[1:]])
    mean = model.pose_mean.reshape(J, 3)
    if np.any(np.delete(mean, keep, axis=0)) or np.any(parents[1:] < 0):
        raise ModelError(f"model {model.name}: a sub-tree keeps the parents of its joints and drops only joints "
                         "whose mean pose is zero")
    if model.has_posedirs:
        pd = model.posedirs.reshape(model.n_vertices, 3, J - 1, 9)[:, :, keep[1:] - 1].reshape(model.n_vertices, 3, -1)
    else:   # P = 0 (the open body): no correctives to restrict
        pd = model.posedirs
    kept = {f.name: getattr(model, f.name) for f in fields(model)
            if f.name not in ("posedirs", "J_regressor", "weights", "parents", "pose_mean", "name", "joint_names")}
    names = tuple(model.joint_names[j] for j in keep) if model.joint_names else ()
    W = np.asarray(model.weights)
    weights = W[:, keep].copy()
    for j in np.flatnonzero(index < 0):   # a dropped joint's share to its nearest kept ancestor
        a = int(model.parents[j])
        while index[a] < 0:
            a = int(model.parents[a])
        if W[:, j].any():
            weights[:, index[a]] += W[:, j]
    return LBSModel(**kept, posedirs=pd, joint_names=names,
                    J_regressor=model.J_regressor[keep], weights=weights, parents=parents,
                    pose_mean=mean[keep].ravel(), name=f"{model.name}[{len(keep)} of {J} joints]")


@dataclass(frozen=True, eq=False)
class BodyRig:
    """Body markers on a model: `rig` holds them on the sub-tree of joints that move them (`keep` (J_r,)
    int, the model's joint ids of rig.model's joints); `model` is the whole body."""

    model: LBSModel
    rig: MarkerRig
    keep: np.ndarray

    @property
    def labels(self) -> tuple:
        return self.rig.labels

    @property
    def shape(self) -> np.ndarray:
        return self.rig.shape

    def offsets_by_label(self) -> dict:
        return self.rig.offsets_by_label()

    def with_rig(self, rig: MarkerRig) -> "BodyRig":
        return replace(self, rig=rig)


def body_rig(model: LBSModel, layout: dict, *, shape=None, offsets=None) -> BodyRig:
    """A body rig from a layout {label: {"vertex", "offset" (metres along the rest normal)}} (every label is
    the body's); shape (S,) and offsets {label: (3,)} metres from a subject's stage I when given."""
    if not layout:
        raise LayoutError(f"model {model.name}: the body layout has no markers")
    full = make_rig(model, layout, None)   # checks the vertex ids against the whole model
    keep = marked_joints(model, full.vertex)
    rig = make_rig(sub_model(model, keep), layout, None, shape=shape, offsets=offsets)
    return BodyRig(model, replace(rig, compiled=True), keep)   # the solver's compiled path (rig_kernels)


@dataclass(frozen=True, eq=False)
class BodyFit:
    """Stage II result of a body.

    model : the model's name; joint_names : (J,) str; labels : (M,) the markers, residual's columns
    pose (T, 3 J) axis-angle radians relative to the model's pose_mean, the root's global orientation first;
    trans (T, 3) metres; shape (S,); joints (T, J + K, 3) metres
    valid (T,) bool; fitting_err (T,) metres, mean distance of the seen markers to the fitted ones
    n_seen (T,) int; residual (T, M, 3) metres fitted minus observed (NaN unseen / invalid)
    """

    model: str
    joint_names: tuple
    labels: tuple
    pose: np.ndarray
    trans: np.ndarray
    shape: np.ndarray
    joints: np.ndarray
    valid: np.ndarray
    fitting_err: np.ndarray
    n_seen: np.ndarray
    residual: np.ndarray

    @property
    def marker_rms(self) -> float:
        """metres, root mean square of every seen marker's distance to its fitted position (valid frames)."""
        return marker_rms(self.residual)


def hand_targets(model: LBSModel, hands: dict) -> tuple[np.ndarray, np.ndarray]:
    """The hands' fitted joints as targets of the body's joints.

    hands : {"left" | "right": (T, 21, 3) metres, MANO joint order with the tips appended, NaN where the hand
        is not fitted}
    returns ids (K,) int, the body's joints in lbs.forward's numbering (J + k: the k-th tip vertex), and
    targets (T, K, 3) metres. A body joint is matched by name (<side>_wrist, <side>_index1, ...); a body
    without finger joints (or names) couples what it has; tips when the body has 10 tip vertices (left then
    right, thumb..pinky, the open body's order)."""
    from articap.capture.layout import SIDES

    index = {n: j for j, n in enumerate(joint_names(model))} if model.joint_names else {}
    tips = len(model.tip_vertices) == 10
    ids, cols, T = [], [], None
    for side, h in (hands or {}).items():
        if side not in SIDES:
            raise LayoutError(f"hand targets: side must be 'left' or 'right', got {side!r}")
        h = np.asarray(h, float)
        if h.ndim != 3 or h.shape[1:] != (21, 3) or (T is not None and len(h) != T):
            raise LayoutError(f"hand targets: the {side} hand's joints must be (T, 21, 3) with one T, got {h.shape}")
        T = len(h)
        for k, name in enumerate(MANO_JOINTS):
            j = index.get(f"{side}_{name}")
            if j is not None:
                ids.append(j)
                cols.append(h[:, k])
        if tips:
            first = model.n_joints + 5 * ("left", "right").index(side)
            ids += [first + k for k in range(5)]
            cols += [h[:, 16 + k] for k in range(5)]
    if not ids:
        return np.zeros(0, np.intp), np.zeros((0 if T is None else T, 0, 3))
    return np.array(ids, np.intp), np.stack(cols, axis=1)


@dataclass(frozen=True, eq=False)
class _TargetRig(MarkerRig):
    """A body rig whose kinematics carry K virtual markers after the M real ones: the targets' points
    (`extra`, Kinematics of K points on the same sub-model), their weights scaled by `scale`."""

    extra: Kinematics | None = None

    @property
    def n_markers(self) -> int:
        return len(self.labels) + self.extra.n_points

    def kinematics(self, shape=None, offsets=None) -> Kinematics:
        a, b = super().kinematics(shape, offsets), self.extra
        pd = None
        if a.posedirs is not None or b.posedirs is not None:
            P = (a.posedirs if a.posedirs is not None else b.posedirs).shape[1:]
            pd = np.concatenate([k.posedirs if k.posedirs is not None else np.zeros((k.n_points,) + P) for k in (a, b)])
        return replace(a, W=np.concatenate([a.W, b.W]), p_base=np.concatenate([a.p_base, b.p_base]),
                       posedirs=pd, shapedirs=np.concatenate([a.shapedirs, b.shapedirs]))


def _coupled_rig(brig: BodyRig, ids: np.ndarray, scale: float) -> tuple[_TargetRig, np.ndarray]:
    """The body rig widened to the joints that move the targets `ids` (hand_targets' numbering), with one
    virtual marker per target -> (rig, keep)."""
    model, J = brig.model, brig.model.n_joints
    parents = np.asarray(model.parents)
    W = np.asarray(model.weights)
    need = np.zeros(J, bool)
    need[brig.keep] = True
    for j in ids:
        if j < J:
            need[parents[j]] = True   # a joint's position is its parent bone's
        else:
            need |= W[model.tip_vertices[j - J]] > 0
    for j in range(J - 1, 0, -1):
        if need[j]:
            need[parents[j]] = True
    keep = np.flatnonzero(need)
    sub = sub_model(model, keep)
    at = np.full(J, -1)
    at[keep] = np.arange(len(keep))
    r = brig.rig
    prior = None
    if r.prior_P is not None:   # per joint of the old sub-tree -> of the new one (identity for the new joints)
        prior = np.tile(np.eye(3), (len(keep) - 1, 1, 1))
        prior[at[brig.keep[1:]] - 1] = r.prior_P
    # the points: a joint target is its rest joint carried rigidly by its parent bone; a tip its vertex
    Jreg = np.asarray(model.J_regressor)
    K, S = len(ids), model.n_shape
    pts, wts, sds = np.zeros((K, 3)), np.zeros((K, len(keep))), np.zeros((K, 3, S))
    pds = np.zeros((K, 3, sub.posedirs.shape[-1]))
    for i, j in enumerate(ids):
        if j < J:
            pts[i] = Jreg[j] @ model.v_template
            sds[i] = np.einsum("v,vcs->cs", Jreg[j], model.shapedirs)
            wts[i, at[parents[j]]] = 1.0
        else:
            v = int(model.tip_vertices[j - J])
            pts[i], sds[i], wts[i], pds[i] = sub.v_template[v], sub.shapedirs[v], sub.weights[v], sub.posedirs[v]
    extra = make_kinematics(sub, pts, wts * scale, sds, pds if pds.size else None, r.shape)
    rig = _TargetRig(sub, r.labels, r.vertex, r.offset0, r.offsets, r.shape, r.normal, prior, r.compiled, extra=extra)
    return rig, keep


def _marked_sequence(brig: BodyRig, keep, obs, cfg, R, t, valid, *, wide: Kinematics | None = None, ids=(),
                     targets=None, scale: float = 1.0):
    """Stage II's sequence estimate (cfg.sequence) from the tracked R (T, J_c, 3, 3), t (T, 3) of a rig on the
    joints `keep` (brig.keep, or a coupled rig's wider tree; NaN where invalid) -> R, t re-estimated.

    obs : (T, M, 3) metres, the body markers. A coupled fit gives its rig's kinematics `wide` (the M markers then
    the K targets), ids (K,) and targets (T, K, 3) scaled by `scale` (_coupled_rig). The estimate covers the
    joints that move the body markers and those that move the hands' wrists and finger bases (HAND_BASES: the
    arms down to the wrists), 3 J + 3 unknowns a frame for those J joints (24 of the open body's 54 with Plug-in
    Gait), not for every finger joint too. It sees every target: a wrist's and finger bases' exactly, a finger
    joint's or tip's carried by its nearest estimated ancestor (the wrist) at its tracked offset from it, so the
    wrists keep the whole hands' pull. The finger joints keep their tracked world rotations."""
    from threadpoolctl import threadpool_limits

    from .hand_sequence import hand_sequence

    model, J = brig.model, brig.model.n_joints
    names = joint_names(model)
    ids = np.asarray(ids, np.intp)
    base = np.array([j < J and names[j].endswith(HAND_BASES) for j in ids], bool)
    inner = brig.keep
    if base.any():   # the joints down to the wrists join the estimate (a hand's chain without body markers too)
        rig, inner = _coupled_rig(brig, ids[base], scale)
        kin, o = rig.kinematics(), np.concatenate([obs, targets[:, base]], axis=1)
    else:
        kin, o = brig.rig.kinematics(), obs
    cols = np.searchsorted(keep, inner)             # the estimate's joints among the tracked rig's
    v = np.flatnonzero(valid)
    rest = np.flatnonzero(~base)
    if wide is not None and len(rest):
        kin, o = _carried_targets(kin, o, wide, obs.shape[1] + rest, targets[:, rest], cols, R, t, v, scale)
    Rs = np.where(valid[:, None, None, None], R[:, cols], np.eye(3))
    ts = np.where(valid[:, None], t, 0.0)
    with threadpool_limits(limits=1, user_api="blas"):   # products of (3 J + 3)-square blocks
        Rs, ts, _ = hand_sequence(kin, o, cfg, Rs, ts, valid, iterations=SEQUENCE_ITERATIONS, robust=False)
    at = np.full(J, -1)
    at[keep] = np.arange(len(keep))
    parents = np.array([-1] + [int(at[model.parents[j]]) for j in keep[1:]])
    R_old, R, t = R[v], R.copy(), t.copy()
    R[np.ix_(v, cols)] = Rs[v]
    t[v] = ts[v]
    # a finger joint on a re-estimated one keeps its world rotation (what the hand's targets fitted), so the
    # fingers are not turned by the wrist's smoothing
    est = np.isin(np.arange(len(keep)), cols)
    edge = [i for i in range(1, len(keep)) if not est[i] and est[parents[i]]]
    if edge:
        zero = np.zeros((len(keep), 3))
        G_old, _ = chain(parents, zero, R_old)
        G_new, _ = chain(parents, zero, R[v])
        for i in edge:
            p = parents[i]
            R[v, i] = np.swapaxes(G_new[:, p], -1, -2) @ G_old[:, p] @ R_old[:, i]
    return R, t


def _carried_targets(kin: Kinematics, obs, wide: Kinematics, rows, targets, cols, R, t, v, scale):
    """The targets of points `rows` of the tracked rig `wide` (finger joints and tips) as points of `kin`
    carried rigidly by their nearest ancestor among the estimated joints `cols`, each at its mean offset from
    it over the valid frames `v`; each frame's observation moved by the tracked offset's departure from that
    mean (in the ancestor's tracked frame), so that the residual is the tracked one to first order in the
    ancestor's change. -> (kin with the points appended, obs (T, M', 3) with their targets appended)."""
    inner = np.full(wide.n_joints, -1)
    inner[cols] = np.arange(len(cols))
    anchor = []
    for r in rows:   # the point's main joint, then up to the first estimated one
        j = int(np.argmax(wide.W[r]))
        while inner[j] < 0:
            j = int(wide.parents[j])
        anchor.append(j)
    anchor = np.array(anchor)
    c = np.full((len(t), len(rows), 3), np.nan)
    G = np.full((len(t), len(rows), 3, 3), np.nan)
    sub = replace(wide, W=wide.W[rows], p_base=wide.p_base[rows], shapedirs=wide.shapedirs[rows],
                  posedirs=None if wide.posedirs is None else wide.posedirs[rows])   # the points `rows` alone
    for a in range(0, len(v), 512):   # a piece of frames at a time: positions' per-bone points stay small
        i = v[a:a + 512]
        Rg, og = chain(wide.parents, wide.J_rest, R[i], t[i])
        x = positions(sub, R[i], t[i]) / scale
        G[i] = Rg[:, anchor]
        c[i] = np.einsum("bkji,bkj->bki", G[i], x - og[:, anchor])
    mean = np.nanmean(c[v], axis=0)
    shifted = targets - scale * np.einsum("tkij,tkj->tki", G, c - mean)
    W = np.zeros((len(rows), kin.n_joints))
    W[np.arange(len(rows)), inner[anchor]] = scale
    pd = None if kin.posedirs is None else np.concatenate([kin.posedirs, np.zeros((len(rows),) + kin.posedirs.shape[1:])])
    kin = replace(kin, W=np.concatenate([kin.W, W]), p_base=np.concatenate([kin.p_base, kin.J_rest[inner[anchor]] + mean]),
                  shapedirs=np.concatenate([kin.shapedirs, np.zeros((len(rows),) + kin.shapedirs.shape[1:])]), posedirs=pd)
    return kin, np.concatenate([obs, shifted], axis=1)


def fit_body_shape(brig: BodyRig, captures: list[np.ndarray], cfg: FitConfig = BODY_FIT,
                   shape_cfg: ShapeConfig = BODY_SHAPE) -> tuple[BodyRig, dict]:
    """Stage I: the body's shape and every marker's offset from frames chosen over the captures (each
    (T_i, M, 3) metres in rig order, NaN unseen; see articap.solvers.rig_fit.fit_stage_one)."""
    rig, info = fit_stage_one(brig.rig, captures, f"body (model {brig.model.name})", cfg, shape_cfg)
    return brig.with_rig(rig), info


def fit_body_sequence(brig: BodyRig, obs: np.ndarray, cfg: FitConfig = BODY_FIT, *, hand_joints: dict | None = None,
                      coupling: float = HAND_COUPLING) -> BodyFit:
    """Stage II on the body's observations (T, M, 3) metres in rig order -> BodyFit.

    hand_joints : {side: (T, 21, 3) metres} the hands' fitted joints (MANO order, NaN where a hand is not
        fitted), coupled to the body's wrists and fingers (module docstring); None: the body alone
    coupling : metres of equivalent marker error of a hand joint target (HAND_COUPLING)"""
    obs = np.asarray(obs, float)
    ids, targets = hand_targets(brig.model, hand_joints or {})
    if len(ids) and len(targets) != len(obs):
        raise LayoutError(f"body (model {brig.model.name}): the hands' joints hold {len(targets)} frames, the "
                          f"body's markers {len(obs)}")
    if not len(ids) or not np.isfinite(targets).any():
        res = track(brig.rig, obs, replace(cfg, sequence=False))
        if cfg.sequence and res.valid.sum() >= 3:
            R, t = _marked_sequence(brig, brig.keep, obs, cfg, res.R, res.t, res.valid)
            res = track_result(brig.rig.kinematics(), obs, R, t, res.valid, res.n_seen)
        pose, trans, joints = solved_pose(brig.model, res, brig.shape, brig.keep)
    else:
        if not coupling > 0:
            raise LayoutError(f"body: the hands' coupling must be > 0 metres, got {coupling}")
        scale = MARKER_ERROR / float(coupling)
        rig, keep = _coupled_rig(brig, ids, scale)
        n_seen = np.isfinite(obs).all(-1).sum(1)
        body_ok = n_seen >= cfg.min_markers
        # targets only where the body's own markers make the frame valid (they never make one valid)
        tgt = np.where(body_ok[:, None, None], targets * scale, np.nan)
        res = track(rig, np.concatenate([obs, tgt], axis=1), replace(cfg, sequence=False))
        valid = res.valid & body_ok
        R, t = res.R, res.t
        if cfg.sequence and valid.sum() >= 3:
            R, t = _marked_sequence(brig, keep, obs, cfg, R, t, valid, wide=rig.kinematics(), ids=ids, targets=tgt,
                                    scale=scale)
        # the body markers' residuals alone (MarkerRig.kinematics: the real markers on the widened sub-tree)
        res = track_result(MarkerRig.kinematics(rig), obs, R, t, valid, n_seen)
        pose, trans, joints = solved_pose(brig.model, res, brig.shape, keep)
    return BodyFit(brig.model.name, joint_names(brig.model), brig.labels, pose, trans, brig.shape.copy(), joints,
                   res.valid.copy(), res.fitting_err, res.n_seen, res.residual)


def fit_body(model: LBSModel, layout: dict, stream: MarkerStream, *, fitted: dict | None = None,
             cfg: FitConfig = BODY_FIT, shape_cfg: ShapeConfig = BODY_SHAPE, hand_joints: dict | None = None,
             coupling: float = HAND_COUPLING) -> tuple[BodyFit, BodyRig, dict | None]:
    """Both stages on one capture: stage I unless `fitted` ({"shape": (S,), "offsets": {label: (3,)}}) gives
    it, then stage II (coupled to the hands' joints `hand_joints`, see fit_body_sequence). returns (BodyFit, fitted BodyRig, stage I info or None). LayoutError when the capture
    sees none of the layout's markers."""
    if not seen_labels(stream) & set(layout):
        src = stream.meta.get("source", "capture")
        raise LayoutError(f"{src}: none of the body's {len(layout)} markers ({', '.join(sorted(layout)[:3])}, ...) "
                          "is seen in the capture")
    fitted = fitted or {}
    brig = body_rig(model, layout, shape=fitted.get("shape"), offsets=fitted.get("offsets"))
    obs = observations(stream, brig.rig)
    info = None
    if fitted.get("shape") is None:
        brig, info = fit_body_shape(brig, [obs], cfg, shape_cfg)
    return fit_body_sequence(brig, obs, cfg, hand_joints=hand_joints, coupling=coupling), brig, info
