"""Simulated captures of articulated objects with exact ground truth: the embedded default dataset.

Motion (smooth random base pose, articulation open/hold/close or calibration sweeps) -> noiseless
marker trajectories -> measurement effects (Gaussian noise, occlusion gaps, spikes, label swaps)
-> MarkerStream + truth dict; `simulate_dataset` makes the embedded default dataset in memory, and
articap.pipelines.demo.dataset writes it as files. Truth dicts are saved and loaded here (`save_truth`,
`load_truth`). Randomness comes only from the numpy Generator passed in.

Conventions: metres, radians, seconds; frames first; the base pose maps canonical to world,
x_world = R @ x_can + t, with rot stored as axis-angle (T, 3) and trans (T, 3) in metres.
"""
from __future__ import annotations

import numpy as np

from articap.capture.stream import MarkerStream
from articap.errors import ArticapError, MarkerDataError
from articap.geometry.rotations import axis_angle_to_matrix, rotate_about_axis
from articap.sim.objects import SimObject, procedural_objects
from articap.solvers.objects import ArticulatedObject

__all__ = [
    "random_motion", "articulation_profile", "calibration_profile",
    "pose_markers", "simulate_object_capture", "simulate_sequence", "simulate_calibration",
    "truth_arrays", "save_truth", "load_truth", "simulate_dataset",
]


# -- motion ----------------------------------------------------------------------------------------

def random_motion(n_frames: int, rate: float, rng: np.random.Generator, *,
                  centre=(0.0, 0.0, 0.9), extent: float = 0.15, tilt: float = np.radians(45.0),
                  max_speed: float = 0.5, max_angular_speed: float = np.radians(180.0),
                  key_interval: float = 0.6, heading: float | None = None):
    """Smooth random base motion of a hand-held object: cubic splines through random keyframes.

    n_frames : int ; rate : float, Hz ; rng : numpy Generator
    centre : (3,) metres, where the object hovers (a table height in a Vicon frame, z up)
    extent : metres, half-size of the box the translation keyframes are drawn from (half that in z)
    tilt : radians, typical rotation away from the start orientation at a keyframe
    max_speed : m/s and max_angular_speed : rad/s, hard bounds on the resulting motion
    key_interval : seconds between keyframes ; heading : radians about z at rest (random when None)
    -> rot (T, 3) axis-angle, radians ; trans (T, 3) metres. Starts and ends at rest.

    The speed bounds are met by shrinking the spline's deviations from the start pose, which scales
    velocities exactly (and bounds the angular velocity, as the exp-map Jacobian has norm <= 1).
    """
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation

    if n_frames < 1 or not rate > 0:
        raise MarkerDataError(f"random_motion: need n_frames >= 1 and rate > 0, got {n_frames}, {rate}")
    t = np.arange(n_frames) / rate
    duration = t[-1]
    yaw = rng.uniform(-np.pi, np.pi) if heading is None else float(heading)
    n_keys = max(2, int(np.ceil(duration / key_interval)) + 1)
    tk = np.linspace(0.0, max(duration, 1e-9), n_keys)
    keys_t = rng.uniform(-1, 1, (n_keys, 3)) * np.array([extent, extent, extent / 2])
    keys_r = rng.normal(scale=tilt / np.sqrt(3), size=(n_keys, 3))
    keys_t[0] = keys_r[0] = 0.0  # deviations from the start pose
    R0 = Rotation.from_rotvec([0.0, 0.0, yaw])
    if n_frames == 1:
        return R0.as_rotvec()[None], np.asarray(centre, float)[None]
    spl_t = CubicSpline(tk, keys_t, bc_type="clamped")
    spl_r = CubicSpline(tk, keys_r, bc_type="clamped")
    dev_t, dev_r = spl_t(t), spl_r(t)
    v_t = np.linalg.norm(spl_t(t, 1), axis=1).max()
    v_r = np.linalg.norm(spl_r(t, 1), axis=1).max()
    dev_t *= min(1.0, max_speed / max(v_t, 1e-12))
    dev_r *= min(1.0, max_angular_speed / max(v_r, 1e-12))
    rot = (R0 * Rotation.from_rotvec(dev_r)).as_rotvec()
    trans = np.asarray(centre, float) + dev_t
    return rot, trans


