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

Conventions: pose (T, 3 J) axis-angle radians, the root's global orientation first, relative to the
model's pose_mean; trans (T, 3) metres as smplx's `transl`; joints (T, J + K, 3) metres (tips, if the model
has any, appended); frames with fewer than cfg.min_markers seen body markers are invalid: NaN, valid False.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from articap.capture.stream import MarkerStream
from articap.errors import LayoutError, ModelError

from .lbs import LBSModel
from .marker_rig import MarkerRig, make_rig
from .marker_solve import FitConfig
from .rig_fit import fit_stage_one, marker_rms, observations, seen_labels, solved_pose
from .stage_one import ShapeConfig
from .tracking import track

__all__ = ["BODY_FIT", "BODY_SHAPE", "BodyFit", "BodyRig", "joint_names", "marked_joints", "sub_model",
           "body_rig", "fit_body_shape", "fit_body_sequence", "fit_body"]

#: stage II settings of a body: a frame needs 10 seen body markers (a pelvis and a limb or two)
BODY_FIT = FitConfig(min_markers=10)
#: stage I settings of a body: every marker's offset from at least 3 frames that see it
BODY_SHAPE = ShapeConfig(cover=3)


def joint_names(model: LBSModel) -> tuple:
    """The model's joint names (LBSModel.joint_names where the model has them, else joint0, joint1, ...)."""
    names = getattr(model, "joint_names", None)
    return tuple(names) if names is not None and len(names) == model.n_joints else \
        tuple(f"joint{j}" for j in range(model.n_joints))


def marked_joints(model: LBSModel, vertex: np.ndarray) -> np.ndarray:
    """(J_r,) int, sorted: the joints that move at least one of the vertices `vertex` (M,) int, i.e. every
    joint with skinning weight on one of them, every joint whose mean pose is not zero (its pose correctives
    at the mean pose move every vertex), and all their ancestors (closed under parents, root included)."""
    parents = np.asarray(model.parents)
    mark = (np.asarray(model.weights)[np.asarray(vertex, np.intp)] > 0).any(0)
    mark |= np.asarray(model.pose_mean).reshape(-1, 3).any(1)
    mark[0] = True
    for j in range(model.n_joints - 1, 0, -1):   # parents[j] < j: one backward sweep marks the ancestors
        if mark[j]:
            mark[parents[j]] = True
    return np.flatnonzero(mark)


def sub_model(model: LBSModel, keep: np.ndarray) -> LBSModel:
    """The model restricted to the joints `keep` (closed under parents, see marked_joints), the others held
    at rest: the same positions as `model` for every vertex with no skinning weight on a dropped joint (the
    dropped joints' pose correctives vanish at rest, R - I = 0). A dropped joint must have a zero mean pose."""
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
    return LBSModel(**kept, posedirs=pd, joint_names=names,
                    J_regressor=model.J_regressor[keep], weights=model.weights[:, keep], parents=parents,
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


def fit_body_shape(brig: BodyRig, captures: list[np.ndarray], cfg: FitConfig = BODY_FIT,
                   shape_cfg: ShapeConfig = BODY_SHAPE) -> tuple[BodyRig, dict]:
    """Stage I: the body's shape and every marker's offset from frames chosen over the captures (each
    (T_i, M, 3) metres in rig order, NaN unseen; see articap.solvers.rig_fit.fit_stage_one)."""
    rig, info = fit_stage_one(brig.rig, captures, f"body (model {brig.model.name})", cfg, shape_cfg)
    return brig.with_rig(rig), info


def fit_body_sequence(brig: BodyRig, obs: np.ndarray, cfg: FitConfig = BODY_FIT) -> BodyFit:
    """Stage II on the body's observations (T, M, 3) metres in rig order -> BodyFit."""
    res = track(brig.rig, obs, cfg)
    pose, trans, joints = solved_pose(brig.model, res, brig.shape, brig.keep)
    return BodyFit(brig.model.name, joint_names(brig.model), brig.labels, pose, trans, brig.shape.copy(), joints,
                   res.valid.copy(), res.fitting_err, res.n_seen, res.residual)


def fit_body(model: LBSModel, layout: dict, stream: MarkerStream, *, fitted: dict | None = None,
             cfg: FitConfig = BODY_FIT, shape_cfg: ShapeConfig = BODY_SHAPE) -> tuple[BodyFit, BodyRig, dict | None]:
    """Both stages on one capture: stage I unless `fitted` ({"shape": (S,), "offsets": {label: (3,)}}) gives
    it, then stage II. returns (BodyFit, fitted BodyRig, stage I info or None). LayoutError when the capture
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
    return fit_body_sequence(brig, obs, cfg), brig, info
