"""ARCTIC's file formats, in one place:

* raw mocap .npy files (ARCTIC's `mocap_npy` release) -> one MarkerStream (read_arctic_npy);
* object pose rows `<sequence>.object.npy`: written from a solution (arctic_rows), read (read_object_rows),
  turned back into a pose (object_pose_from_rows), posing meshes (pose_arctic);
* MANO parameters `<sequence>.mano.npy` read and checked (read_mano);
* SMPL-X bodies `<sequence>.smplx.npy` written from body.npz's arrays (smplx_dict, write_smplx) and read back
  (read_smplx);
* both resampled to another frame rate (resample_object_rows, resample_mano).

Raw mocap files:

The file is `np.save` of a pickled dict ``{entity: {"labels": [M str], "points": (T, M, 3) mm}}``;
ARCTIC's entities are ``subject``, ``object``, ``egocam``, ``table`` and ``support``. ARCTIC's own
viewer loads it with ``np.load(...).item()`` and divides ``points`` by 1000: marker positions are in
millimetres, as its data documentation states.

Rate: ARCTIC's code plays these files at 30 fps and indexes their frames with the 30 fps image
frames (frame + ``ioi_offset``), so the default is 30 Hz; pass ``rate=`` if your files differ.

Conventions chosen here:
- Labels stay as in the file when they are unique across all entities; otherwise every label is
  written ``"entity:label"`` (all of them, so a label's form does not depend on its neighbours).
  ``meta["entities"]`` maps each entity to its labels as found in the file, in column order.
- Missing markers: NaN, and also an exact (0, 0, 0) triple, which exporters write for an unseen
  marker and which a real marker never measures exactly. ``meta["zero_points_as_missing"]`` counts
  them.
- The pickle is loaded by articap.capture.formats.safe_pickle, which builds numpy arrays itself and
  refuses everything else: a pickle can run code (or crash numpy), and this is a user file.

Object pose rows:

ARCTIC's object.npy row is [arti, rot (3), trans (3, mm)] and poses its meshes (given in ARCTIC's
canonical frame, where the top part turns about the line through the origin along -z) as
    top:    R(rot) @ rotz(-arti) @ v + trans / 1000,     bottom: R(rot) @ v + trans / 1000
(zc-alexfan/arctic, common/object_tensors.py: quat_arti from z_axis = (0, 0, -1) times the angle).
articap's canonical frame has the axis (p, d) from the calibration; A(x) = A_R x + A_t takes it to
ARCTIC's (articap.calib.axis.arctic_transform), so the exported pose is R_arc = R A_R^T,
t_arc = t - R_arc A_t.

On the capture floor, the functions take their inputs by their array attributes and import no solver or
calibration type:
  solution : anything with arti (T,) radians, R (T, 3, 3), trans (T, 3) metres, valid (T,) bool
             (an articap.solvers.object_solve.ObjectSolution)
  calib    : anything with arctic_rotation (3, 3) and arctic_translation (3,) metres
             (an articap.calib.axis.AxisCalibration), or None for a rigid object (A = identity)

SMPL-X bodies:

ARCTIC's `<sequence>.smplx.npy` is `np.save` of a pickled dict of per-frame arrays (zc-alexfan/arctic,
src/arctic/preprocess_dataset.py, construct_loader: np.load(...).item(), each key to a FloatTensor): transl
(T, 3) metres, global_orient (T, 3), body_pose (T, 63) (SMPL-X joints 1-21), jaw_pose, leye_pose, reye_pose
(T, 3) each, left_hand_pose and right_hand_pose (T, 45) (joints 25-39 and 40-54), axis-angle radians, posed by
smplx with use_pca=False and flat_hand_mean=True (common/body_models.py, build_smplx). It holds no betas:
ARCTIC poses a per-subject v_template (meta/subject_vtemplates/<subject>.obj). articap writes float32 arrays
under those keys, plus `betas` (S,) float32 (its fitted shape coefficients; ARCTIC's loader ignores the extra
key) and `fitting_err` (T,) millimetres as in mano.npy; invalid frames are NaN. body.npz's body_pose is
relative to the model's pose_mean, which is zero for SMPL-X loaded by articap (flat hands): the numbers carry
over unchanged.

Resampling:
Pure functions of arrays. Sample k of the output is at time k / new_rate from the capture's row 0 (rows
are 1 / rate apart), up to the last row; between rows i and i + 1, translations, articulation and
fitting errors are interpolated linearly and rotations (axis-angle, each joint apart) by slerp: the
rotation of constant angular velocity from one row to the next. A sample next to an invalid (NaN) row is
NaN: never a value invented across a gap. ARCTIC released its sequences at 30 Hz (`--rate 30`).
"""
from __future__ import annotations

