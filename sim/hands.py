"""Simulated hand captures with ground truth: markers on skinned hand models, noise, occlusion gaps,
finger dropouts and swapped labels.

Poses come from a procedural grasp-and-release motion or from real ARCTIC MANO sequences
(`arctic_hand_poses`), optionally resampled to a mocap rate (`resample_hand_poses`).
Everything random is drawn from the Generator passed in: a seed gives the same capture twice.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from articap.capture.layout import SIDES
from articap.capture.stream import MarkerStream
from articap.errors import ArticapError, LayoutError, MarkerDataError

# MANO joint order: 1-3 index, 4-6 middle, 7-9 pinky, 10-12 ring, 13-15 thumb
FINGERS = ("index", "middle", "pinky", "ring", "thumb")


def joint_finger(joint: int) -> str | None:
    """Finger of a MANO joint index (None for the wrist)."""
    return None if joint == 0 else FINGERS[(joint - 1) // 3]


def marker_fingers(models: dict, layout: dict) -> dict:
    """{label: finger name or None (palm/dorsum)} from the dominant skinning joint of each marker's vertex."""
    out = {}
    for lab, m in layout.items():
        model = models[m["side"]]
        j = int(np.argmax(model.weights[int(m["vertex"])]))
        out[lab] = joint_finger(j) if model.n_joints == 16 else (None if j == 0 else f"joint{j}")
    return out


# ----------------------------------------------------------------------------- poses
def grasp_release_motion(n_frames: int, rate: float, rng: np.random.Generator, *, side: str = "right",
                         period: tuple[float, float] = (1.5, 3.0)) -> tuple[np.ndarray, np.ndarray]:
    """Procedural grasp-and-release cycles for a MANO-convention hand.

    Fingers flex about the local z axis (negative for the right hand, positive for the left, as
    MANO), each with its own amplitude and a small phase lag; the thumb flexes and opposes by less;
    the wrist turns slowly and the hand wanders by a few centimetres.
    returns pose (T, 48) axis-angle radians (global orientation first), trans (T, 3) metres
    """
    T = int(n_frames)
    t = np.arange(T) / float(rate)
    sign = -1.0 if side == "right" else 1.0
    per = rng.uniform(*period)
    phase0 = rng.uniform(0, 2 * np.pi)
    pose = np.zeros((T, 16, 3))
    for f in range(5):
        lag = rng.uniform(0.0, 0.4)
        amp = rng.uniform(0.6, 1.0)
        c = 0.5 - 0.5 * np.cos(2 * np.pi * t / per + phase0 - lag)  # 0 open .. 1 closed
        spread = 0.12 * (f - 1.5) * (1.0 - c) * rng.uniform(0.5, 1.0)  # abduction when open
        joints = [1 + 3 * f + k for k in range(3)]
        if FINGERS[f] == "thumb":
            pose[:, joints[0]] = np.outer(amp * 0.5 * c, [0.3, -0.5 * sign, 0.6 * sign])
            pose[:, joints[1]] = np.outer(amp * 0.6 * c, [0.0, 0.2, 1.0 * sign])
            pose[:, joints[2]] = np.outer(amp * 0.7 * c, [0.0, 0.0, 1.0 * sign])
        else:
            for k, scale in enumerate((1.1, 1.4, 0.9)):
                pose[:, joints[k], 2] = sign * amp * scale * c
            pose[:, joints[0], 1] = spread
    w = 2 * np.pi / rng.uniform(3.0, 6.0, size=3)
    ph = rng.uniform(0, 2 * np.pi, size=3)
    pose[:, 0] = rng.normal(scale=0.3, size=3) + 0.4 * np.sin(np.outer(t, w) + ph)
    trans = 0.03 * np.sin(np.outer(t, w[::-1]) + ph) + np.array([0.25 * (1 if side == "right" else -1), 0.0, 1.0])
    return pose.reshape(T, 48), trans


