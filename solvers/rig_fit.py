"""The steps every marker-rig fit shares (hands and bodies): a rig's columns from a MarkerStream, stage I
on frames chosen from one or more captures, and a stage II result turned into the model's pose numbers
and joints.

Pure functions of arrays (no files). articap.solvers.hand_fit and articap.solvers.body_fit add what is
their own (sides, the MANO joints, the markerless sub-trees of a body).
"""
from __future__ import annotations

import numpy as np

from articap.capture.stream import MarkerStream
from articap.errors import LayoutError
from articap.geometry.rotations import matrix_to_axis_angle

from .lbs import LBSModel, forward
from .marker_rig import MarkerRig
from .marker_solve import FitConfig
from .stage_one import ShapeConfig, denoise, fit_rig, select_frames
from .tracking import TrackResult

POSE_PIECE = 1024   # frames whose rotations and joints are computed at once (bounded memory)


def seen_labels(stream: MarkerStream) -> set:
    """Labels seen in at least one frame (a label recorded but never seen counts as absent)."""
    seen = np.isfinite(stream.positions).all(-1).any(0)
    return {lab for lab, ok in zip(stream.labels, seen) if ok}


def marker_rms(residual: np.ndarray) -> float:
    """metres, root mean square of the seen markers' distances to their fitted positions; residual (T, M, 3)
    metres, NaN where unseen or the frame is invalid (NaN when nothing is left)."""
    d2 = (np.asarray(residual) ** 2).sum(-1)
    return float(np.sqrt(np.nanmean(d2))) if np.isfinite(d2).any() else float("nan")


def observations(stream: MarkerStream, rig: MarkerRig) -> np.ndarray:
    """(T, M, 3) positions of the rig's markers in rig order, NaN columns for labels the capture lacks."""
    where = {lab: i for i, lab in enumerate(stream.labels)}
    obs = np.full((stream.n_frames, rig.n_markers, 3), np.nan)
    for i, lab in enumerate(rig.labels):
        if lab in where:
            obs[:, i] = stream.positions[:, where[lab]]
    return obs


def fit_stage_one(rig: MarkerRig, captures: list[np.ndarray], what: str, cfg: FitConfig = FitConfig(),
                  shape_cfg: ShapeConfig = ShapeConfig(), rates=None) -> tuple[MarkerRig, dict]:
    """Stage I: shape and marker offsets from shape_cfg.n_frames well-seen frames spread over one or more
    captures (each (T_i, M, 3) in rig order), jointly with those frames' poses. A frame counts when it sees
    half of the markers the captures ever see (not only complete frames: a marker never recorded cannot
    count against one), and frames are added until every seen marker is in shape_cfg.cover of them.

    what : how errors name the rig ("right hand (model open)", "body (model open)")
    rates : each capture's frame rate (Hz; a number for all): the frames are chosen from and fitted to its
            denoised samples (stage_one.denoise), unless that leaves fewer than shape_cfg.min_frames
    returns the fitted rig and {"frames": [(capture index, frame)], "rms": metres, "iterations"}
    """
    obs = np.concatenate([np.asarray(c, float) for c in captures], axis=0)
    owner = np.concatenate([np.full(len(c), i) for i, c in enumerate(captures)])
    frame = np.concatenate([np.arange(len(c)) for c in captures])
    seen = np.isfinite(obs).all(-1)
    n_have = int(seen.any(0).sum())
    need = max(cfg.min_markers, n_have // 2)
    idx = select_frames(obs, shape_cfg.n_frames, need, cover=shape_cfg.cover)
    if rates is not None and shape_cfg.smooth_seconds > 0 and len(idx):
        rates = np.broadcast_to(np.asarray(rates, float), (len(captures),))
        smooth = np.concatenate([denoise(c, 2 * int(round(shape_cfg.smooth_seconds * r / 2)) + 1)
                                 for c, r in zip(captures, rates)], axis=0)
        chosen = select_frames(smooth, shape_cfg.n_frames, need, cover=shape_cfg.cover)
        # a short capture loses its ends to the window: its raw samples when that leaves too few frames
        if len(chosen) >= min(shape_cfg.min_frames, len(idx)):
            obs, idx = smooth, chosen
    if len(idx) == 0:
        if n_have < cfg.min_markers:
            raise LayoutError(f"stage I: only {n_have} of the {rig.n_markers} markers of the {what} are ever "
                              f"seen, {cfg.min_markers} are needed")
        raise LayoutError(f"stage I: no frame sees {need} or more of the {rig.n_markers} markers of the {what} "
                          f"(most seen in one frame: {int(seen.sum(1).max(initial=0))})")
    fitted, info = fit_rig(rig, obs[idx], cfg, shape_cfg)
    return fitted, dict(info, frames=[(int(owner[i]), int(frame[i])) for i in idx])


def solved_pose(model: LBSModel, res: TrackResult, shape: np.ndarray, keep: np.ndarray | None = None):
    """A stage II result as the model's numbers: pose (T, 3 J) axis-angle relative to the model's pose_mean,
    trans (T, 3) metres, joints (T, J + K, 3) metres by the model's forward pass (tips appended); NaN where
    the frame has no answer (neither valid nor bridged).

    keep : (J_r,) int, the model joints res.R holds (a rig on a sub-tree, articap.solvers.body_fit); the
           others stay at the model's mean pose (pose 0). None: res.R holds every joint.
    """
    T, J = len(res.valid), model.n_joints
    keep = np.arange(J) if keep is None else np.asarray(keep, np.intp)
    cols = (3 * keep[:, None] + np.arange(3)).ravel()
    full = np.full((T, 3 * J), np.nan)
    joints = np.full((T, J + len(model.tip_vertices), 3), np.nan)
    trans = np.full((T, 3), np.nan)
    ok = np.flatnonzero(res.solved)
    for a in range(0, len(ok), POSE_PIECE):   # a piece of frames at a time: (n, J, 4, 4) transforms and the rest
        i = ok[a:a + POSE_PIECE]
        p = np.zeros((len(i), 3 * J))
        p[:, cols] = matrix_to_axis_angle(res.R[i]).reshape(len(i), -1) - model.pose_mean[cols]
        full[i] = p
        trans[i] = res.t[i]
        joints[i] = forward(model, p, shape, trans[i], vertex_ids=[]).joints   # no mesh: joints only
    return full, trans, joints