import numbers
import os
import tokenize
from pathlib import Path

import numpy as np

from articap.capture.layout import SIDES
from articap.capture.stream import MarkerStream
from articap.errors import ArticapError, CaptureFormatError, MarkerDataError
from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle

from . import safe_pickle

ARCTIC_MOCAP_RATE = 30.0
# What numpy's .npy header parser (read_magic, read_array_header_*) raises on a damaged header,
# measured on ~70000 truncated, byte-flipped and random-byte headers: ValueError (its own checks and
# ast.literal_eval's), tokenize.TokenError, SyntaxError (from ast), TypeError (a header dict of the
# wrong types).
_NPY_HEADER_ERRORS = (ValueError, tokenize.TokenError, SyntaxError, TypeError)
#: what np.load raises on a truncated or damaged plain .npy
_NPY_ERRORS = (EOFError, OSError, ValueError, RuntimeError, SyntaxError, TypeError)


def load_pickled_npy(path: Path):
    """The object in a pickled .npy file (ARCTIC's dicts), through an allow-list unpickler: a hostile
    file cannot run code. Bad files raise CaptureFormatError naming the path."""
    fmt = np.lib.format
    try:
        with open(path, "rb") as f:
            try:
                version = fmt.read_magic(f)
                reader = {(1, 0): fmt.read_array_header_1_0, (2, 0): fmt.read_array_header_2_0}.get(version)
                if reader is None:
                    raise ValueError(f"npy version {version}")
                shape, _, dtype = reader(f)
            except _NPY_HEADER_ERRORS as exc:
                raise CaptureFormatError(f"{path}: not a .npy file ({type(exc).__name__}: "
                                         f"{' '.join(str(exc).split())})") from None
            if dtype != np.dtype(object):
                raise CaptureFormatError(f"{path}: holds a plain {dtype} array of shape {shape}, not ARCTIC's "
                                         "pickled dict of entities")
            try:
                obj = safe_pickle.load(f)
            except safe_pickle.LOAD_ERRORS as exc:  # measured, see there
                raise CaptureFormatError(f"{path}: unreadable pickle ({type(exc).__name__}: "
                                         f"{' '.join(str(exc).split())})") from None
    except FileNotFoundError:
        raise CaptureFormatError(f"{path}: no such file") from None
    except OSError as exc:
        raise CaptureFormatError(f"{path}: cannot read ({exc})") from None
    if isinstance(obj, np.ndarray) and obj.dtype == object and obj.shape == ():
        obj = obj.item()
    return obj


