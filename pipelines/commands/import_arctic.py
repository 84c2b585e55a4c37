"""`articap import-arctic SEQ.object.npy SEQ.mano.npy --object OBJECT_DIR --subject SUBJECT_DIR --out DIR`:
ARCTIC's released files -> a solved-sequence folder (articap.pipelines.sequences), so contact labels and
fields can be regenerated for ARCTIC's own data without refitting.

Either file may be given alone (an object-only or hands-only sequence), at least one; they are told
apart by name (`*.object.npy`, `*.mano.npy`), and the sequence is named after them (box_use_01).
--object is needed with an object.npy, --subject with a mano.npy (a folder given without its file is
recorded in sequence.json all the same).

Object: a row [arti, rot, trans mm] poses ARCTIC's meshes; articap's canonical frame is taken to ARCTIC's
by the calibration's transform A (calib.json, or the axis object.json declares: the identity for ARCTIC's
own meshes), so the imported pose is the inverse of articap.capture.formats.arctic_export.arctic_rows:
R = R_arc A_R, t = t_arc + R_arc A_t. Hands: rot, pose (flat_hand_mean=False, as ARCTIC), trans metres,
shape, fitting_err (millimetres in ARCTIC's files, metres in hands.npz); _joints by the subject's model, a
MANO left hand with the shapedirs fix decided as articap.solvers.model_files says (subject.json
"fix_left_shapedirs", else compared with the subject's right model), printed and recorded in sequence.json.
Rows with NaN are invalid frames (valid False, NaN values). Frames are numbered from 0 at --rate (ARCTIC: 30).
Every input is checked before anything is written; the npz files are written together (atomic).
"""
from __future__ import annotations

from articap.pipelines.commands import out_folder

HELP = "import ARCTIC's <seq>.object.npy and/or <seq>.mano.npy as a solved-sequence folder"

OBJECT_SUFFIX = ".object.npy"
MANO_SUFFIX = ".mano.npy"


def add_arguments(parser) -> None:
    parser.add_argument("files", nargs="+", metavar="SEQ.object.npy|SEQ.mano.npy",
                        help="ARCTIC's object pose rows and/or MANO parameters of one sequence (one or both)")
    parser.add_argument("--object", dest="object_dir", default=None, metavar="OBJECT_DIR",
                        help="object folder (object.json with the meshes; calib.json or a declared \"axis\")")
    parser.add_argument("--subject", dest="subject_dir", default=None, metavar="SUBJECT_DIR",
                        help="subject folder whose subject.json \"model\" gives the hand model (MANO files or open)")
    parser.add_argument("--out", required=True, type=out_folder, metavar="DIR", help="output folder (the solved-sequence folder)")
    parser.add_argument("--rate", type=float, default=30.0, metavar="HZ", help="frame rate of the files (default 30)")


def run(args) -> int:
    result = import_arctic(args.files, object_dir=args.object_dir, subject_dir=args.subject_dir, out=args.out,
                           rate=args.rate)
    for line in result["summary"]:
        print(line)
    for path in result["written"]:
        print(f"wrote {path}")
    return 0


def _classify(files):
    from pathlib import Path

    from articap.errors import ArticapError

    found = {}
    for f in files:
        name = Path(f).name
        kind = "object" if name.endswith(OBJECT_SUFFIX) else "mano" if name.endswith(MANO_SUFFIX) else None
        if kind is None:
            raise ArticapError(f"{f}: cannot tell ARCTIC's object rows from its MANO parameters: name the file "
                               f"<sequence>{OBJECT_SUFFIX} or <sequence>{MANO_SUFFIX}")
        if kind in found:
            raise ArticapError(f"{f}: a second {kind}.npy ({found[kind]} is the first); give one sequence's files")
        found[kind] = Path(f)
    if len(files) > 2:
        raise ArticapError("give at most two files: <sequence>.object.npy and <sequence>.mano.npy")
    return found.get("object"), found.get("mano")


