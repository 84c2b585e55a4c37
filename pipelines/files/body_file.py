"""body.npz of a solved-sequence folder: a body's per-frame fit, written atomically, read with the folder's
one message for a damaged or foreign file (articap.pipelines.files.npz)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from articap.capture.formats.atomic import atomic_path
from articap.errors import ArticapError
from articap.pipelines.files.npz import read_npz

BODY_FILE = "body.npz"
#: body_pose (T, 3 J) axis-angle rad; body_trans (T, 3) m; body_shape (S,); body_joints (T, J + K, 3) m;
#: body_valid (T,); body_fitting_err (T,) m; body_model (name); body_model_spec ("open" or the model file);
#: body_joint_names (J,); body_labels (M,) and body_residual (T, M, 3) m, fitted minus observed
BODY_KEYS = ("body_pose", "body_trans", "body_shape", "body_joints", "body_valid", "body_fitting_err",
             "body_model", "body_model_spec", "body_joint_names")


def body_arrays(fit, model_spec: str) -> dict:
    """A BodyFit (articap.solvers.body_fit) as body.npz's arrays."""
    return {"body_pose": fit.pose, "body_trans": fit.trans, "body_shape": fit.shape, "body_joints": fit.joints,
            "body_valid": fit.valid, "body_fitting_err": fit.fitting_err, "body_model": np.array(fit.model),
            "body_model_spec": np.array(str(model_spec)), "body_joint_names": np.array(fit.joint_names, dtype=str),
            "body_labels": np.array(fit.labels, dtype=str), "body_residual": fit.residual}


def save_body(out_dir, arrays: dict, *, provenance: dict | None = None) -> Path:
    """Write OUT/body.npz from body_arrays (or a truth's arrays with at least BODY_KEYS), atomically."""
    missing = [k for k in BODY_KEYS if k not in arrays]
    if missing:
        raise ArticapError(f"{out_dir}: body arrays lack {missing}")
    path = Path(out_dir) / BODY_FILE
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays, **(provenance or {}))
    except OSError as e:
        raise ArticapError(f"{path}: cannot write ({e.strerror or e})") from None
    return path


def read_body(path, *, absent_ok: bool = False) -> dict | None:
    """body.npz's arrays (every key it holds; BODY_KEYS checked), None when absent and absent_ok."""
    path = Path(path)
    if path.is_dir():
        path = path / BODY_FILE
    out = read_npz(path, None, absent_ok=absent_ok)
    if out is None:
        return None
    missing = [k for k in BODY_KEYS if k not in out]
    if missing:
        raise ArticapError(f"{path}: lacks {missing}")
    return out