def _ramp(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk step 0 -> 1 on u in [0, 1] (zero velocity and acceleration at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


def _piecewise(t: np.ndarray, knots: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Minimum-jerk moves between (knot, value) pairs, holding after the last knot."""
    out = np.full_like(t, values[0], dtype=np.float64)
    for k in range(1, len(knots)):
        span = max(knots[k] - knots[k - 1], 1e-12)
        out += (values[k] - values[k - 1]) * _ramp((t - knots[k - 1]) / span)
    return out


def _check_range(rng_range) -> np.ndarray:
    r = np.asarray(rng_range, dtype=np.float64)
    if r.shape != (2,) or not np.isfinite(r).all() or not r[1] > r[0]:
        raise MarkerDataError(f"articulation range must be (closed, open) radians with open > closed, got {r}")
    return r


def articulation_profile(n_frames: int, rate: float, rng: np.random.Generator, range) -> np.ndarray:
    """Open, hold, close: (T,) float radians, starting and ending closed at range[0].

    Rest, open to a random angle in the upper half of the range, hold, close, rest; durations are
    random fractions of the capture; moves are minimum-jerk (smooth to the second derivative).
    """
    lo, hi = _check_range(range)
    T = n_frames
    frac = rng.dirichlet([2.0, 3.0, 4.0, 3.0, 2.0])  # rest, open, hold, close, rest
    knots = np.concatenate([[0.0], np.cumsum(frac)]) * max(T - 1, 1)
    peak = lo + (hi - lo) * rng.uniform(0.55, 0.95)
    f = np.arange(T, dtype=np.float64)
    return _piecewise(f, knots[[1, 2, 3, 4]], np.array([lo, peak, peak, lo]))


def calibration_profile(n_frames: int, rate: float, rng: np.random.Generator, range, *,
                        cycles: int | None = None) -> np.ndarray:
    """Several open/close sweeps through most of the range: (T,) float radians.

    cycles : int, default one per ~3 s (at least 2). Each cycle rests, opens to 85-100 % of the
    range, pauses, closes; the sweeps are what lets a calibration see the axis.
    """
    lo, hi = _check_range(range)
    T = n_frames
    if cycles is None:
        cycles = max(2, int(round(T / rate / 3.0)))
    bounds = np.concatenate([[0.0], np.cumsum(rng.dirichlet(np.full(cycles, 20.0)))]) * max(T - 1, 1)
    knots, values = [], []
    for c in np.arange(cycles):  # `range` is the articulation range here
        a, b = bounds[c], bounds[c + 1]
        frac = np.cumsum(rng.dirichlet([1.0, 3.5, 1.0, 3.5, 1.0]))[:4]  # rest | open | pause | close | rest
        peak = lo + (hi - lo) * rng.uniform(0.85, 1.0)
        knots += list(a + (b - a) * frac)
        values += [lo, peak, peak, lo]
    f = np.arange(T, dtype=np.float64)
    return _piecewise(f, np.array(knots), np.array(values))


# -- posing ----------------------------------------------------------------------------------------

def pose_markers(obj: ArticulatedObject, arti, rot, trans, axis_point, axis_direction) -> np.ndarray:
    """Noiseless world marker centres: (T, M, 3) metres.

    arti : (T,) radians ; rot : (T, 3) axis-angle ; trans : (T, 3) metres.
    Moving-part markers are rotated by arti about (axis_point, axis_direction) in the canonical frame,
    then every marker is mapped by x_world = R @ x + t.
    """
    arti = np.asarray(arti, dtype=np.float64).reshape(-1)
    rot = np.asarray(rot, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    T = len(arti)
    if rot.shape != (T, 3) or trans.shape != (T, 3):
        raise MarkerDataError(f"object {obj.name}: expected rot and trans of shape {(T, 3)} for {T} "
                              f"articulation frames, got {rot.shape} and {trans.shape}")
    X = np.asarray(obj.marker_positions, dtype=np.float64)
    can = np.broadcast_to(X, (T,) + X.shape).copy()
    mov = obj.part_mask("moving")
    if mov.any():
        can[:, mov] = rotate_about_axis(X[mov], axis_point, axis_direction, arti)
    R = axis_angle_to_matrix(rot)
    return np.einsum("tij,tmj->tmi", R, can) + trans[:, None, :]


# -- measurement effects ---------------------------------------------------------------------------

def _occlusion_gaps(T: int, M: int, fraction: float, mean_length: float, rng) -> np.ndarray:
    """(T, M) bool hidden mask made of runs with exponential lengths (>= 2 frames), ~fraction of samples."""
    hidden = np.zeros((T, M), dtype=bool)
    if fraction <= 0 or T < 2 or M == 0:
        return hidden
    target = fraction * T * M
    max_len = max(2, T // 4)
    count = 0
    while count < target:  # one iteration per gap (tens), not per frame
        m = int(rng.integers(M))
        length = int(np.clip(round(rng.exponential(mean_length)), 2, max_len))
        start = int(rng.integers(0, T - length + 1))
        run = hidden[start:start + length, m]
        count += int((~run).sum())
        run[:] = True
    return hidden


def simulate_object_capture(sim_or_obj: SimObject | ArticulatedObject, arti, rot, trans, rate: float,
                            rng: np.random.Generator, *, noise: float = 0.0003, gap_fraction: float = 0.05,
                            gap_length: float = 0.1, spikes: int = 0, spike_size=(0.02, 0.05), swaps: int = 0,
                            swap_length=(0.1, 0.5), axis_point=None, axis_direction=None):
    """Markers posed from given trajectories, then measured: noise, occlusion gaps, spikes, label swaps.

    sim_or_obj : SimObject, or an ArticulatedObject with axis_point/axis_direction given
    arti : (T,) radians ; rot : (T, 3) axis-angle ; trans : (T, 3) metres (so real trajectories replay)
    rate : Hz ; rng : numpy Generator
    noise : metres, std of the Gaussian noise on each coordinate
    gap_fraction : fraction of (frame, marker) samples hidden, in runs of exponential length with mean
        gap_length seconds (at least 2 frames)
    spikes : number of single-frame jumps of spike_size (min, max) metres in a random direction
    swaps : number of runs (swap_length (min, max) seconds) in which a marker's label is exchanged with
        one of its two nearest neighbours'
    -> (MarkerStream, truth) ; truth keys: arti (T,), rot (T, 3), trans (T, 3), axis_point (3,),
       axis_direction (3,), labels (M,), markers (T, M, 3) noiseless true centres, visible (T, M) as
       simulated (after swaps: the column's observation exists), spikes [(label, frame)],
       swaps [(label_a, label_b, start, stop)] (rows start:stop), rate, noise, object (name).
    """
    if isinstance(sim_or_obj, SimObject):
        obj = sim_or_obj.object
        p = sim_or_obj.axis_point if axis_point is None else axis_point
        d = sim_or_obj.axis_direction if axis_direction is None else axis_direction
    elif isinstance(sim_or_obj, ArticulatedObject):
        obj, p, d = sim_or_obj, axis_point, axis_direction
        if not obj.is_rigid and (p is None or d is None):
            raise ArticapError(f"object {obj.name}: an ArticulatedObject needs axis_point and axis_direction")
    else:
        raise TypeError(f"expected a SimObject or ArticulatedObject, got {type(sim_or_obj).__name__}")
    p = np.zeros(3) if p is None else np.asarray(p, dtype=np.float64)
    d = np.array([0.0, 0.0, 1.0]) if d is None else np.asarray(d, dtype=np.float64)
    if p.shape != (3,) or d.shape != (3,) or not np.linalg.norm(d) > 0:
        raise MarkerDataError(f"object {obj.name}: axis point and direction must be 3-vectors, direction non-zero")
    d = d / np.linalg.norm(d)
    if not (0 <= gap_fraction < 1) or noise < 0 or spikes < 0 or swaps < 0:
        raise MarkerDataError(f"object {obj.name}: need 0 <= gap_fraction < 1 and non-negative noise, spikes, swaps")

    arti = np.asarray(arti, dtype=np.float64).reshape(-1)
    rot = np.asarray(rot, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    truth_pos = pose_markers(obj, arti, rot, trans, p, d)
    T, M, _ = truth_pos.shape
    labels = tuple(obj.marker_labels)

    obs = truth_pos + rng.normal(scale=noise, size=truth_pos.shape) if noise > 0 else truth_pos.copy()
    # a replayed trajectory may have unsolved (NaN) frames: nothing is seen there
    visible = ~_occlusion_gaps(T, M, gap_fraction, gap_length * rate, rng) & np.isfinite(truth_pos).all(axis=2)

    swap_list = []
    swapped = np.zeros((T, M), dtype=bool)
    lo_len, hi_len = (max(2, int(round(s * rate))) for s in swap_length)
    for _ in range(swaps):
        if M < 2 or T < 2:
            break
        length = int(min(T, rng.integers(lo_len, max(lo_len, hi_len) + 1)))
        start = int(rng.integers(0, T - length + 1))
        # a tracker swaps labels between markers that pass close: b is one of a's two nearest
        a = int(rng.integers(M))
        near = np.argsort(np.linalg.norm(truth_pos[start] - truth_pos[start, a], axis=1))[1:3]
        b = int(rng.choice(near))
        sl = slice(start, start + length)
        obs[sl, [a, b]] = obs[sl, [b, a]]
        visible[sl, [a, b]] = visible[sl, [b, a]]
        swapped[sl, a] = swapped[sl, b] = True
        swap_list.append((labels[a], labels[b], start, start + length))

    spike_list = []
    if spikes:
        # spikes land on seen samples outside swap runs, so each one is exactly "truth + jump" in the data
        cand = np.flatnonzero((visible & ~swapped).ravel())
        pick = np.sort(rng.choice(cand, size=min(spikes, len(cand)), replace=False))
        for flat in pick:
            f, m = divmod(int(flat), M)
            v = rng.normal(size=3)
            obs[f, m] += v / np.linalg.norm(v) * rng.uniform(*spike_size)
            spike_list.append((labels[m], f))

    obs[~visible] = np.nan
    stream = MarkerStream(positions=obs, visible=visible, labels=labels, rate=rate,
                          meta={"source": f"synth:{obj.name}", "writer": "articap.synth"})
    truth = {
        "object": obj.name, "arti": arti, "rot": rot, "trans": trans, "axis_point": p, "axis_direction": d,
        "labels": np.array(labels), "markers": truth_pos, "visible": visible.copy(),
        "spikes": spike_list, "swaps": swap_list, "rate": float(rate), "noise": float(noise),
    }
    return stream, truth


def simulate_sequence(sim: SimObject, n_frames: int, rate: float, rng: np.random.Generator, *,
                      motion: dict | None = None, **capture):
    """A use capture: random hand-held base motion + one open/hold/close.

    motion : keyword arguments for random_motion ; capture : for simulate_object_capture.
    -> (MarkerStream, truth) as simulate_object_capture.
    """
    rot, trans = random_motion(n_frames, rate, rng, **(motion or {}))
    arti = articulation_profile(n_frames, rate, rng, sim.range)
    return simulate_object_capture(sim, arti, rot, trans, rate, rng, **capture)


CALIBRATION_MOTION = dict(extent=0.03, tilt=np.radians(10.0), max_speed=0.05,
                          max_angular_speed=np.radians(15.0), key_interval=1.5)


def simulate_calibration(sim: SimObject, n_frames: int, rate: float, rng: np.random.Generator, *,
                         motion: dict | None = None, cycles: int | None = None, **capture):
    """A calibration capture: the base nearly still (slow drift, <= 5 cm/s, 15 deg/s) while the part
    sweeps its range several times (calibration_profile). -> (MarkerStream, truth)."""
    rot, trans = random_motion(n_frames, rate, rng, **{**CALIBRATION_MOTION, **(motion or {})})
    arti = calibration_profile(n_frames, rate, rng, sim.range, cycles=cycles)
    return simulate_object_capture(sim, arti, rot, trans, rate, rng, **capture)


# -- the embedded default dataset, truth files ------------------------------------------------------

def truth_arrays(truth: dict) -> dict[str, np.ndarray]:
    """The truth dict as plain arrays for an npz (no pickles): spikes and swaps become
    spike_labels (n,) str, spike_frames (n,) int64, swap_labels (n, 2) str, swap_frames (n, 2) int64."""
    out = {k: np.asarray(v) for k, v in truth.items() if k not in ("spikes", "swaps")}
    out["labels"] = np.array([str(s) for s in truth["labels"]], dtype=str)
    sp, sw = truth["spikes"], truth["swaps"]
    out["spike_labels"] = np.array([s[0] for s in sp], dtype=str).reshape(len(sp))
    out["spike_frames"] = np.array([s[1] for s in sp], dtype=np.int64).reshape(len(sp))
    out["swap_labels"] = np.array([s[:2] for s in sw], dtype=str).reshape(len(sw), 2)
    out["swap_frames"] = np.array([s[2:] for s in sw], dtype=np.int64).reshape(len(sw), 2)
    return out


def save_truth(path, truth: dict):
    """Write the truth dict as an npz that is byte-identical for identical truth (fixed zip dates), atomically."""
    import zipfile
    from pathlib import Path

    from articap.capture.formats.atomic import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in truth_arrays(truth).items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.array(arr, order="C"), allow_pickle=False)  # keeps 0-d
    return path


def load_truth(path) -> dict:
    """Read a truth npz back into the dict simulate_object_capture returned (spikes/swaps as tuples)."""
    from pathlib import Path

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise MarkerDataError(f"{path}: not a readable truth npz ({e})") from None
    missing = {"arti", "rot", "trans", "labels", "markers", "spike_labels", "swap_labels"} - set(a)
    if missing:
        raise MarkerDataError(f"{path}: truth npz lacks {sorted(missing)}")
    truth = {k: v for k, v in a.items() if k not in ("spike_labels", "spike_frames", "swap_labels", "swap_frames")}
    for k in ("rate", "noise"):
        if k in truth:
            truth[k] = float(truth[k])
    if "object" in truth:
        truth["object"] = str(truth["object"])
    truth["spikes"] = [(str(s), int(f)) for s, f in zip(a["spike_labels"], a["spike_frames"])]
    truth["swaps"] = [(str(x), str(y), int(s), int(e)) for (x, y), (s, e) in zip(a["swap_labels"], a["swap_frames"])]
    return truth


def _capture_rng(seed: int, name: str, kind: int) -> np.random.Generator:
    import zlib

    # one stream per (object, capture kind): adding an object never changes the others' captures
    return np.random.default_rng([int(seed), zlib.crc32(name.encode()), kind])


MAX_FRAMES = 500_000   # per simulated capture: ~70 min at 120 Hz, a few hundred MB of arrays


def simulate_dataset(*, seed: int = 0, rate: float = 120.0, seconds: float = 10.0,
                     calib_seconds: float | None = None, objects=None, noise: float = 0.0003,
                     gap_fraction: float = 0.05, spikes: int = 2, swaps: int = 1) -> list[dict]:
    """The captures of the default dataset, in memory (what articap.pipelines.demo.dataset writes).

    -> list of dicts, per object a calibration then a use capture:
       {"name": "<obj>_calib" | "<obj>_use", "object": SimObject, "kind": "calibration" | "use",
        "stream": MarkerStream, "truth": dict}
    Calibrations sweep the range with the base nearly still and have no spikes or swaps; use captures
    are hand-held with one open/hold/close and `spikes` spikes and `swaps` swaps.
    Each capture has its own generator from (seed, object name, kind), so captures are independent.
    """
    if not rate > 0 or not seconds > 0 or (calib_seconds is not None and not calib_seconds > 0):
        raise MarkerDataError(f"simulated dataset: need rate > 0 and durations > 0, got rate {rate}, "
                              f"seconds {seconds}, calib_seconds {calib_seconds}")
    calib_seconds = seconds if calib_seconds is None else calib_seconds
    longest = max(seconds, calib_seconds) * rate
    if longest > MAX_FRAMES:   # refuse before allocating: --seconds 1e9 was a MemoryError traceback
        raise MarkerDataError(f"simulated dataset: {longest:.3g} frames per capture ({rate:g} Hz x "
                              f"{max(seconds, calib_seconds):g} s); at most {MAX_FRAMES} are simulated")
    sims = procedural_objects()
    names = list(sims) if objects is None else list(objects)
    unknown = [n for n in names if n not in sims]
    if unknown:
        raise ArticapError(f"unknown simulated objects {unknown}; choose among {sorted(sims)}")
    out = []
    for obj_name in names:
        sim = sims[obj_name]
        for kind, (tag, secs, simulate, extra) in enumerate([
                ("calib", calib_seconds, simulate_calibration, dict(spikes=0, swaps=0)),
                ("use", seconds, simulate_sequence, dict(spikes=spikes, swaps=swaps))]):
            n_frames = max(2, int(round(secs * rate)))
            stream, truth = simulate(sim, n_frames, rate, _capture_rng(seed, obj_name, kind),
                                     noise=noise, gap_fraction=gap_fraction, **extra)
            stem = f"{obj_name}_{tag}"
            stream = stream.replace(meta={**stream.meta, "source": f"synth:{stem}", "seed": int(seed)})
            out.append({"name": stem, "object": sim, "kind": "calibration" if tag == "calib" else "use",
                        "stream": stream, "truth": truth})
    return out