def _entity_arrays(path: Path, name, ent):
    if not isinstance(ent, dict):
        raise MarkerDataError(f"{path}: entity {name!r} is a {type(ent).__name__}, not a dict with "
                              "'labels' and 'points'")
    missing = [k for k in ("labels", "points") if k not in ent]
    if missing:
        raise MarkerDataError(f"{path}: entity {name!r} lacks {missing}")
    pts = ent["points"]
    if not isinstance(pts, np.ndarray) or pts.dtype.kind not in "fiu":
        raise MarkerDataError(f"{path}: entity {name!r}: points must be a numeric array, got "
                              f"{type(pts).__name__} {getattr(pts, 'dtype', '')}")
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise MarkerDataError(f"{path}: entity {name!r}: points must have shape (T, M, 3), got {pts.shape}")
    labels = ent["labels"]
    if isinstance(labels, np.ndarray):
        labels = labels.tolist()
    if isinstance(labels, (str, bytes)) or not isinstance(labels, (list, tuple)):
        raise MarkerDataError(f"{path}: entity {name!r}: labels must be a list of str, got {type(labels).__name__}")
    labels = [s.decode() if isinstance(s, bytes) else s for s in labels]
    if not all(isinstance(s, str) and s.strip() for s in labels):
        raise MarkerDataError(f"{path}: entity {name!r}: labels must be non-empty str")
    labels = [str(s) for s in labels]  # np.str_ -> str
    if len(labels) != pts.shape[1]:
        raise MarkerDataError(f"{path}: entity {name!r}: {len(labels)} labels for {pts.shape[1]} markers "
                              f"(points {pts.shape})")
    if len(set(labels)) != len(labels):
        dup = sorted({s for s in labels if labels.count(s) > 1})
        raise MarkerDataError(f"{path}: entity {name!r}: duplicate marker labels {dup}")
    return labels, pts


def read_arctic_npy(path: str | os.PathLike, *, rate: float = ARCTIC_MOCAP_RATE) -> MarkerStream:
    """Read an ARCTIC mocap .npy file into a MarkerStream in metres.

    Returns positions (T, sum M_e, 3) float64 m, NaN where missing; columns entity by entity in the
    file's order; first_frame 0; meta units "mm" (the file's), writer "" (unknown).
    """
    path = Path(path)
    if path.suffix.lower() != ".npy":
        raise CaptureFormatError(f"{path}: an ARCTIC mocap file ends in .npy, not {path.suffix or '(none)'!r}")
    if not (isinstance(rate, numbers.Real) and np.isfinite(rate) and rate > 0):
        raise MarkerDataError(f"{path}: rate must be a positive number of Hz, got {rate!r}")
    data = load_pickled_npy(path)
    if not isinstance(data, dict):
        raise CaptureFormatError(f"{path}: holds a pickled {type(data).__name__}, not ARCTIC's dict of "
                                 "entities {name: {'labels', 'points'}}")
    if not data:
        raise MarkerDataError(f"{path}: zero entities (empty dict), so zero markers")
    names, per_labels, per_points = [], [], []
    for name, ent in data.items():
        labels, pts = _entity_arrays(path, name, ent)
        names.append(str(name))
        per_labels.append(labels)
        per_points.append(pts)
    lengths = {n: p.shape[0] for n, p in zip(names, per_points)}
    if len(set(lengths.values())) > 1:
        raise MarkerDataError(f"{path}: entities have different frame counts {lengths}")
    flat = [s for labels in per_labels for s in labels]
    if not flat:
        raise MarkerDataError(f"{path}: zero markers in entities {names}")
    if len(set(flat)) != len(flat):  # a label shared by two entities: qualify all of them
        flat = [f"{n}:{s}" for n, labels in zip(names, per_labels) for s in labels]
    with np.errstate(invalid="ignore", over="ignore"):  # inf/NaN in the file become gaps below
        pos = np.concatenate([p.astype(np.float64) for p in per_points], axis=1) / 1000.0
    zero = (pos == 0.0).all(axis=2)
    vis = np.isfinite(pos).all(axis=2) & ~zero
    pos[~vis] = np.nan
    if pos.shape[0] == 0:
        raise MarkerDataError(f"{path}: zero frames")
    if not vis.any():
        raise MarkerDataError(f"{path}: all markers are NaN (no marker seen in any frame)")
    meta = {"source": str(path), "format": "arctic-mocap-npy", "units": "mm", "writer": "",
            "entities": {n: list(labels) for n, labels in zip(names, per_labels)},
            "zero_points_as_missing": int(zero.sum())}
    # ARCTIC numbers its frames from 0 (its image frames, frame + ioi_offset)
    return MarkerStream(pos, vis, labels=tuple(flat), rate=float(rate), first_frame=0, meta=meta)