def arctic_hand_poses(path: str | Path) -> dict:
    """Read an ARCTIC `<seq>.mano.npy` (pickled dict, keys left/right, 30 Hz).

    returns {side: {"pose": (T, 48) global orientation then 15 joints, axis-angle radians,
                    "trans": (T, 3) metres, "shape": (10,), "rate": 30.0}}
    """
    from articap.capture.formats.arctic import load_pickled_npy  # restricted unpickler: a hostile .npy cannot run code

    path = Path(path)
    try:
        d = load_pickled_npy(path)
    except ArticapError as e:  # damaged / not a pickle: the caller asked for hand poses
        raise MarkerDataError(str(e)) from None
    if not isinstance(d, dict):
        raise MarkerDataError(f"{path}: not an ARCTIC mano.npy (a pickled dict with left/right), "
                              f"found {type(d).__name__}")
    out = {}
    for side in SIDES:
        if side not in d:
            continue
        h = d[side]
        try:
            rot = np.asarray(h["rot"], float).reshape(-1, 3)
            pose = np.asarray(h["pose"], float).reshape(len(rot), 45)
            trans = np.asarray(h["trans"], float).reshape(len(rot), 3)
            shape = np.asarray(h["shape"], float).reshape(-1)
        except (KeyError, ValueError) as e:
            raise MarkerDataError(f"{path}: {side} hand lacks rot/pose/trans/shape of consistent length ({e})") from None
        out[side] = {"pose": np.concatenate([rot, pose], 1), "trans": trans, "shape": shape, "rate": 30.0}
    if not out:
        raise MarkerDataError(f"{path}: no left or right hand in this mano.npy")
    return out


def resample_hand_poses(pose: np.ndarray, trans: np.ndarray, rate: float, new_rate: float):
    """Smoothly resample joint rotations (cubic rotation splines) and translations (cubic splines).

    pose : (T, 3 J) axis-angle; trans : (T, 3) metres -> pose (T', 3 J), trans (T', 3) covering the
    same time span at new_rate.
    """
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, RotationSpline

    pose = np.asarray(pose, float)
    T, J = pose.shape[0], pose.shape[1] // 3
    t = np.arange(T) / rate
    tn = np.arange(int(np.floor(t[-1] * new_rate)) + 1) / new_rate
    out = np.empty((len(tn), J, 3))
    for j in range(J):
        out[:, j] = RotationSpline(t, Rotation.from_rotvec(pose[:, 3 * j:3 * j + 3]))(tn).as_rotvec()
    return out.reshape(len(tn), 3 * J), CubicSpline(t, np.asarray(trans, float), axis=0)(tn)


# ----------------------------------------------------------------------------- markers
def _true_markers(model, vertex: np.ndarray, offsets: np.ndarray, pose, shape, trans):
    """Markers as extra vertices: the posed vertex plus its rest-frame offset ((M, 3), or (T, M, 3) when it
    moves over the skin) turned by the vertex's blended skinning rotation. Uses articap.solvers.lbs.forward
    only, independent of the fitter's kinematics."""
    from articap.solvers.lbs import forward

    out = forward(model, pose, shape, trans, vertex_ids=vertex)   # the marked vertices only, not the mesh
    WR = np.einsum("mj,tjab->tmab", model.weights[vertex], out.transforms[:, :, :3, :3])
    offsets = np.asarray(offsets, float)
    turned = np.einsum("tmab,mb->tma", WR, offsets) if offsets.ndim == 2 else np.einsum("tmab,tmb->tma", WR, offsets)
    return out.vertices + turned, out.joints


def _gaps(T: int, fractions: np.ndarray, rate: float, rng, mean_gap_s: float = 0.15) -> np.ndarray:
    """(T, M) bool True where hidden: runs of geometric length (mean mean_gap_s) until each marker
    reaches its fraction."""
    hidden = np.zeros((T, len(fractions)), bool)
    mean_len = max(mean_gap_s * rate, 1.0)
    for m, f in enumerate(fractions):
        want = int(round(min(f, 0.95) * T))
        while hidden[:, m].sum() < want:
            n = int(rng.geometric(1.0 / mean_len))
            s = int(rng.integers(0, T))
            hidden[s:s + n, m] = True
    return hidden


