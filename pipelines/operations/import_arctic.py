"""The import-arctic verb: ARCTIC's released files -> a solved-sequence folder (articap.pipelines.files.sequence_folder), so contact labels and
fields can be regenerated for ARCTIC's own data without refitting.

Either file may be given alone (an object-only or hands-only sequence), at least one; they are told
apart by name (`*.object.npy`, `*.mano.npy`), and the sequence is named after them (box_use_01).
--object is needed with an object.npy, --subject with a mano.npy (a folder given without its file is
recorded in sequence.json all the same).

Object: a row [arti, rot, trans mm] poses ARCTIC's meshes; articap's canonical frame is taken to ARCTIC's
by the calibration's transform A (calib.json, or the axis object.json declares: the identity for ARCTIC's
own meshes), so the imported pose is the inverse of articap.capture.formats.arctic.arctic_rows:
R = R_arc A_R, t = t_arc + R_arc A_t. Hands: rot, pose (flat_hand_mean=False, as ARCTIC), trans metres,
shape, fitting_err (millimetres in ARCTIC's files, metres in hands.npz); _joints by the subject's model, a
MANO left hand with the shapedirs fix decided as articap.solvers.model_files says (subject.json
"fix_left_shapedirs", else compared with the subject's right model), printed and recorded in sequence.json.
Rows with NaN are invalid frames (valid False, NaN values). Frames are numbered from 0 at --rate (ARCTIC: 30).
Every input is checked before anything is written; the npz files are written together (atomic).
"""
from __future__ import annotations

from articap.capture.formats.arctic import object_pose_from_rows, read_mano, read_object_rows

OBJECT_SUFFIX = ".object.npy"
MANO_SUFFIX = ".mano.npy"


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


def import_arctic(files, *, object_dir=None, subject_dir=None, out, rate: float = 30.0) -> dict:
    """The command as a function -> {"written": [paths], "summary": [lines], "frames": T, "name": str}."""
    import warnings
    from pathlib import Path

    import numpy as np

    from articap.capture.formats.atomic import atomic_paths
    from articap.errors import ArticapError, ModelError
    from articap.geometry.rotations import matrix_to_axis_angle
    from articap.pipelines.files.project import load_calibration, load_object, read_subject_left_fix, read_subject_model
    from articap.pipelines.files.sequence_folder import (
        HANDS_NPZ,
        KEEP,
        OBJECT_NPZ,
        check_sequence_output,
        update_sequence,
    )
    from articap.pipelines.files.solutions import check_output, write_hands_npz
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
    open_sides = []   # hands posed on the open hand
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
            if model.name == "open":
                open_sides.append(side)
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
    if arrays_hands and open_sides:   # said once every input passed its checks: an error stays one line
        warnings.warn(f"{mano_npy}: posed on articap's open hand ({' and '.join(open_sides)}, the subject's "
                      f"\"model\"); ARCTIC's MANO numbers on the open hand are not MANO's hands (other shapes, "
                      f"joints and vertices): give a MANO model in {subj_dir}/subject.json, \"model\": {{\"left\": "
                      f"\"MANO_LEFT.pkl\", \"right\": \"MANO_RIGHT.pkl\"}}")

    files = {}
    if arrays_obj is not None:
        files[out / OBJECT_NPZ] = lambda fh: np.savez(fh, **arrays_obj)
    if arrays_hands:
        files[out / HANDS_NPZ] = lambda fh: write_hands_npz(fh, arrays_hands)
    targets = list(files)
    with atomic_paths(*targets) as tmps:
        for tmp, write in zip(tmps, files.values()):
            with open(tmp, "wb") as fh:
                write(fh)
    seq = update_sequence(out, name=name, rate=rate, first_frame=0, frames=frames,
                          object_dir=KEEP if obj_dir is None else obj_dir,
                          subject_dir=KEEP if subj_dir is None else subj_dir,
                          hand_model="subject" if subj_dir is not None else KEEP,
                          left_shapedirs_fix=KEEP if mano_npy is None else None if left_fix is None else left_fix.to_dict())
    return {"written": [*targets, seq], "summary": summary, "frames": frames, "name": name}