# -- object pose rows (<sequence>.object.npy) --------------------------------------------------

def _arctic_transform(calib):
    if calib is None:
        return np.eye(3), np.zeros(3)
    return np.asarray(calib.arctic_rotation, dtype=np.float64), np.asarray(calib.arctic_translation, dtype=np.float64)


def arctic_rows(solution, calib=None) -> np.ndarray:
    """ARCTIC object.npy rows: float32 (T, 7) [arti, rot (3), trans (3, mm)], NaN in invalid frames (a frame
    the sequence estimate bridged, solution.bridged, is exported: object.npz says which they are).

    The pose is expressed for meshes in ARCTIC's frame (the canonical meshes moved by the calibration's
    arctic transform A); a rigid object (calib None) is exported as is with arti 0.
    """
    A_R, A_t = _arctic_transform(calib)
    R_arc = solution.R @ A_R.T
    t_arc = solution.trans - np.einsum("tij,j->ti", R_arc, A_t)
    out = np.column_stack([solution.arti, matrix_to_axis_angle(R_arc), 1000.0 * t_arc])
    shown = np.asarray(solution.valid, bool)
    if getattr(solution, "bridged", None) is not None:
        shown = shown | np.asarray(solution.bridged, bool)
    out[~shown] = np.nan
    return out.astype(np.float32)


def to_arctic_frame(vertices, calib=None) -> np.ndarray:
    """Canonical points (V, 3) metres -> ARCTIC's object frame (V, 3): A_R v + A_t (identity for rigid)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if calib is None:
        return vertices.copy()
    A_R, A_t = _arctic_transform(calib)
    return vertices @ A_R.T + A_t


def pose_arctic(rows, vertices, part) -> np.ndarray:
    """Pose points given in ARCTIC's object frame the way ARCTIC does (common/object_tensors.py).

    rows : (T, 7) [arti, rot, trans mm] ; vertices : (V, 3) metres ; part : "top"/"moving" or "bottom"/"base"
    -> (T, V, 3) metres.
    """
    rows = np.asarray(rows, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    R = axis_angle_to_matrix(rows[:, 1:4])
    if part in ("top", "moving"):
        Ra = axis_angle_to_matrix(rows[:, :1] * np.array([0.0, 0.0, -1.0]))
        v = np.einsum("tij,vj->tvi", Ra, v)
        return np.einsum("tij,tvj->tvi", R, v) + rows[:, None, 4:7] / 1000.0
    return np.einsum("tij,vj->tvi", R, v) + rows[:, None, 4:7] / 1000.0


def solution_from_arctic(rows):
    """ARCTIC rows (T, 7) -> (arti (T,) radians, R (T, 3, 3), trans (T, 3) metres) in ARCTIC's frame (for truth)."""
    rows = np.asarray(rows, dtype=np.float64)
    return rows[:, 0].copy(), axis_angle_to_matrix(rows[:, 1:4]), rows[:, 4:7] / 1000.0


def read_object_rows(path):
    """ARCTIC object.npy -> float64 (T, 7); CaptureFormatError naming the file when it is not one."""

    try:
        rows = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise CaptureFormatError(f"{path}: no such file") from None
    except _NPY_ERRORS as e:   # truncated / damaged: numpy's header and data errors
        raise CaptureFormatError(f"{path}: not a readable .npy ({type(e).__name__}: {' '.join(str(e).split())})") from None
    if not isinstance(rows, np.ndarray) or rows.dtype.kind != "f" or rows.ndim != 2 or rows.shape[1] != 7:
        raise CaptureFormatError(f"{path}: expected ARCTIC's float (T, 7) rows [arti, rot (3), trans (3, mm)], got "
                                 f"{getattr(rows, 'dtype', type(rows).__name__)} {getattr(rows, 'shape', '')}")
    return rows.astype(np.float64)


