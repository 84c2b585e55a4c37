"""The solved-sequence folder: what `articap object`, `articap hands` and `articap import-arctic` write and
`articap contact` and `articap evaluate` read, so every stage after the solve needs one path only.

    sequence.json  {"name", "rate" (Hz), "first_frame", "frames", "object": <object folder> | null,
                    "subject": <subject folder> | null, "hand_model": "subject" | <model spec>,
                    "left_shapedirs_fix": {"applied": bool, "why": str}}   # only with a MANO left hand
    object.npz     arti (T,) rad, rot (T, 3) axis-angle, trans (T, 3) m, valid (T,), residual_mm (T,) ...
    hands.npz      <side>_rot (T, 3), _pose (T, 45), _trans (T, 3) m, _shape (S,), _joints (T, 21, 3),
                   _valid (T,), _fitting_err (T,) m, for the sides that were fitted; _bridged (T,), _uncertainty_mm
                   (T,) from a sequence estimate (bridged frames are shown and used for contact, as the object's)

Paths in sequence.json are relative to the folder when folder and target share more than the file
system root (a dataset moved as a whole still resolves), else absolute. "hand_model": "subject" means the
subject.json's own "model"; anything else is a model spec as --model takes it ("open", a MANO file or
folder, or {"left": .., "right": ..}). Hands are always posed with flat_hand_mean=False (ARCTIC's
convention, the one the fitter writes). Either npz may be absent (object-only or hands-only sequence).
"left_shapedirs_fix" is the MANO left-hand shapedirs fix the hands were fitted or imported with (why:
"override", "compared with <right model file>" or "heuristic", articap.solvers.model_files); readers pose the
left hand with it, and decide it afresh where it is absent (older folders; the open hand has no such fix).

Errors are one-line ArticapErrors naming the file.
"""
from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from articap.capture.formats.atomic import write_text
from articap.capture.layout import SIDES
from articap.errors import ArticapError, LayoutError
from articap.pipelines.files.npz import npz_keys, read_npz

SEQUENCE_FILE = "sequence.json"
OBJECT_NPZ = "object.npz"
HANDS_NPZ = "hands.npz"
#: "keep what sequence.json already says" for update_sequence
KEEP = object()
POSE_PIECE = 256   # frames a hand is posed at once by HandTrackData.vertices_at


@dataclass(frozen=True)
class Sequence:
    """A solved-sequence folder, opened once: its sequence.json as read (paths resolved, npz paths None when
    absent), and its tracks loaded on first use and kept (object_track, hand_tracks: the posed vertices of
    the hands are computed once for contact, export, the report and evaluation alike)."""

    folder: Path
    name: str
    rate: float
    first_frame: int
    frames: int
    object_dir: Path | None
    subject_dir: Path | None
    hand_model: object
    object_npz: Path | None
    hands_npz: Path | None
    #: the object of object_dir when the caller has it loaded already (the runner): not read again
    loaded_object: object = field(default=None, compare=False, repr=False)
    left_shapedirs_fix: dict | None = None

    @cached_property
    def object_track(self) -> "ObjectTrack | None":
        """The object's motion with its object and axis (None without object.npz)."""
        return load_object_track(self)

    @cached_property
    def hand_tracks(self) -> "dict[str, HandTrackData]":
        """{side: HandTrackData} of hands.npz ({} without it)."""
        return load_hand_tracks(self)


def opened(folder_or_sequence) -> Sequence:
    """A Sequence as it is, or the folder opened (read_sequence)."""
    return folder_or_sequence if isinstance(folder_or_sequence, Sequence) else read_sequence(folder_or_sequence)


# -- sequence.json ---------------------------------------------------------------------------------

def _stored_path(folder: Path, target) -> str:
    """target relative to folder when they share more than the root, else absolute."""
    folder = Path(os.path.abspath(folder))
    target = Path(os.path.abspath(Path(target).expanduser()))
    common = Path(os.path.commonpath([folder, target]))
    if common == Path(common.anchor):
        return str(target)
    return os.path.relpath(target, folder)