def _folder(path, flag: str, needed_by=None):
    """The folder given with `flag`, which must exist; None when not given and no file needs it."""
    from pathlib import Path

    from articap.errors import ArticapError

    if path is None:
        if needed_by is None:
            return None
        what = "OBJECT_DIR" if flag == "--object" else "SUBJECT_DIR"
        raise ArticapError(f"{needed_by}: {flag} {what} is needed with this file")
    p = Path(path)
    if not p.is_dir():
        raise ArticapError(f"{p}: the {flag} folder {'is not a folder' if p.exists() else 'does not exist'}")
    return p


def read_object_rows(path):
    """ARCTIC object.npy -> float64 (T, 7); CaptureFormatError naming the file when it is not one."""
    import numpy as np

    from articap.errors import CaptureFormatError
    from articap.pipelines.object_files import NPZ_ERRORS

    try:
        rows = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise CaptureFormatError(f"{path}: no such file") from None
    except NPZ_ERRORS + (SyntaxError, TypeError) as e:   # truncated / damaged: numpy's header and data errors
        raise CaptureFormatError(f"{path}: not a readable .npy ({type(e).__name__}: {' '.join(str(e).split())})") from None
    if not isinstance(rows, np.ndarray) or rows.dtype.kind != "f" or rows.ndim != 2 or rows.shape[1] != 7:
        raise CaptureFormatError(f"{path}: expected ARCTIC's float (T, 7) rows [arti, rot (3), trans (3, mm)], got "
                                 f"{getattr(rows, 'dtype', type(rows).__name__)} {getattr(rows, 'shape', '')}")
    return rows.astype(np.float64)


def read_mano(path) -> dict:
    """ARCTIC mano.npy -> {side: {"rot", "pose", "trans", "shape", "fitting_err" (mm)}} float64, checked."""
    import numpy as np

    from articap.capture.formats.arctic import load_pickled_npy
    from articap.errors import CaptureFormatError

    d = load_pickled_npy(path)
    if not isinstance(d, dict) or not set(d) & {"left", "right"}:
        raise CaptureFormatError(f"{path}: not ARCTIC's MANO parameters (a pickled dict with 'left'/'right')")
    out, T = {}, None
    for side in ("left", "right"):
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


def object_pose_from_rows(rows, calib):
    """Invert arctic_rows: ARCTIC rows (T, 7) -> (arti, R (T,3,3), trans (T,3) m, valid) in articap's canonical
    frame of an object with this calibration (None: rigid, identity transform, arti 0)."""
    import numpy as np

    from articap.capture.formats.arctic_export import solution_from_arctic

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