def read_mano(path) -> dict:
    """ARCTIC mano.npy -> {side: {"rot", "pose", "trans", "shape", "fitting_err" (mm)}} float64, checked."""

    d = load_pickled_npy(path)
    if not isinstance(d, dict) or not set(d) & {"left", "right"}:
        raise CaptureFormatError(f"{path}: not ARCTIC's MANO parameters (a pickled dict with 'left'/'right')")
    out, T = {}, None
    for side in SIDES:
        if side not in d:
            continue
        h = d[side]
        if not isinstance(h, dict):
            raise CaptureFormatError(f"{path}: the {side} entry is not a dict of arrays")
        try:
            a = {k: np.asarray(h[k], dtype=np.float64) for k in ("rot", "pose", "trans", "shape")}
            err = np.asarray(h.get("fitting_err", np.full(len(a["rot"]), np.nan)), dtype=np.float64).reshape(-1)
        except KeyError as e:
            raise CaptureFormatError(f"{path}: the {side} hand lacks {e}") from None
        except (TypeError, ValueError) as e:
            raise CaptureFormatError(f"{path}: the {side} hand's arrays are not numbers ({e})") from None
        n = len(a["rot"]) if a["rot"].ndim else 0
        want = {"rot": (n, 3), "pose": (n, 45), "trans": (n, 3)}
        for k, shape in want.items():
            if a[k].shape != shape:
                raise CaptureFormatError(f"{path}: {side} {k} has shape {a[k].shape}, expected {shape}")
        if a["shape"].ndim != 1 or err.shape != (n,):
            raise CaptureFormatError(f"{path}: {side} shape must be one vector and fitting_err ({n},), got "
                                     f"{a['shape'].shape} and {err.shape}")
        if T is not None and n != T:
            raise CaptureFormatError(f"{path}: the left hand has {T} frames, the right {n}")
        T = n
        out[side] = dict(a, fitting_err=err)
    return out


#: ARCTIC smplx.npy keys -> (first SMPL-X joint, joints), in SMPL-X's 55-joint order
SMPLX_NPY_POSES = {"global_orient": (0, 1), "body_pose": (1, 21), "jaw_pose": (22, 1), "leye_pose": (23, 1),
                   "reye_pose": (24, 1), "left_hand_pose": (25, 15), "right_hand_pose": (40, 15)}
SMPLX_N_JOINTS = 55


def smplx_dict(body: dict, source="body.npz") -> dict:
    """body.npz's arrays of an SMPL-X body (body_pose (T, 165), body_trans (T, 3) m, body_shape (S,),
    body_fitting_err (T,) m) -> ARCTIC's smplx.npy dict (module docstring), float32. A body that is not
    SMPL-X's 55 joints is refused naming `source`."""
    try:
        pose = np.asarray(body["body_pose"], dtype=np.float64)
        trans = np.asarray(body["body_trans"], dtype=np.float64)
    except KeyError as e:
        raise ArticapError(f"{source}: lacks {e}") from None
    T = len(pose)
    if pose.shape != (T, 3 * SMPLX_N_JOINTS) or trans.shape != (T, 3):
        raise ArticapError(f"{source}: an SMPL-X body has body_pose ({T}, {3 * SMPLX_N_JOINTS}) and body_trans "
                           f"({T}, 3), got {pose.shape} and {trans.shape} (model {body.get('body_model', '?')})")
    out = {k: pose[:, 3 * j0:3 * (j0 + n)].astype(np.float32) for k, (j0, n) in SMPLX_NPY_POSES.items()}
    out["transl"] = trans.astype(np.float32)
    out["betas"] = np.asarray(body.get("body_shape", np.zeros(0)), dtype=np.float32).reshape(-1)
    err = np.asarray(body.get("body_fitting_err", np.full(T, np.nan)), dtype=np.float64).reshape(-1)
    out["fitting_err"] = err * 1e3 if err.shape == (T,) else np.full(T, np.nan)
    return out


