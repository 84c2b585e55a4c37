"""Simulated whole-body captures with ground truth, for any LBS body: a sampled shape, a reach-and-hold
motion (smooth joint trajectories), markers from a layout with noise, occlusion gaps, placement jitter and
soft-tissue-like motion of each marker over its segment. A body that follows simulated hands (reaching
for and holding an object) is articap.sim.reach's.

Everything random is drawn from the Generator passed in: a seed gives the same capture twice. Metres,
radians, frames first. The truth holds what a solved-sequence folder's body.npz holds (`body_npz`).
"""
from __future__ import annotations

import numpy as np

from articap.capture.stream import MarkerStream
from articap.errors import MarkerDataError

from .hands import _gaps, _true_markers

__all__ = ["BODY_LAYOUT", "body_model", "segment_layout", "reach_hold_motion", "simulate_body", "body_npz"]


#: the simulated subjects' body marker layout (a shipped layout of articap.solvers.body_landmarks)
BODY_LAYOUT = "plugin-gait"


def body_model():
    """(model, layout) of the simulated subjects' bodies: the open body (articap.solvers.open_body) with the
    Vicon Plug-in Gait full-body markers (BODY_LAYOUT, 39)."""
    from articap.solvers.body_landmarks import open_layout
    from articap.solvers.open_body import open_body

    return open_body(), open_layout(BODY_LAYOUT)


def segment_layout(model, rng: np.random.Generator, *, per_joint: int = 3, min_vertices: int = 30,
                   offset: float = 0.0095, joints=None) -> dict:
    """A marker layout on any LBS body by skinning weights: `per_joint` markers on each segment with at least
    `min_vertices` vertices that follow it alone (weight >= 0.95; small finger bones are left out), the
    first drawn at random, the next ones each the farthest from those taken (non-collinear: the segment's
    twist is seen). joints : the joint ids to mark (None: every segment big enough).
    returns {"<joint>_<k>": {"vertex", "offset" (metres along the rest normal)}}"""
    from articap.solvers.body_fit import joint_names

    names = joint_names(model)
    W = np.asarray(model.weights)
    out = {}
    for j in range(model.n_joints) if joints is None else joints:
        own = np.flatnonzero(W[:, j] >= 0.95)
        if len(own) < min_vertices:
            continue
        pick = [int(rng.choice(own))]
        for _ in range(per_joint - 1):
            d = np.min(np.linalg.norm(model.v_template[own][:, None] - model.v_template[pick][None], axis=-1), axis=1)
            pick.append(int(own[np.argmax(d)]))
        out.update({f"{names[j]}_{k}": {"vertex": v, "offset": offset} for k, v in enumerate(pick)})
    return out


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def reach_hold_motion(model, n_frames: int, rate: float, rng: np.random.Generator, *,
                      amplitude: float | np.ndarray = 0.35, reach_s=(0.6, 1.2), hold_s=(0.3, 0.8),
                      still=(), stand=(0.0, 0.0, 0.0), wander: float = 0.05, turn: float = 0.5):
    """Reach-and-hold motion of any LBS body: from its rest pose it moves to a random pose (each joint
    N(0, amplitude_j) per axis, radians) in reach_s seconds, holds it for hold_s, reaches the next, ...;
    the moves are smoothstep blends (zero velocity at every key). The root turns about z by up to `turn`
    radians and tilts a little; the body wanders by `wander` metres about `stand`.

    amplitude : radians, one number or (J,) per joint (the root's is ignored); still : joint ids that stay
        at rest (pose 0), e.g. an unmarked body's legs
    returns pose (T, 3 J) axis-angle relative to the model's pose_mean, trans (T, 3) metres
    """
    T, J = int(n_frames), model.n_joints
    if T < 2 or not rate > 0:
        raise MarkerDataError(f"reach_hold_motion: need n_frames >= 2 and rate > 0, got {n_frames}, {rate}")
    amp = np.broadcast_to(np.asarray(amplitude, float), (J,)).copy()
    amp[0] = 0.0
    amp[list(still)] = 0.0
    t = np.arange(T) / rate
    keys_t, keys = [0.0], [np.zeros((J + 1, 3))]   # joints, then the translation
    while keys_t[-1] < t[-1]:
        pose = rng.normal(size=(J, 3)) * amp[:, None]
        pose[0] = [rng.normal(scale=0.05), rng.normal(scale=0.05), rng.uniform(-turn, turn)]
        move = np.concatenate([pose, [rng.uniform(-wander, wander, 3) * [1, 1, 0.2]]])
        reach = keys_t[-1] + rng.uniform(*reach_s)
        keys_t += [reach, reach + rng.uniform(*hold_s)]
        keys += [move, move]
    keys_t, keys = np.array(keys_t), np.array(keys)
    k = np.clip(np.searchsorted(keys_t, t, side="right") - 1, 0, len(keys_t) - 2)
    w = _smoothstep((t - keys_t[k]) / np.maximum(keys_t[k + 1] - keys_t[k], 1e-9))[:, None, None]
    x = keys[k] * (1 - w) + keys[k + 1] * w
    return x[:, :J].reshape(T, 3 * J), x[:, J] + np.asarray(stand, float)


