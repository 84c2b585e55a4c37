"""The body model a subject names: "open" (articap.solvers.open_body, no licence) or a SMPL-X .npz of the
user's own (articap.solvers.model_files.load_smplx; licensed, never shipped or downloaded)."""
from __future__ import annotations

from pathlib import Path

from articap.errors import ModelError

from .lbs import LBSModel


def load_body_model(spec: str) -> LBSModel:
    """spec : "open" or the path of an SMPL-X-layout .npz (v_template, shapedirs, posedirs, J_regressor,
    weights, f, kintree_table) -> LBSModel with side None. ModelError (one line) when it cannot be had."""
    if str(spec).strip().lower() == "open":
        try:
            from .open_body import open_body
        except ImportError:
            raise ModelError("the open body model is not in this articap build; give the path of a SMPL-X .npz "
                             "as subject.json's body \"model\"") from None
        return open_body()
    path = Path(spec)
    if not path.is_file():
        raise ModelError(f"{path}: no such body model file (subject.json's body \"model\": \"open\" or a SMPL-X .npz)")
    from .model_files import load_smplx

    return load_smplx(path)
