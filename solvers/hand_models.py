"""One entry point for hand models: the embedded open hand or a licensed MANO file, by one setting."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from os import PathLike
from pathlib import Path

from articap.capture.layout import SIDES
from articap.errors import ModelError

from .lbs import LBSModel
from .model_files import load_mano
from .open_hand import open_hand


def load_hand_model(spec: str | PathLike | Mapping | None, side: str, *, flat_hand_mean: bool = True,
                    n_shape: int = 10, fix_left_shapedirs: bool | None = None) -> LBSModel:
    """The hand model for one side.

    spec : "open" (or None): the procedural open hand, no file needed;
           a MANO file (.pkl as distributed or cleaned, or .npz);
           a folder holding MANO_RIGHT.pkl / MANO_LEFT.pkl (or .npz);
           a mapping {"right": spec, "left": spec} as in subject.json's "model"
    side : "right" or "left"
    flat_hand_mean : True -> zero pose is the flat hand; False -> pose_mean is MANO's hands_mean
           (the open hand: its RELAXED_POSE), the convention of ARCTIC's data
    n_shape : shape components kept (both models have 10)
    fix_left_shapedirs : MANO left-hand shape-basis fix, see articap.solvers.model_files (None = automatic)
    Raises ModelError (naming the file and where to get MANO) when a file is missing or unreadable.
    """
    if side not in SIDES:
        raise ModelError(f"hand model: side must be 'right' or 'left', got {side!r}")
    if isinstance(spec, Mapping):
        if side not in spec:
            raise ModelError(f"hand model: no {side!r} entry in the model setting {dict(spec)!r}")
        spec = spec[side]
    if spec is None or (isinstance(spec, str) and spec.strip().lower() == "open"):
        model = open_hand(side, flat_hand_mean=flat_hand_mean)
        if n_shape < model.n_shape:
            model = replace(model, shapedirs=model.shapedirs[:, :, :n_shape])
        return model
    path = Path(spec).expanduser()
    if path.is_dir():
        for name in (f"MANO_{side.upper()}.pkl", f"MANO_{side.upper()}.npz", f"mano_{side}.pkl", f"mano_{side}.npz"):
            if (path / name).is_file():
                path = path / name
                break
        else:
            path = path / f"MANO_{side.upper()}.pkl"  # reported as not found below
    return load_mano(path, side, flat_hand_mean=flat_hand_mean, n_shape=n_shape,
                     fix_left_shapedirs=fix_left_shapedirs)