def write_smplx(path, body: dict, source="body.npz") -> Path:
    """Write ARCTIC's `<sequence>.smplx.npy` from body.npz's arrays (smplx_dict), atomically."""
    from .atomic import atomic_path

    path = Path(path)
    d = smplx_dict(body, source)
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.save(fh, np.array(d, dtype=object), allow_pickle=True)
    except OSError as e:
        raise ArticapError(f"{path}: cannot write ({e.strerror or e})") from None
    return path


def read_smplx(path) -> dict:
    """ARCTIC smplx.npy -> {key: float64 array} (the SMPL-X pose keys and transl, checked; betas and
    fitting_err when present) and "body_pose_full" (T, 165): the 55 joints' axis-angle in SMPL-X order."""
    d = load_pickled_npy(path)
    need = set(SMPLX_NPY_POSES) | {"transl"}
    if not isinstance(d, dict) or not need <= set(d):
        have = sorted(d) if isinstance(d, dict) else type(d).__name__
        raise CaptureFormatError(f"{path}: not ARCTIC's SMPL-X parameters (needs {sorted(need)}, has {have})")
    try:
        out = {k: np.asarray(d[k], dtype=np.float64) for k in d if k in need | {"betas", "fitting_err"}}
    except (TypeError, ValueError) as e:
        raise CaptureFormatError(f"{path}: the SMPL-X arrays are not numbers ({e})") from None
    T = len(out["transl"]) if out["transl"].ndim == 2 else -1
    for k, (_, n) in [*SMPLX_NPY_POSES.items(), ("transl", (0, 1))]:
        if out[k].shape != (T, 3 * n):
            raise CaptureFormatError(f"{path}: {k} has shape {out[k].shape}, expected ({max(T, 0)}, {3 * n})")
    full = np.empty((T, 3 * SMPLX_N_JOINTS))
    for k, (j0, n) in SMPLX_NPY_POSES.items():
        full[:, 3 * j0:3 * (j0 + n)] = out[k]
    out["body_pose_full"] = full
    return out


def object_pose_from_rows(rows, calib):
    """Invert arctic_rows: ARCTIC rows (T, 7) -> (arti, R (T,3,3), trans (T,3) m, valid) in articap's canonical
    frame of an object with this calibration (None: rigid, identity transform, arti 0)."""
    valid = np.isfinite(rows).all(axis=1)
    safe = np.where(valid[:, None], rows, 0.0)
    arti, R_arc, t_arc = solution_from_arctic(safe)
    if calib is None:
        A_R, A_t = np.eye(3), np.zeros(3)
        arti = np.zeros_like(arti)
    else:
        A_R = np.asarray(calib.arctic_rotation, dtype=np.float64)
        A_t = np.asarray(calib.arctic_translation, dtype=np.float64)
    R = R_arc @ A_R
    t = t_arc + np.einsum("tij,j->ti", R_arc, A_t)
    arti = np.where(valid, arti, np.nan)
    R = np.where(valid[:, None, None], R, np.nan)
    t = np.where(valid[:, None], t, np.nan)
    return arti, R, t, valid


# -- another frame rate ----------------------------------------------------------------------

def sample_rows(n_frames: int, rate: float, new_rate: float) -> np.ndarray:
    """(K,) float positions in rows (0 .. n_frames - 1) of the samples at new_rate."""
    if not (np.isfinite(rate) and rate > 0 and np.isfinite(new_rate) and new_rate > 0):
        raise ArticapError(f"frame rates must be > 0 Hz, got {rate:g} -> {new_rate:g}")
    if n_frames < 1:
        return np.zeros(0)
    k = int(np.floor((n_frames - 1) * new_rate / rate + 1e-9)) + 1   # + 1e-9: the last row is hit exactly
    return np.arange(k) * (rate / new_rate)


def _bracket(u: np.ndarray, n: int):
    i0 = np.minimum(np.floor(u + 1e-9).astype(np.intp), n - 1)
    a = np.clip(u - i0, 0.0, 1.0)
    a[a < 1e-9] = 0.0
    return i0, np.minimum(i0 + 1, n - 1), a


