"""Simulated two-hand interaction sequences with exact ground truth: both hands and the object in ONE
marker capture, and the truth a solved-sequence folder needs.

Two sources of motion:
* `simulate_interaction`: procedural. One hand holds the base, the other the moving part (sim/grasps.py
  places them and flexes the fingers until they touch, a few mm in or out); phases approach (from
  `approach_distance` away along the face normal, fingers open) -> grasp (fingers close) -> articulate
  (the base moves, the part opens and closes, each hand rigidly attached to its part) -> release ->
  retreat.
* `replay_arctic`: ARCTIC's released object and MANO motions (`<seq>.object.npy`, `<seq>.mano.npy`)
  driving ARCTIC's part meshes and the open hand (flat_hand_mean=False, as ARCTIC posed MANO), with
  markers placed on those meshes (sim/objects.place_markers).

Pure: no files are written (articap.pipelines.demo.truth writes the truth folder). The only
randomness is the Generator passed in. Metres, radians, frames first.

Truth dict (both sources):
  name, rate, first_frame (the stream's: 1), frames (T), source
  object : ArticulatedObject with its exact axis (object.json's "axis") ; axis_point (3,), axis_direction (3,) canonical frame
  object_npz : {arti (T,), rot (T, 3), trans (T, 3) m, valid (T,), residual_mm (T,) zeros}
  hands_npz : {<side>_rot (T, 3), _pose (T, 45) relative to the model's pose_mean, _trans (T, 3),
               _shape (10,), _joints (T, 21, 3), _valid (T,), _fitting_err (T,)} per side
  models : {side: LBSModel} (open hand, flat_hand_mean=False) ; hand_model : "open"
  layout : the subject's marker layout {label: {"side", "vertex", "offset"}} (default_hand_layout)
  labels (M,), markers (T, M, 3) noiseless, visible (T, M) : the stream's columns, object first
  procedural only: phase (T,) int8 into PHASES, grasps {side: Grasp}, holds {side: part}
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from articap.capture.layout import SIDES
from articap.capture.stream import MarkerStream
from articap.errors import ArticapError, MarkerDataError
from articap.geometry.rotations import axis_angle_to_matrix

from .captures import _piecewise, random_motion, simulate_object_capture
from .grasps import OPEN_FLEX, grasp_hand_pose, plan_grasp
from .hands import arctic_hand_poses, resample_hand_poses, simulate_hands
from .objects import SimObject, place_markers

__all__ = ["PHASES", "part_poses", "hand_models", "simulate_interaction", "arctic_object",
           "read_arctic_object", "replay_arctic"]

PHASES = ("approach", "grasp", "articulate", "release", "retreat")
DEFAULT_PHASE_FRACTIONS = (0.2, 0.1, 0.4, 0.1, 0.2)
ARCTIC_RATE = 30.0
ARCTIC_AXIS = (np.zeros(3), np.array([0.0, 0.0, -1.0]))  # ARCTIC's canonical axis (spec: object posing)


def part_poses(arti, rot, trans, axis_point, axis_direction) -> dict:
    """Canonical -> world pose of each part per frame: {"base": (R (T,3,3), t (T,3)), "moving": (R, t)}.

    The moving part turns by arti about (axis_point, axis_direction) in the canonical frame first, so
    posed moving vertices are v @ R.T + t with the articulation included (contact.PartTrack's R, t)."""
    from articap.solvers.objects import moving_part_pose

    Rb = axis_angle_to_matrix(np.asarray(rot, dtype=np.float64))
    tb = np.asarray(trans, dtype=np.float64)
    return {"base": (Rb, tb), "moving": moving_part_pose(Rb, tb, arti, axis_point, axis_direction)}


def hand_models(sides=SIDES) -> dict:
    """The open hand per side with flat_hand_mean=False: ARCTIC's convention, and the demo subject's."""
    from articap.solvers.hand_models import load_hand_model

    return {s: load_hand_model("open", s, flat_hand_mean=False) for s in sides}


def _layout(models: dict) -> dict:
    from articap.solvers.hand_layout import default_hand_layout

    out = {}
    for s in SIDES:
        if s in models:
            out.update(default_hand_layout(models[s], s))
    return out


def _hands_npz(models, pose, shape, trans, valid, fitting_err) -> dict:
    from articap.solvers.lbs import forward

    out = {}
    for s in SIDES:
        if s not in pose:
            continue
        joints = forward(models[s], np.nan_to_num(pose[s]), shape[s], np.nan_to_num(trans[s]), vertex_ids=[]).joints
        joints[~valid[s]] = np.nan
        out.update({f"{s}_rot": pose[s][:, :3].copy(), f"{s}_pose": pose[s][:, 3:].copy(),
                    f"{s}_trans": np.asarray(trans[s], float).copy(), f"{s}_shape": np.asarray(shape[s], float),
                    f"{s}_joints": joints, f"{s}_valid": np.asarray(valid[s], bool).copy(),
                    f"{s}_fitting_err": np.asarray(fitting_err[s], float).copy()})
    return out


def _capture(obj, arti, rot, trans, axis, models, layout, pose, shape, htrans, rate, rng, *, noise,
             gap_fraction, hand_gap_fraction, name, obj_valid=None):
    """Object markers and both hands' markers measured, then joined into one stream (object first)."""
    obj_stream, obj_truth = simulate_object_capture(obj, arti, rot, trans, rate, rng, noise=noise,
                                                    gap_fraction=gap_fraction, axis_point=axis[0],
                                                    axis_direction=axis[1])
    filled = {s: np.nan_to_num(pose[s]) for s in pose}  # invalid replay frames: markers hidden below
    filled_t = {s: np.nan_to_num(htrans[s]) for s in htrans}
    hand_stream, hand_truth = simulate_hands(models, layout, filled, shape, filled_t, rate, rng, noise=noise,
                                             gap_fraction=hand_gap_fraction)
    labels = tuple(obj_stream.labels) + tuple(hand_stream.labels)
    pos = np.concatenate([obj_stream.positions, hand_stream.positions], axis=1)
    vis = np.concatenate([obj_stream.visible, hand_stream.visible], axis=1)
    hand_true = np.full(hand_stream.positions.shape, np.nan)
    for s in pose:
        if s in hand_truth:
            cols = [hand_stream.labels.index(lab) for lab in hand_truth[s]["labels"]]
            hand_true[:, cols] = hand_truth[s]["markers"]
            bad = ~np.isfinite(pose[s]).all(axis=1)
            vis[np.ix_(bad, [len(obj_stream.labels) + c for c in cols])] = False
    if obj_valid is not None:
        vis[~np.asarray(obj_valid, bool), :len(obj_stream.labels)] = False
    pos[~vis] = np.nan
    stream = MarkerStream(positions=pos, visible=vis, labels=labels, rate=rate,
                          meta={"source": f"synth:{name}", "writer": "articap.synth"})
    markers = np.concatenate([obj_truth["markers"], hand_true], axis=1)
    return stream, markers


def simulate_interaction(sim: SimObject, n_frames: int, rate: float, rng: np.random.Generator, *,
                         moving_hand: str | None = None, shapes: dict | None = None,
                         phase_fractions=DEFAULT_PHASE_FRACTIONS, approach_distance: float = 0.15,
                         motion: dict | None = None, noise: float = 0.0003, gap_fraction: float = 0.05,
                         hand_gap_fraction: float = 0.1, contact_target=(-0.0025, 0.002),
                         name: str | None = None):
    """Both hands grasp and articulate a procedural object; one capture of object and hand markers.

    sim : SimObject (sim.objects.procedural_objects) ; n_frames, rate (Hz) ; rng : the only randomness
    moving_hand : "left" | "right" holds the moving part (random when None), the other the base
    shapes : {side: (10,)} hand shape coefficients (random N(0, 0.5) when None)
    phase_fractions : shares of the capture for PHASES (normalised)
    approach_distance : m, how far along the face normal each hand starts and ends
    motion : keyword arguments for captures.random_motion (the base's motion while held)
    noise, gap_fraction (object markers), hand_gap_fraction : measurement effects
    contact_target : (lo, hi) m, the signed distance each digit is flexed to (negative = inside)
    -> (MarkerStream, truth) ; truth as the module docstring says.
    """
    T = int(n_frames)
    if T < 10 or not rate > 0:
        raise MarkerDataError(f"interaction: need n_frames >= 10 and rate > 0, got {n_frames}, {rate}")
    if sim.object.is_rigid:
        raise ArticapError(f"interaction: object {sim.name} is rigid; a moving part is needed")
    models = hand_models()
    if moving_hand is None:
        moving_hand = SIDES[int(rng.integers(2))]
    if moving_hand not in SIDES:
        raise ArticapError(f"interaction: moving_hand must be 'left' or 'right', got {moving_hand!r}")
    holds = {moving_hand: "moving", ("left" if moving_hand == "right" else "right"): "base"}
    shapes = {s: rng.normal(scale=0.5, size=10) for s in SIDES} if shapes is None else \
        {s: np.asarray(shapes[s], float) for s in SIDES}

    frac = np.asarray(phase_fractions, dtype=np.float64)
    if frac.shape != (5,) or np.any(frac <= 0):
        raise ArticapError(f"interaction: phase_fractions needs 5 positive shares, got {phase_fractions}")
    knots = np.concatenate([[0.0], np.cumsum(frac / frac.sum())]) * (T - 1)
    f = np.arange(T, dtype=np.float64)
    phase = np.clip(np.searchsorted(knots[1:-1], f, side="right"), 0, 4).astype(np.int8)
    a0, a1 = knots[2], knots[3]          # articulation window (both hands closed)
    held = np.flatnonzero((f >= a0) & (f <= a1))

    # object: still until held, then random base motion and an open / hold / close of the part
    lo, hi = np.asarray(sim.range, float)
    peak = lo + (hi - lo) * rng.uniform(0.5, 0.9)
    span = a1 - a0
    arti = _piecewise(f, np.array([a0, a0 + 0.4 * span, a0 + 0.6 * span, a1]), np.array([lo, peak, peak, lo]))
    m = dict(extent=0.08, tilt=np.radians(25.0), max_speed=0.3, max_angular_speed=np.radians(90.0))
    r_held, t_held = random_motion(len(held), rate, rng, **{**m, **(motion or {})})
    rot = np.empty((T, 3))
    trans = np.empty((T, 3))
    rot[held], trans[held] = r_held, t_held
    rot[: held[0]], trans[: held[0]] = r_held[0], t_held[0]
    rot[held[-1] + 1:], trans[held[-1] + 1:] = r_held[-1], t_held[-1]
    axis = (np.asarray(sim.axis_point, float), np.asarray(sim.axis_direction, float))
    poses = part_poses(arti, rot, trans, *axis)

    # hands: approach along the face normal with open fingers, close, ride the part, open, retreat
    closing = _piecewise(f, knots[[1, 2, 3, 4]], np.array([0.0, 1.0, 1.0, 0.0]))  # 0 open .. 1 grasped
    offset = approach_distance * (1.0 - _piecewise(f, knots[[0, 1, 4, 5]], np.array([0.0, 1.0, 1.0, 0.0])))
    meshes = sim.object.meshes
    pose, htrans, grasps = {}, {}, {}
    for s in SIDES:
        part = holds[s]
        other = meshes["base" if part == "moving" else "moving"]
        g = plan_grasp(models[s], shapes[s], s, meshes[part], part, rng, other=other, target=contact_target)
        flex = OPEN_FLEX + closing[:, None] * (g.flex - OPEN_FLEX)
        pose[s], htrans[s] = grasp_hand_pose(models[s], shapes[s], g, *poses[part], flex, offset)
        grasps[s] = g

    name = name or f"{sim.name}_interaction"
    layout = _layout(models)
    stream, markers = _capture(sim, arti, rot, trans, axis, models, layout, pose, shapes, htrans, rate, rng,
                               noise=noise, gap_fraction=gap_fraction, hand_gap_fraction=hand_gap_fraction,
                               name=name)
    valid = {s: np.ones(T, dtype=bool) for s in SIDES}
    truth = _truth(name, rate, T, f"procedural:{sim.name}", sim.object, axis, arti, rot, trans,
                   np.ones(T, dtype=bool), models, layout, pose, shapes, htrans, valid,
                   {s: np.zeros(T) for s in SIDES}, stream, markers)
    truth.update(phase=phase, grasps=grasps, holds=holds)
    return stream, truth


def _truth(name, rate, T, source, obj, axis, arti, rot, trans, obj_valid, models, layout, pose, shape, htrans,
           valid, fitting_err, stream, markers) -> dict:
    from dataclasses import replace

    obj = replace(obj, axis=(np.asarray(axis[0], float), np.asarray(axis[1], float)))  # known by construction
    return {
        "name": name, "rate": float(rate), "first_frame": stream.first_frame, "frames": int(T), "source": source,
        "object": obj, "axis_point": np.asarray(axis[0], float), "axis_direction": np.asarray(axis[1], float),
        "object_npz": {"arti": np.asarray(arti, float), "rot": np.asarray(rot, float),
                       "trans": np.asarray(trans, float), "valid": np.asarray(obj_valid, bool),
                       "residual_mm": np.zeros(T)},
        "hands_npz": _hands_npz(models, pose, shape, htrans, valid, fitting_err),
        "models": models, "hand_model": "open", "layout": layout,
        "labels": np.array(stream.labels), "markers": markers, "visible": stream.visible.copy(),
    }


# -- ARCTIC replay -----------------------------------------------------------------------------------

def arctic_object(object_dir, *, n_per_part: int = 5, seed: int = 2023) -> SimObject:
    """ARCTIC's part meshes (`bottom.obj` = base, `top.obj` = moving) with markers placed on them.

    The axis is ARCTIC's by construction: through the origin along -z. Markers come from a fixed seed
    and the object's name (a physical layout, independent of any capture's seed)."""
    import zlib

    import trimesh

    folder = Path(object_dir)
    meshes = {}
    for part, fname in (("base", "bottom.obj"), ("moving", "top.obj")):
        p = folder / fname
        if not p.is_file():
            raise ArticapError(f"{p}: no such ARCTIC part mesh")
        meshes[part] = trimesh.load(p, force="mesh", process=False)
    name = folder.name
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    obj = place_markers(name, meshes["base"], meshes["moving"], n_per_part, rng, axis_point=ARCTIC_AXIS[0],
                        axis_direction=ARCTIC_AXIS[1],
                        mesh_files={"base": "bottom.obj", "moving": "top.obj"})
    return SimObject(object=obj, axis_point=ARCTIC_AXIS[0].copy(), axis_direction=ARCTIC_AXIS[1].copy(),
                     range=np.array([0.0, np.pi]))


def read_arctic_object(path) -> np.ndarray:
    """`<seq>.object.npy` -> (T, 7) float64 rows [arti rad, axis-angle (3), trans (3) mm]."""
    path = Path(path)
    try:
        rows = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise MarkerDataError(f"{path}: not a readable ARCTIC object.npy ({e})") from None
    if rows.ndim != 2 or rows.shape[1] != 7:
        raise MarkerDataError(f"{path}: expected ARCTIC object rows of shape (T, 7), got {rows.shape}")
    return rows.astype(np.float64)


def _resample_series(x, rate, new_rate):
    from scipy.interpolate import CubicSpline

    t = np.arange(len(x)) / rate
    tn = np.arange(int(np.floor(t[-1] * new_rate)) + 1) / new_rate
    return CubicSpline(t, x, axis=0)(tn)


def replay_arctic(object_npy, mano_npy, object_dir, rng: np.random.Generator, *, frames=None,
                  rate: float = ARCTIC_RATE, n_per_part: int = 5, noise: float = 0.0003,
                  gap_fraction: float = 0.05, hand_gap_fraction: float = 0.1, name: str | None = None):
    """ARCTIC's object and hand motion replayed through simulated markers on its meshes and the open hand.

    object_npy, mano_npy : ARCTIC's `<seq>.object.npy` and `<seq>.mano.npy` (30 Hz)
    object_dir : folder with ARCTIC's top.obj / bottom.obj for that object
    frames : (start, stop) rows of the 30 Hz files to use (all when None)
    rate : Hz of the simulated capture; other than 30, motions are resampled with cubic (rotation) splines
    -> (MarkerStream, truth) as simulate_interaction (no phase or grasps); hands posed by the open hand
       with ARCTIC's MANO numbers as they are (pose relative to the mean hand, shape coefficients),
       fitting_err ARCTIC's own. Frames whose rows are not finite are invalid (markers hidden there).
    """
    from articap.capture.formats.arctic import load_pickled_npy

    sim = arctic_object(object_dir, n_per_part=n_per_part)
    rows = read_arctic_object(object_npy)
    hands = arctic_hand_poses(mano_npy)
    raw = load_pickled_npy(Path(mano_npy))
    sl = slice(None) if frames is None else slice(int(frames[0]), int(frames[1]))
    rows = rows[sl]
    T0 = len(rows)
    if T0 < 2:
        raise MarkerDataError(f"{object_npy}: {T0} frames selected by {frames}; need at least 2")
    for s, h in hands.items():
        if len(h["pose"]) != len(read_arctic_object(object_npy)):
            raise MarkerDataError(f"{mano_npy}: {s} hand has {len(h['pose'])} frames, the object "
                                  f"{len(read_arctic_object(object_npy))}")
    arti, rot, trans = rows[:, 0], rows[:, 1:4], rows[:, 4:7] / 1000.0
    obj_valid = np.isfinite(rows).all(axis=1)
    pose, htrans, shape, valid, err = {}, {}, {}, {}, {}
    for s, h in hands.items():
        pose[s], htrans[s], shape[s] = h["pose"][sl], h["trans"][sl], h["shape"]
        err[s] = np.asarray(raw[s].get("fitting_err", np.zeros(len(h["pose"]))), float).reshape(-1)[sl]
    if rate != ARCTIC_RATE:
        keep = obj_valid & np.all([np.isfinite(pose[s]).all(1) for s in pose], axis=0)
        if not keep.all():
            raise MarkerDataError(f"{object_npy}: resampling needs every frame finite; replay at 30 Hz")
        rot, trans = resample_hand_poses(rot, trans, ARCTIC_RATE, rate)
        arti = _resample_series(arti, ARCTIC_RATE, rate)
        for s in pose:
            pose[s], htrans[s] = resample_hand_poses(pose[s], htrans[s], ARCTIC_RATE, rate)
            err[s] = _resample_series(err[s], ARCTIC_RATE, rate)
        obj_valid = np.ones(len(arti), dtype=bool)
    T = len(arti)
    for s in pose:
        valid[s] = np.isfinite(pose[s]).all(axis=1) & np.isfinite(htrans[s]).all(axis=1)
    models = hand_models(tuple(pose))
    layout = _layout(models)
    name = name or Path(object_npy).name.removesuffix(".object.npy")
    stream, markers = _capture(sim, np.nan_to_num(arti), np.nan_to_num(rot), np.nan_to_num(trans), ARCTIC_AXIS,
                               models, layout, pose, shape, htrans, rate, rng, noise=noise,
                               gap_fraction=gap_fraction, hand_gap_fraction=hand_gap_fraction, name=name,
                               obj_valid=obj_valid)
    truth = _truth(name, rate, T, f"arctic:{name}", sim.object, ARCTIC_AXIS, arti, rot, trans, obj_valid,
                   models, layout, pose, shape, htrans, valid, err, stream, markers)
    return stream, truth