def _stored_model(folder: Path, spec):
    if isinstance(spec, Mapping):
        return {str(s): _stored_model(folder, v) for s, v in spec.items()}
    if spec is None:
        return "subject"
    spec = str(spec) if isinstance(spec, os.PathLike) else spec
    if not isinstance(spec, str):
        raise ArticapError(f"hand model must be 'subject', 'open', a path or a left/right mapping, got {spec!r}")
    if spec.strip().lower() in ("subject", "open"):
        return spec.strip().lower()
    return _stored_path(folder, spec)


def sequence_dict(folder, *, name, rate, first_frame, frames, object_dir=None, subject_dir=None,
                  hand_model="subject", left_shapedirs_fix=None) -> dict:
    """The JSON object of sequence.json for `folder` (paths stored as write_sequence stores them).
    left_shapedirs_fix : {"applied", "why"} (LeftShapedirsFix.to_dict()) or None (not written)."""
    folder = Path(folder)
    out = {"name": str(name), "rate": float(rate), "first_frame": int(first_frame), "frames": int(frames),
           "object": None if object_dir is None else _stored_path(folder, object_dir),
           "subject": None if subject_dir is None else _stored_path(folder, subject_dir),
           "hand_model": _stored_model(folder, hand_model)}
    if left_shapedirs_fix is not None:
        out["left_shapedirs_fix"] = {"applied": bool(left_shapedirs_fix["applied"]), "why": str(left_shapedirs_fix["why"])}
    return out


def write_sequence(folder, *, name, rate, first_frame, frames, object_dir=None, subject_dir=None,
                   hand_model="subject", left_shapedirs_fix=None) -> Path:
    """Write folder/sequence.json atomically; returns its path."""
    if not (isinstance(rate, (int, float, np.floating, np.integer)) and float(rate) > 0 and np.isfinite(rate)):
        raise ArticapError(f"{Path(folder) / SEQUENCE_FILE}: rate must be a positive number (Hz), got {rate!r}")
    if int(frames) < 0:
        raise ArticapError(f"{Path(folder) / SEQUENCE_FILE}: frames must be >= 0, got {frames!r}")
    spec = sequence_dict(folder, name=name, rate=rate, first_frame=first_frame, frames=frames,
                         object_dir=object_dir, subject_dir=subject_dir, hand_model=hand_model,
                         left_shapedirs_fix=left_shapedirs_fix)
    path = Path(folder) / SEQUENCE_FILE
    write_text(path, json.dumps(spec, indent=2) + "\n")
    return path