def _lerp(x: np.ndarray, i0, i1, a) -> np.ndarray:
    """x (T, ...) linearly at the samples; NaN beside a NaN row (0 * NaN is NaN: a gap stays a gap)."""
    w = a.reshape(-1, *([1] * (x.ndim - 1)))
    return np.where(w == 0, x[i0], (1 - w) * x[i0] + w * x[i1])   # on a row: that row, whatever its neighbour


def _slerp(rotvec: np.ndarray, i0, i1, a) -> np.ndarray:
    """rotvec (T, J, 3) axis-angle by slerp at the samples -> (K, J, 3); NaN where a bracketing row is NaN."""
    from scipy.spatial.transform import Rotation

    T, J, _ = rotvec.shape
    ok = np.isfinite(rotvec).all(axis=2)
    safe = np.where(ok[..., None], rotvec, 0.0)
    r0 = Rotation.from_rotvec(safe[i0].reshape(-1, 3))
    r1 = Rotation.from_rotvec(safe[i1].reshape(-1, 3))
    step = (r0.inv() * r1).as_rotvec()          # the shorter way from row i0 to row i1
    out = (r0 * Rotation.from_rotvec(np.repeat(a, J)[:, None] * step)).as_rotvec().reshape(len(a), J, 3)
    good = ok[i0] & (ok[i1] | (a == 0)[:, None])
    return np.where(good[..., None], out, np.nan)


def resample_object_rows(rows, rate: float, new_rate: float) -> np.ndarray:
    """ARCTIC object rows (T, 7) [articulation rad, axis-angle (3), translation (3) mm] at new_rate.

    rows : (T, 7) float, NaN rows for invalid frames -> (K, 7) of rows' dtype (float32 for ARCTIC's files).
    """
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.shape[1] != 7:
        raise ArticapError(f"expected ARCTIC object rows of shape (T, 7), got {rows.shape}")
    x = rows.astype(np.float64)
    i0, i1, a = _bracket(sample_rows(len(x), rate, new_rate), len(x))
    out = np.empty((len(a), 7))
    out[:, [0, 4, 5, 6]] = _lerp(x[:, [0, 4, 5, 6]], i0, i1, a)
    out[:, 1:4] = _slerp(x[:, None, 1:4], i0, i1, a)[:, 0]
    out[~np.isfinite(out).all(axis=1)] = np.nan   # one invalid part makes the row invalid
    return out.astype(rows.dtype)


def resample_mano(mano: dict, rate: float, new_rate: float) -> dict:
    """A .mano.npy dict {side: {"rot" (T, 3), "pose" (T, 45 or 48), "trans" (T, 3), "shape", "fitting_err" (T,)}}
    at new_rate: rot and each joint of pose by slerp, trans and fitting_err linearly, shape as it is;
    dtypes kept. Keys other than these are per-frame arrays interpolated linearly when their length is T,
    else kept."""
    return {side: _resample_hand(entry, rate, new_rate, side) for side, entry in mano.items()}


def _resample_hand(entry: dict, rate: float, new_rate: float, side: str) -> dict:
    T = len(np.asarray(entry["rot"]))
    i0, i1, a = _bracket(sample_rows(T, rate, new_rate), T)
    out = {}
    for key, value in entry.items():
        v = np.asarray(value)
        if key in ("rot", "pose"):
            if v.ndim != 2 or v.shape[1] % 3:
                raise ArticapError(f"mano {side} {key}: expected (T, 3k) axis-angle, got {v.shape}")
            r = _slerp(v.astype(np.float64).reshape(T, -1, 3), i0, i1, a)
            out[key] = r.reshape(len(a), -1).astype(v.dtype)
        elif key != "shape" and v.ndim >= 1 and len(v) == T:
            out[key] = _lerp(v.astype(np.float64), i0, i1, a).astype(v.dtype)
        else:
            out[key] = v
    return out
