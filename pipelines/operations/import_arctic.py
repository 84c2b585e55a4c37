"""The import-arctic verb: ARCTIC's released numbers -> the arrays of a solved-sequence folder
(articap.pipelines.files.sequence_folder), so contact labels and fields can be regenerated for ARCTIC's own
data without refitting. `import_arctic(name, ...)` takes them loaded and returns the arrays; the command
(articap.pipelines.cli.import_arctic) reads the files, checks the output folder and writes it.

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
Every input is checked before anything is written; the command writes the npz files together (atomic).
"""
from __future__ import annotations

from articap.capture.formats.arctic import object_pose_from_rows

OBJECT_SUFFIX = ".object.npy"
MANO_SUFFIX = ".mano.npy"


def import_arctic(name: str, *, rows=None, obj=None, calibration=None, mano=None, model=None,
                  fix_left_shapedirs=None, sources=None) -> dict:
    """ARCTIC's loaded numbers -> the arrays of a solved-sequence folder, with every check and warning of the
    verb; nothing is read or written here (`articap import-arctic` reads the files and writes the folder).

    name : the sequence's name; rows : ARCTIC's object rows (T, 7) with obj (a loaded Object) and calibration;
    mano : {side: {"rot", "pose", "trans", "shape", "fitting_err"}} as read_mano gives, with model (the
    subject's "model" spec) and fix_left_shapedirs (subject.json's choice, or None); sources : {"object",
    "mano", "subject"} the files and folder the numbers came from, named in the messages.
    -> {"object": object.npz's arrays or None, "hands": hands.npz's or None, "left_fix": LeftShapedirsFix or
    None, "frames": T, "summary": [lines]}."""
    import warnings

    import numpy as np

    from articap.errors import ArticapError, ModelError
    from articap.geometry.rotations import matrix_to_axis_angle
    from articap.solvers.hand_models import left_shapedirs_fix, load_hand_model
    from articap.solvers.lbs import forward

    sources = sources or {}
    object_npy, mano_npy = sources.get("object", "object rows"), sources.get("mano", "MANO parameters")
    if rows is None and mano is None:
        raise ArticapError("give ARCTIC's object rows, its MANO parameters, or both")
    arrays_obj = arrays_hands = left_fix = None
    open_sides = []   # hands posed on the open hand
    summary, T = [], {}
    if rows is not None:
        arti, R, t, valid = object_pose_from_rows(rows, calibration)
        rot = np.where(valid[:, None], matrix_to_axis_angle(np.where(valid[:, None, None], R, np.eye(3))), np.nan)
        arrays_obj = {"arti": arti, "rot": rot, "trans": t, "valid": valid, "residual_mm": np.full(len(rows), np.nan),
                      "capture": np.array(name)}
        T[object_npy] = len(rows)
        summary.append(f"object {obj.name}: {int(valid.sum())} of {len(rows)} frames valid")
    if mano is not None:
        # a MANO left hand: subject.json's "fix_left_shapedirs", else compared with its right model (None: open)
        if "left" in mano:
            left_fix = left_shapedirs_fix(model, fix_left_shapedirs=fix_left_shapedirs)
        arrays_hands = {}
        for side, h in mano.items():
            m = load_hand_model(model, side, flat_hand_mean=False,
                                fix_left_shapedirs=left_fix.applied if side == "left" and left_fix else None)
            if m.name == "open":
                open_sides.append(side)
            n = len(h["rot"])
            ok = np.isfinite(h["rot"]).all(1) & np.isfinite(h["pose"]).all(1) & np.isfinite(h["trans"]).all(1)
            joints = np.full((n, m.n_joints + len(m.tip_vertices), 3), np.nan)
            if h["pose"].shape[1] + 3 != 3 * m.n_joints:
                raise ModelError(f"{mano_npy}: {side} pose has {h['pose'].shape[1] + 3} numbers, model {m.name} "
                                 f"takes {3 * m.n_joints}")
            if len(h["shape"]) > m.n_shape or not np.isfinite(h["shape"]).all():
                raise ModelError(f"{mano_npy}: {side} shape has {len(h['shape'])} coefficients (finite?), model "
                                 f"{m.name} takes at most {m.n_shape}")
            if ok.any():
                joints[ok] = forward(m, np.concatenate([h["rot"][ok], h["pose"][ok]], 1), h["shape"],
                                     h["trans"][ok]).joints
            nan = lambda a: np.where(ok.reshape((-1,) + (1,) * (a.ndim - 1)), a, np.nan)
            arrays_hands.update({f"{side}_rot": nan(h["rot"]), f"{side}_pose": nan(h["pose"]),
                                 f"{side}_trans": nan(h["trans"]), f"{side}_shape": h["shape"],
                                 f"{side}_joints": joints, f"{side}_valid": ok,
                                 f"{side}_fitting_err": nan(h["fitting_err"] / 1000.0)})
            T[mano_npy] = n
            summary.append(f"{side} hand ({m.name}): {int(ok.sum())} of {n} frames valid"
                           + (f"; shapedirs x rows {'negated' if left_fix.applied else 'kept'} ({left_fix.why})"
                              if side == "left" and left_fix else ""))
    if len(set(T.values())) > 1:
        raise ArticapError(f"{object_npy}: {T[object_npy]} frames, but {mano_npy} has {T[mano_npy]}; "
                           "they are not the same sequence")
    if arrays_hands and open_sides:   # said once every input passed its checks: an error stays one line
        warnings.warn(f"{mano_npy}: posed on articap's open hand ({' and '.join(open_sides)}, the subject's "
                      f"\"model\"); ARCTIC's MANO numbers on the open hand are not MANO's hands (other shapes, "
                      f"joints and vertices): give a MANO model in {sources.get('subject', 'the subject')}/"
                      f"subject.json, \"model\": {{\"left\": \"MANO_LEFT.pkl\", \"right\": \"MANO_RIGHT.pkl\"}}")
    return {"object": arrays_obj, "hands": arrays_hands, "left_fix": left_fix, "frames": next(iter(T.values())),
            "summary": summary}