def simulate_body(model, layout: dict, pose, shape, trans, rate: float, rng: np.random.Generator, *,
                  noise: float = 0.0005, gap_fraction: float = 0.05, offset_jitter: float = 0.0005,
                  soft_tissue: float = 0.0, soft_tissue_hz=(0.5, 2.0)) -> tuple[MarkerStream, dict]:
    """A marker capture of one body.

    model : LBSModel (side None); layout : {label: {"vertex", "offset" (metres along the rest normal)}}
    pose : (T, 3 J) axis-angle relative to pose_mean; shape : (S,); trans : (T, 3) metres
    noise : metres, std of isotropic Gaussian noise per coordinate
    gap_fraction : fraction of hidden samples, in runs (articap.sim.hands' gaps)
    offset_jitter : metres, std of the true marker placement around the layout's offset (per axis, fixed)
    soft_tissue : metres, amplitude of each marker's slow sliding over its segment in the rest frame
        (a sine per axis at a frequency drawn from soft_tissue_hz, skin moving over bone); 0: rigid markers
    returns the MarkerStream (labels in layout order) and truth {"pose" (T, 3 J), "trans", "shape",
      "joints" (T, J + K, 3), "offsets" {label: (3,) rest-frame placement}, "markers" (T, M, 3) noise-free,
      "labels", "hidden" (T, M) bool}
    """
    from articap.solvers.marker_rig import rest_normals

    labels = list(layout)
    pose, trans = np.asarray(pose, float), np.asarray(trans, float)
    T, M = len(pose), len(labels)
    vertex = np.array([int(layout[lab]["vertex"]) for lab in labels], np.intp)
    dist = np.array([float(layout[lab].get("offset", 0.0)) for lab in labels])
    off = dist[:, None] * rest_normals(model, vertex) + rng.normal(scale=offset_jitter, size=(M, 3))
    moving = np.broadcast_to(off, (T, M, 3))
    if soft_tissue > 0:
        t = np.arange(T) / rate
        freq = rng.uniform(*soft_tissue_hz, size=(M, 3))
        phase = rng.uniform(0, 2 * np.pi, size=(M, 3))
        moving = off + soft_tissue * np.sin(2 * np.pi * freq * t[:, None, None] + phase)
    markers, joints = _true_markers(model, vertex, moving, pose, shape, trans)
    pos = markers + rng.normal(scale=noise, size=markers.shape)
    hidden = _gaps(T, np.full(M, gap_fraction), rate, rng)
    pos[hidden] = np.nan
    stream = MarkerStream(pos, ~hidden, tuple(labels), rate, meta={"source": f"simulated body ({model.name})"})
    truth = {"pose": pose, "trans": trans, "shape": np.asarray(shape, float), "joints": joints,
             "offsets": dict(zip(labels, off)), "markers": markers, "labels": labels, "hidden": hidden}
    return stream, truth


def body_npz(model, truth: dict) -> dict:
    """The truth as body.npz's arrays (articap.pipelines.files.body_file): every frame valid, fitting_err 0."""
    from articap.solvers.body_fit import joint_names

    T = len(truth["pose"])
    return {"body_pose": truth["pose"], "body_trans": truth["trans"], "body_shape": truth["shape"],
            "body_joints": truth["joints"], "body_valid": np.ones(T, bool), "body_fitting_err": np.zeros(T),
            "body_model": np.array(model.name), "body_joint_names": np.array(joint_names(model), dtype=str)}