def simulate_hands(models: dict, layout: dict, pose: dict, shape: dict, trans: dict, rate: float,
                   rng: np.random.Generator, *, noise: float = 0.0003, gap_fraction: float = 0.1,
                   finger_dropout: tuple | None = None, swaps: int = 0, offset_jitter: float = 0.0005,
                   finger_gap_factor: float = 2.0) -> tuple[MarkerStream, dict]:
    """Simulate a marker capture of one or two hands.

    models : {side: LBSModel}; layout : {label: {"side", "vertex", "offset" (metres along the rest normal)}}
    pose   : {side: (T, 48) axis-angle}; shape : {side: (S,)}; trans : {side: (T, 3) metres}
    noise  : metres, std of isotropic Gaussian noise per coordinate
    gap_fraction : mean fraction of hidden samples; finger markers are hidden finger_gap_factor times
        as often as palm/dorsum markers (fingers occlude each other)
    finger_dropout : (side, finger, start_s, duration_s): every marker of that finger hidden then
    swaps  : number of label pairs (same hand, different fingers) swapped over a third of the capture
    offset_jitter : metres, std of the true marker placement around the layout's offset (per axis)
    returns the MarkerStream (labels in layout order) and truth
      {side: {"joints" (T, 21, 3), "pose" (T, 48), "shape" (S,), "trans" (T, 3),
              "offsets" {label: (3,) rest-frame offset, metres}, "markers" (T, M_side, 3) noise-free}}
      plus truth["swaps"] = [(label_a, label_b, start, stop)] and truth["hidden"] (T, M) bool
    """
    from articap.solvers.marker_rig import rest_normals

    labels = list(layout)
    sides = [s for s in SIDES if s in pose]
    for lab in labels:
        if layout[lab]["side"] not in models:
            raise LayoutError(f"marker {lab}: side {layout[lab]['side']!r} has no model")
    T = len(next(iter(pose.values())))
    pos = np.full((T, len(labels), 3), np.nan)
    truth: dict = {}
    col = {lab: i for i, lab in enumerate(labels)}
    for side in sides:
        model = models[side]
        labs = [lab for lab in labels if layout[lab]["side"] == side]
        if not labs:
            continue
        vertex = np.array([int(layout[lab]["vertex"]) for lab in labs])
        dist = np.array([float(layout[lab].get("offset", 0.0)) for lab in labs])
        off = dist[:, None] * rest_normals(model, vertex) + rng.normal(scale=offset_jitter, size=(len(labs), 3))
        mk, joints = _true_markers(model, vertex, off, pose[side], shape[side], trans[side])
        pos[:, [col[lab] for lab in labs]] = mk
        truth[side] = {"joints": joints, "pose": np.asarray(pose[side], float), "shape": np.asarray(shape[side], float),
                       "trans": np.asarray(trans[side], float), "offsets": dict(zip(labs, off)), "markers": mk,
                       "labels": labs}
    present = np.isfinite(pos).all(-1).all(0)
    labels = [lab for lab, ok in zip(labels, present) if ok]  # markers of hands not simulated are dropped
    pos = pos[:, present]
    pos = pos + rng.normal(scale=noise, size=pos.shape)
    finger = marker_fingers(models, {lab: layout[lab] for lab in labels})
    factor = np.array([finger_gap_factor if finger[lab] else 1.0 for lab in labels])
    fractions = gap_fraction * factor / factor.mean() if len(labels) else factor
    hidden = _gaps(T, fractions, rate, rng)
    if finger_dropout is not None:
        side, name, start, dur = finger_dropout
        rows = slice(int(round(start * rate)), int(round((start + dur) * rate)))
        cols = [i for i, lab in enumerate(labels) if layout[lab]["side"] == side and finger[lab] == name]
        if not cols:
            raise LayoutError(f"finger dropout: no markers on the {side} {name}")
        hidden[rows, cols] = True
    truth["swaps"] = []
    for _ in range(int(swaps)):
        side = sides[int(rng.integers(len(sides)))]
        cand = [i for i, lab in enumerate(labels) if layout[lab]["side"] == side and finger[lab]]
        a = int(rng.choice(cand))
        cand_b = [i for i in cand if finger[labels[i]] != finger[labels[a]]]
        b = int(rng.choice(cand_b))
        s = int(rng.integers(0, max(T - T // 3, 1)))
        e = s + max(T // 3, 1)
        pos[s:e, [a, b]] = pos[s:e, [b, a]]
        hidden[s:e, [a, b]] = hidden[s:e, [b, a]]
        truth["swaps"].append((labels[a], labels[b], s, e))
    pos[hidden] = np.nan
    truth["hidden"] = hidden
    stream = MarkerStream(pos, ~hidden, tuple(labels), rate, meta={"source": "simulated hands"})
    return stream, truth