def _read_spec(path: Path) -> dict:
    try:
        spec = json.loads(path.read_text())
    except FileNotFoundError:
        raise ArticapError(f"{path}: no sequence.json (not a solved-sequence folder: run `articap object`, "
                           "`articap hands` or `articap import-arctic` with --out here)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ArticapError(f"{path}: not valid JSON ({e})") from None
    except OSError as e:
        raise ArticapError(f"{path}: cannot read ({e.strerror or e})") from None
    if not isinstance(spec, dict):
        raise ArticapError(f"{path}: expected a JSON object")
    return spec


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_spec(spec: dict, path: Path) -> None:
    missing = [k for k in ("name", "rate", "first_frame", "frames") if k not in spec]
    if missing:
        raise ArticapError(f"{path}: missing keys {missing} (needs name, rate, first_frame, frames)")
    if not isinstance(spec["name"], str) or not spec["name"]:
        raise ArticapError(f"{path}: 'name' must be a non-empty string, got {spec['name']!r}")
    if not (_number(spec["rate"]) and np.isfinite(spec["rate"]) and spec["rate"] > 0):
        raise ArticapError(f"{path}: 'rate' must be a positive number (Hz), got {spec['rate']!r}")
    for key in ("first_frame", "frames"):
        v = spec[key]
        if not (_number(v) and float(v).is_integer()) or (key == "frames" and v < 0):
            raise ArticapError(f"{path}: {key!r} must be a whole number{' >= 0' if key == 'frames' else ''}, got {v!r}")
    for key in ("object", "subject"):
        v = spec.get(key)
        if v is not None and not (isinstance(v, str) and v.strip()):
            raise ArticapError(f"{path}: {key!r} must be a folder path or null, got {v!r}")
    hm = spec.get("hand_model", "subject")
    ok = (isinstance(hm, str) and hm.strip()) or (
        isinstance(hm, dict) and hm and set(hm) <= set(SIDES) and all(isinstance(x, str) and x.strip() for x in hm.values()))
    if not ok:
        raise ArticapError(f"{path}: 'hand_model' must be \"subject\", \"open\", a model path or "
                           f"{{\"left\": .., \"right\": ..}}, got {hm!r}")
    fix = spec.get("left_shapedirs_fix")   # absent in older folders
    if fix is not None and not (isinstance(fix, dict) and isinstance(fix.get("applied"), bool)
                                and isinstance(fix.get("why"), str)):
        raise ArticapError(f"{path}: 'left_shapedirs_fix' must be {{\"applied\": true|false, \"why\": \"...\"}} "
                           f"or left out, got {fix!r}")


def _resolve(folder: Path, p: str) -> Path:
    q = Path(p).expanduser()
    return q if q.is_absolute() else Path(os.path.normpath(folder / q))


def _resolve_model(folder: Path, spec):
    if isinstance(spec, dict):
        return {s: _resolve_model(folder, v) for s, v in spec.items()}
    if spec.strip().lower() in ("subject", "open"):
        return spec.strip().lower()
    return str(_resolve(folder, spec))


def _npz_frames(npz: Path, keys_of) -> dict:
    """{key: length of axis 0} for the keys keys_of(files) chooses; ArticapError naming a damaged npz."""
    return {k: (np.shape(v)[0] if np.ndim(v) else None) for k, v in read_npz(npz, keys_of(npz_keys(npz))).items()}


def read_sequence(folder) -> Sequence:
    """Read folder/sequence.json (folder may also be the file itself) and check it against the npz files
    beside it: frame counts agree, the object and subject folders named exist when their npz needs them."""
    folder = Path(folder)
    if folder.name == SEQUENCE_FILE and folder.is_file():
        folder = folder.parent
    path = folder / SEQUENCE_FILE
    if not folder.is_dir():
        raise ArticapError(f"{folder}: not a folder (a solved-sequence folder holds {SEQUENCE_FILE})")
    spec = _read_spec(path)
    _check_spec(spec, path)
    frames = int(spec["frames"])
    obj_npz = folder / OBJECT_NPZ if (folder / OBJECT_NPZ).is_file() else None
    hands_npz = folder / HANDS_NPZ if (folder / HANDS_NPZ).is_file() else None
    object_dir = _resolve(folder, spec["object"]) if spec.get("object") else None
    subject_dir = _resolve(folder, spec["subject"]) if spec.get("subject") else None
    hand_model = _resolve_model(folder, spec.get("hand_model", "subject"))
    for what, d in (("object", object_dir), ("subject", subject_dir)):
        if d is not None and not d.is_dir():
            raise ArticapError(f"{path}: the {what} folder {d} does not exist"
                               f"{'' if Path(spec[what]).is_absolute() else ' (paths are relative to ' + str(folder) + ')'}")
    if obj_npz is not None:
        if object_dir is None:
            raise ArticapError(f"{path}: names no object folder, but {obj_npz.name} is there (set \"object\")")
        n = _npz_frames(obj_npz, lambda files: [k for k in ("arti", "valid") if k in files])
        if set(n) != {"arti", "valid"}:
            raise ArticapError(f"{obj_npz}: lacks 'arti' or 'valid' (not an object solution)")
        if n["arti"] != frames or n["valid"] != frames:
            raise ArticapError(f"{obj_npz}: holds {n['arti']} frames, {SEQUENCE_FILE} says {frames}")
    if hands_npz is not None:
        if hand_model == "subject" and subject_dir is None:
            raise ArticapError(f"{path}: names no subject folder and hand_model \"subject\", but {hands_npz.name} "
                               "is there (set \"subject\" or a \"hand_model\")")
        n = _npz_frames(hands_npz, lambda files: [k for k in files if k.endswith("_valid")])
        for k, t in n.items():
            if t != frames:
                raise ArticapError(f"{hands_npz}: {k} holds {t} frames, {SEQUENCE_FILE} says {frames}")
    return Sequence(folder=folder, name=spec["name"], rate=float(spec["rate"]), first_frame=int(spec["first_frame"]),
                    frames=frames, object_dir=object_dir, subject_dir=subject_dir, hand_model=hand_model,
                    object_npz=obj_npz, hands_npz=hands_npz, left_shapedirs_fix=spec.get("left_shapedirs_fix"))


def check_sequence_output(folder, name: str, frames: int | None = None) -> None:
    """Refuse an output folder whose sequence.json describes another capture (other name, or other frame
    count when `frames` is given): its other files would be mixed with this capture's."""
    path = Path(folder) / SEQUENCE_FILE
    if not path.is_file():
        return
    spec = _read_spec(path)
    old_name, old_frames = spec.get("name"), spec.get("frames")
    if old_name != name or (frames is not None and old_frames != frames):
        raise ArticapError(f"{path}: describes capture {old_name} ({old_frames} frames), not {name}"
                           f"{'' if frames is None else f' ({frames} frames)'}; give it its own output folder "
                           f"(e.g. --out {Path(folder) / name})")


def update_sequence(folder, *, name, rate, first_frame, frames, object_dir=KEEP, subject_dir=KEEP,
                    hand_model=KEEP, left_shapedirs_fix=KEEP) -> Path:
    """Write folder/sequence.json, keeping from an existing one (of the same capture, else ArticapError)
    the entries given as KEEP: an object run keeps the hands' subject, model and left-hand fix, a hands run
    the object."""
    folder = Path(folder)
    check_sequence_output(folder, name, frames)
    path = folder / SEQUENCE_FILE
    old = _read_spec(path) if path.is_file() else {}
    if left_shapedirs_fix is KEEP:
        left_shapedirs_fix = old.get("left_shapedirs_fix")
        if not (isinstance(left_shapedirs_fix, dict) and {"applied", "why"} <= set(left_shapedirs_fix)):
            left_shapedirs_fix = None
    keep = {"object_dir": object_dir, "subject_dir": subject_dir, "hand_model": hand_model}
    stored = {"object_dir": old.get("object"), "subject_dir": old.get("subject"),
              "hand_model": old.get("hand_model", "subject")}
    values = {}
    for key, v in keep.items():
        if v is KEEP:
            v = stored[key]
            if v is None or (key == "hand_model" and not isinstance(v, (str, dict))):
                values[key] = "subject" if key == "hand_model" else None
                continue
            v = _resolve_model(folder, v) if key == "hand_model" else _resolve(folder, v)
        values[key] = v
    return write_sequence(folder, name=name, rate=rate, first_frame=first_frame, frames=frames,
                          left_shapedirs_fix=left_shapedirs_fix, **values)


# -- object track ----------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ObjectTrack:
    """An object's solved motion: obj (ArticulatedObject, canonical meshes), calib (AxisCalibration, None for a
    rigid object), arti (T,) rad, R (T, 3, 3) and trans (T, 3) m canonical -> world of the base, valid (T,)."""

    obj: object
    calib: object
    arti: np.ndarray
    R: np.ndarray
    trans: np.ndarray
    valid: np.ndarray

    def part_pose(self, part: str) -> tuple[np.ndarray, np.ndarray]:
        """(R (T, 3, 3), t (T, 3)) taking `part`'s canonical vertices to the world (v @ R.T + t); the moving
        part's includes the turn by arti about the axis. NaN in invalid frames."""
        from articap.solvers.objects import moving_part_pose

        if part not in self.obj.meshes:
            raise LayoutError(f"object {self.obj.name} has no part {part!r} (parts: {sorted(self.obj.meshes)})")
        ok = self.valid
        R = np.where(ok[:, None, None], self.R, np.nan)
        t = np.where(ok[:, None], self.trans, np.nan)
        if part != "moving":
            return R, t
        w = np.where(ok & np.isfinite(self.arti), self.arti, 0.0)
        return moving_part_pose(R, t, w, self.calib.axis_point, self.calib.axis_direction)

    def vertices(self, part: str) -> np.ndarray:
        """(T, V, 3) world vertices of `part`, NaN in invalid frames (a LayoutError for a part without a mesh)."""
        from articap.pipelines.files.project import require_meshes

        require_meshes(self.obj, "posing its vertices")
        R, t = self.part_pose(part)
        v = np.asarray(self.obj.meshes[part].vertices, dtype=np.float64)
        return np.einsum("tij,vj->tvi", R, v) + t[:, None]

    def root(self) -> np.ndarray:
        """(T, 3) ARCTIC's object root: the mean of the posed BASE vertices (NaN in invalid frames)."""
        from articap.pipelines.files.project import require_meshes

        require_meshes(self.obj, "ARCTIC's object root (the mean base vertex)")
        v = np.asarray(self.obj.meshes["base"].vertices, dtype=np.float64).mean(axis=0)
        R, t = self.part_pose("base")
        return np.einsum("tij,j->ti", R, v) + t


def load_object_track(seq: Sequence) -> ObjectTrack | None:
    """The sequence's object motion with its object and axis, or None when object.npz is absent."""
    from articap.geometry.rotations import axis_angle_to_matrix
    from articap.pipelines.files.project import load_calibration, load_object

    if seq.object_npz is None:
        return None
    a = read_npz(seq.object_npz, ("arti", "rot", "trans", "valid"))
    T = seq.frames
    want = {"arti": (T,), "rot": (T, 3), "trans": (T, 3), "valid": (T,)}
    for k, shape in want.items():
        if a[k].shape != shape:
            raise ArticapError(f"{seq.object_npz}: {k} has shape {a[k].shape}, expected {shape}")
    obj = seq.loaded_object if seq.loaded_object is not None else load_object(seq.object_dir)
    calib = load_calibration(seq.object_dir, obj)
    rot = a["rot"].astype(np.float64)
    shown = a["valid"].astype(bool)
    if "bridged" in npz_keys(seq.object_npz):   # frames the sequence estimate bridged are shown and used too
        shown = shown | read_npz(seq.object_npz, ("bridged",))["bridged"].astype(bool)
    valid = shown & np.isfinite(rot).all(1) & np.isfinite(a["trans"]).all(1)
    if not obj.is_rigid:
        valid &= np.isfinite(a["arti"])
    R = axis_angle_to_matrix(np.where(np.isfinite(rot), rot, 0.0))
    return ObjectTrack(obj=obj, calib=calib, arti=a["arti"].astype(np.float64), R=R,
                       trans=a["trans"].astype(np.float64), valid=valid)


# -- hand tracks -----------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class HandTrackData:
    """One hand's fitted motion: model (LBSModel, flat_hand_mean=False), rot (T, 3), pose (T, 45) axis-angle
    relative to the model's pose_mean, trans (T, 3) m, shape (S,), valid (T,)."""

    model: object
    rot: np.ndarray
    pose: np.ndarray
    trans: np.ndarray
    shape: np.ndarray
    valid: np.ndarray

    @cached_property
    def _posed(self):
        from articap.solvers.lbs import forward

        T = len(self.valid)
        V, J = self.model.n_vertices, self.model.n_joints + len(self.model.tip_vertices)
        verts, joints = np.full((T, V, 3), np.nan), np.full((T, J, 3), np.nan)
        ok = self.valid
        if ok.any():
            out = forward(self.model, np.concatenate([self.rot[ok], self.pose[ok]], axis=1), self.shape,
                          self.trans[ok])
            verts[ok], joints[ok] = out.vertices, out.joints
        return verts, joints

    def vertices(self) -> np.ndarray:
        """(T, V, 3) posed mesh vertices, metres, NaN in invalid frames (every frame posed at once and kept:
        vertices_at for a piece of a long capture)."""
        return self._posed[0]

    def vertices_at(self, rows) -> np.ndarray:
        """(n, V, 3) posed vertices, metres, of the frames `rows` (row indices), NaN in invalid frames, posed
        POSE_PIECE frames at a time and not kept; the same numbers as vertices()[rows]."""
        from articap.solvers.lbs import forward

        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        out = np.full((len(rows), self.model.n_vertices, 3), np.nan)
        ok = np.flatnonzero(self.valid[rows])
        for start in range(0, len(ok), POSE_PIECE):     # (n, V, 3, 3) intermediates: bounded memory
            i = ok[start:start + POSE_PIECE]
            r = rows[i]
            out[i] = forward(self.model, np.concatenate([self.rot[r], self.pose[r]], axis=1), self.shape,
                             self.trans[r]).vertices
        return out

    def joints(self) -> np.ndarray:
        """(T, 21, 3): the 16 joints and the 5 fingertips (lbs.forward), metres, NaN in invalid frames."""
        return self._posed[1]


def sequence_hand_model(seq: Sequence):
    """The model spec the sequence's hands were fitted with (the subject's when hand_model is "subject")."""
    if seq.hand_model != "subject":
        return seq.hand_model
    from articap.pipelines.files.project import read_subject_model

    return read_subject_model(seq.subject_dir)


def sequence_left_fix(seq: Sequence) -> bool | None:
    """The left-hand shapedirs fix to pose the sequence's left hand with: the one sequence.json records, else
    (older folders) the subject's "fix_left_shapedirs" when the hands use the subject's model, else None
    (decided again, articap.solvers.hand_models.left_shapedirs_fix)."""
    if seq.left_shapedirs_fix is not None:
        return bool(seq.left_shapedirs_fix["applied"])
    if seq.hand_model != "subject":
        return None
    from articap.pipelines.files.project import read_subject_left_fix

    return read_subject_left_fix(seq.subject_dir)


def load_hand_tracks(seq: Sequence) -> dict[str, HandTrackData]:
    """{side: HandTrackData} for the sides present in hands.npz ({} when it is absent)."""
    from articap.solvers.hand_models import load_hand_model

    if seq.hands_npz is None:
        return {}
    files = set(npz_keys(seq.hands_npz))
    sides = [s for s in SIDES if f"{s}_rot" in files]
    if not sides:
        return {}
    spec = sequence_hand_model(seq)
    left_fix = sequence_left_fix(seq) if "left" in sides else None
    T = seq.frames
    out = {}
    for side in sides:
        keys = [f"{side}_{k}" for k in ("rot", "pose", "trans", "shape", "valid")]
        a = read_npz(seq.hands_npz, keys)
        rot, pose, trans, shape, valid = (a[k] for k in keys)
        for k, arr, want in ((keys[0], rot, (T, 3)), (keys[1], pose, (T, 45)), (keys[2], trans, (T, 3)),
                             (keys[4], valid, (T,))):
            if arr.shape != want:
                raise ArticapError(f"{seq.hands_npz}: {k} has shape {arr.shape}, expected {want}")
        if shape.ndim != 1:
            raise ArticapError(f"{seq.hands_npz}: {keys[3]} has shape {shape.shape}, expected one vector (S,)")
        model = load_hand_model(spec, side, flat_hand_mean=False,
                                fix_left_shapedirs=left_fix if side == "left" else None)
        shown = valid.astype(bool)
        if f"{side}_bridged" in files:   # frames the sequence estimate bridged are shown and used, as the object's
            shown = shown | read_npz(seq.hands_npz, (f"{side}_bridged",))[f"{side}_bridged"].astype(bool)
        valid = shown & np.isfinite(rot).all(1) & np.isfinite(pose).all(1) & np.isfinite(trans).all(1)
        out[side] = HandTrackData(model=model, rot=rot.astype(np.float64), pose=pose.astype(np.float64),
                                  trans=trans.astype(np.float64), shape=shape.astype(np.float64), valid=valid)
    return out
