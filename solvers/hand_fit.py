"""Two-stage hand marker fit (MoSh++'s scheme, fast): stage I shape + marker offsets once per subject,
stage II pose per frame; outputs in ARCTIC's `mano.npy` convention.

Pure functions of arrays and settings (no files). The generic solver (articap.solvers.marker_rig,
kinematics, marker_solve, tracking, stage_one) fits bodies the same way; this module adds the
hand-specific parts: a rig per side, picking a hand's columns from a MarkerStream, the MANO joints
(21, fingertips appended) and the ARCTIC dict. Errors against ground truth (MPJPE, rest shape) are
articap.solvers.evaluation.

Conventions: `rot` (T, 3) global orientation and `pose` (T, 45) the 15 finger joints, axis-angle,
relative to the model's pose_mean (ARCTIC poses are relative to MANO's hands_mean: load the model with
flat_hand_mean=False to match); `trans` (T, 3) metres as MANO/smplx `transl`; frames with fewer than
`FitConfig.min_markers` (6) seen markers of that hand are invalid: NaN outputs, valid False.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from articap.capture.layout import SIDES
from articap.capture.stream import MarkerStream
from articap.errors import LayoutError

from .lbs import LBSModel
from .marker_rig import MarkerRig, make_rig
from .marker_solve import FitConfig
from .rig_fit import fit_stage_one, marker_rms, observations, seen_labels, solved_pose
from .stage_one import ShapeConfig
from .tracking import TrackResult, track

__all__ = ["HandFit", "hand_rig", "seen_labels", "hand_observations", "fit_shape", "fit_sequence", "fit_hands"]


@dataclass(frozen=True, eq=False)
class HandFit:
    """Stage II result for one hand.

    rot (T, 3), pose (T, 45): axis-angle radians relative to the model's pose_mean; trans (T, 3) metres
    shape (S,); joints (T, 21, 3) metres (MANO order, fingertips thumb..pinky appended)
    valid (T,) bool; fitting_err (T,) metres, mean distance of the seen markers to the fitted ones
    n_seen (T,) int; residual (T, M, 3) metres fitted minus observed (NaN unseen / invalid)
    bridged (T,) bool or None: frames with too few markers estimated by the sequence (not valid; their rot,
    pose, trans and joints are given); uncertainty_mm (T,) or None: their uncertainty, mm (NaN elsewhere)
    """

    side: str
    rot: np.ndarray
    pose: np.ndarray
    trans: np.ndarray
    shape: np.ndarray
    joints: np.ndarray
    valid: np.ndarray
    fitting_err: np.ndarray
    n_seen: np.ndarray
    residual: np.ndarray
    bridged: np.ndarray | None = None
    uncertainty_mm: np.ndarray | None = None

    @property
    def marker_rms(self) -> float:
        """metres, root mean square of every seen marker's distance to its fitted position (valid frames)."""
        return marker_rms(self.residual[self.valid])

    def to_arctic(self) -> dict:
        """ARCTIC mano.npy entry: rot, pose, trans (float32), shape (10,), fitting_err (T,) in MILLIMETRES.

        ARCTIC's own files hold fitting_err in millimetres (their values are 2-3, a MoSh marker error of
        2-3 mm; as metres they would be impossible), so the edge converts: metres everywhere else."""
        return {"rot": self.rot.astype(np.float32), "pose": self.pose.astype(np.float32),
                "trans": self.trans.astype(np.float32), "shape": self.shape.astype(np.float32),
                "fitting_err": self.fitting_err.astype(np.float64) * 1e3}


def hand_rig(model: LBSModel, markers: dict, side: str, *, shape=None, offsets=None) -> MarkerRig:
    """Rig of one side from a layout {label: {"side", "vertex", "offset"}}; shape / fitted offsets
    ({label: (3,)}) from a subject's stage I when given. On the solver's compiled path (MarkerRig.compiled):
    the same answer, and a model with pose correctives (MANO's) keeps the numpy one."""
    if side not in SIDES:
        raise LayoutError(f"hand side must be 'left' or 'right', got {side!r}")
    return replace(make_rig(model, markers, side, shape=shape, offsets=offsets), compiled=True)


hand_observations = observations   # (T, M, 3) the rig's columns of a stream (articap.solvers.rig_fit)


def fit_shape(rig: MarkerRig, captures: list[np.ndarray], cfg: FitConfig = FitConfig(),
              shape_cfg: ShapeConfig = ShapeConfig(), rates=None) -> tuple[MarkerRig, dict]:
    """Stage I: shape and marker offsets from shape_cfg.n_frames well-seen frames spread over one or
    more captures (each (T_i, M, 3) in rig order), jointly with those frames' poses. rates: the captures'
    frame rates (Hz, or one for all): their samples are denoised first (articap.solvers.stage_one.denoise).

    returns the fitted rig and {"frames": [(capture index, frame)], "rms": metres, "iterations"}
    """
    what = f"{rig.model.side} hand (model {rig.model.name})" if rig.model.side else f"model {rig.model.name}"
    return fit_stage_one(rig, captures, what, cfg, shape_cfg, rates)


def fit_sequence(rig: MarkerRig, obs: np.ndarray, cfg: FitConfig = FitConfig(), side: str | None = None) -> HandFit:
    """Stage II on one hand's observations (T, M, 3) -> HandFit (joints by the model's forward pass)."""
    res = track(rig, obs, cfg)
    return _hand_fit(rig, res, side or rig.model.side or "right")


def _hand_fit(rig: MarkerRig, res: TrackResult, side: str) -> HandFit:
    full, trans, joints = solved_pose(rig.model, res, rig.shape)
    return HandFit(side, full[:, :3], full[:, 3:], trans, rig.shape.copy(), joints, res.valid.copy(),
                   res.fitting_err, res.n_seen, res.residual, res.bridged, res.uncertainty_mm)


def fit_hands(models: dict, markers: dict, stream: MarkerStream, *, fitted: dict | None = None,
              cfg: FitConfig = FitConfig(), shape_cfg: ShapeConfig = ShapeConfig()):
    """Both stages for every side of the layout present in the capture.

    models  : {side: LBSModel}; markers : layout {label: {"side", "vertex", "offset"}}
    fitted  : {side: {"shape": (S,), "offsets": {label: (3,)}}} from an earlier stage I, or None
    returns ({side: HandFit}, {side: fitted MarkerRig}, {side: stage I info or None})
    A side none of whose labels is ever seen in the capture is skipped; LayoutError when no side is seen.
    """
    fitted = fitted or {}
    fits, rigs, infos = {}, {}, {}
    labels = seen_labels(stream)
    for side in SIDES:
        own = [lab for lab, m in markers.items() if m.get("side") == side]
        if not own or side not in models:
            continue
        present = [lab for lab in own if lab in labels]
        if not present:
            continue
        prev = fitted.get(side) or {}
        rig = hand_rig(models[side], markers, side, shape=prev.get("shape"), offsets=prev.get("offsets"))
        obs = hand_observations(stream, rig)
        info = None
        if prev.get("shape") is None:
            rig, info = fit_shape(rig, [obs], cfg, shape_cfg, rates=stream.rate)
        fits[side] = fit_sequence(rig, obs, cfg, side)
        rigs[side], infos[side] = rig, info
    if not fits:
        src = stream.meta.get("source", "capture")
        some = sorted(markers)[:4]
        raise LayoutError(f"{src}: none of the subject's hand markers ({', '.join(some)}, ...) is in the capture")
    return fits, rigs, infos