def import_arctic(files, *, object_dir=None, subject_dir=None, out, rate: float = 30.0) -> dict:
    """The command as a function -> {"written": [paths], "summary": [lines], "frames": T, "name": str}."""
    import warnings
    from pathlib import Path

    import numpy as np

    from articap.capture.formats.atomic import atomic_paths
    from articap.errors import ArticapError, ModelError
    from articap.geometry.rotations import matrix_to_axis_angle
    from articap.pipelines.object_files import check_output
    from articap.pipelines.project_files import load_calibration, load_object, read_subject_left_fix, read_subject_model
    from articap.pipelines.sequences import HANDS_NPZ, KEEP, OBJECT_NPZ, check_sequence_output, update_sequence
    from articap.solvers.hand_models import left_shapedirs_fix, load_hand_model
    from articap.solvers.lbs import forward

    if not (np.isfinite(rate) and rate > 0):
        raise ArticapError(f"--rate must be a positive number (Hz), got {rate}")
    object_npy, mano_npy = _classify(list(files))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ArticapError(f"{out}: --out must be a folder, this is an existing file")
    names = {}
    for p, suffix in ((object_npy, OBJECT_SUFFIX), (mano_npy, MANO_SUFFIX)):
        if p is not None:
            names[p] = p.name[: -len(suffix)] or p.name
    name = next(iter(names.values()))
    if len(set(names.values())) > 1:
        warnings.warn(f"{mano_npy}: named for sequence {names[mano_npy]}, the object file for {name}; using {name}")

    arrays_obj = arrays_hands = left_fix = None
    summary, T = [], {}
    # a folder given without its file is still recorded in sequence.json (and must exist)
    obj_dir = _folder(object_dir, "--object", object_npy)
    subj_dir = _folder(subject_dir, "--subject", mano_npy)
    if object_npy is not None:
        rows = read_object_rows(object_npy)
        obj = load_object(obj_dir)
        cal = load_calibration(obj_dir, obj)
        arti, R, t, valid = object_pose_from_rows(rows, cal)
        rot = np.where(valid[:, None], matrix_to_axis_angle(np.where(valid[:, None, None], R, np.eye(3))), np.nan)
        arrays_obj = {"arti": arti, "rot": rot, "trans": t, "valid": valid, "residual_mm": np.full(len(rows), np.nan),
                      "capture": np.array(name)}
        T[object_npy] = len(rows)
        summary.append(f"object {obj.name}: {int(valid.sum())} of {len(rows)} frames valid")
    if mano_npy is not None:
        hands = read_mano(mano_npy)
        spec = read_subject_model(subj_dir)
        # a MANO left hand: subject.json's "fix_left_shapedirs", else compared with its right model (None: open)
        if "left" in hands:
            left_fix = left_shapedirs_fix(spec, fix_left_shapedirs=read_subject_left_fix(subj_dir))
        arrays_hands = {}
        for side, h in hands.items():
            model = load_hand_model(spec, side, flat_hand_mean=False,
                                    fix_left_shapedirs=left_fix.applied if side == "left" and left_fix else None)
            n = len(h["rot"])
            ok = np.isfinite(h["rot"]).all(1) & np.isfinite(h["pose"]).all(1) & np.isfinite(h["trans"]).all(1)
            joints = np.full((n, model.n_joints + len(model.tip_vertices), 3), np.nan)
            if h["pose"].shape[1] + 3 != 3 * model.n_joints:
                raise ModelError(f"{mano_npy}: {side} pose has {h['pose'].shape[1] + 3} numbers, model {model.name} "
                                 f"takes {3 * model.n_joints}")
            if len(h["shape"]) > model.n_shape or not np.isfinite(h["shape"]).all():
                raise ModelError(f"{mano_npy}: {side} shape has {len(h['shape'])} coefficients (finite?), model "
                                 f"{model.name} takes at most {model.n_shape}")
            if ok.any():
                joints[ok] = forward(model, np.concatenate([h["rot"][ok], h["pose"][ok]], 1), h["shape"],
                                     h["trans"][ok]).joints
            nan = lambda a: np.where(ok.reshape((-1,) + (1,) * (a.ndim - 1)), a, np.nan)
            arrays_hands.update({f"{side}_rot": nan(h["rot"]), f"{side}_pose": nan(h["pose"]),
                                 f"{side}_trans": nan(h["trans"]), f"{side}_shape": h["shape"],
                                 f"{side}_joints": joints, f"{side}_valid": ok,
                                 f"{side}_fitting_err": nan(h["fitting_err"] / 1000.0)})
            T[mano_npy] = n
            summary.append(f"{side} hand ({model.name}): {int(ok.sum())} of {n} frames valid"
                           + (f"; shapedirs x rows {'negated' if left_fix.applied else 'kept'} ({left_fix.why})"
                              if side == "left" and left_fix else ""))
    if len(set(T.values())) > 1:
        raise ArticapError(f"{object_npy}: {T[object_npy]} frames, but {mano_npy} has {T[mano_npy]}; "
                           "they are not the same sequence")
    frames = next(iter(T.values()))
    check_output(out, name)
    check_sequence_output(out, name, frames)

    targets = ([out / OBJECT_NPZ] if arrays_obj is not None else []) + ([out / HANDS_NPZ] if arrays_hands else [])
    with atomic_paths(*targets) as tmps:
        for tmp, arrays in zip(tmps, [a for a in (arrays_obj, arrays_hands) if a]):
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
    seq = update_sequence(out, name=name, rate=rate, first_frame=0, frames=frames,
                          object_dir=KEEP if obj_dir is None else obj_dir,
                          subject_dir=KEEP if subj_dir is None else subj_dir,
                          hand_model="subject" if subj_dir is not None else KEEP,
                          left_shapedirs_fix=KEEP if mano_npy is None else None if left_fix is None else left_fix.to_dict())
    return {"written": [*targets, seq], "summary": summary, "frames": frames, "name": name}
