"""One entry point for hand models: the embedded open hand or a licensed MANO file, by one setting."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from os import PathLike
from pathlib import Path

from articap.capture.layout import SIDES
from articap.errors import ModelError

from .lbs import LBSModel
from .model_files import LeftShapedirsFix, load_mano, mano_left_fix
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
    fix_left_shapedirs : MANO left-hand shape-basis fix, see articap.solvers.model_files: True / False as
           decided (the subject's "fix_left_shapedirs", or left_shapedirs_fix(spec).applied); None decides it
           as left_shapedirs_fix does (compared with the right model of the same spec, else the heuristic)
    Raises ModelError (naming the file and where to get MANO) when a file is missing or unreadable.
    """
    if side not in SIDES:
        raise ModelError(f"hand model: side must be 'right' or 'left', got {side!r}")
    if isinstance(spec, Mapping) and side not in spec:
        raise ModelError(f"hand model: no {side!r} entry in the model setting {dict(spec)!r}")
    path = _mano_file(spec, side)
    if path is None:
        model = open_hand(side, flat_hand_mean=flat_hand_mean)
        if n_shape < model.n_shape:
            model = replace(model, shapedirs=model.shapedirs[:, :, :n_shape])
        return model
    right = _right_file(spec, path) if side == "left" and fix_left_shapedirs is None else None
    return load_mano(path, side, flat_hand_mean=flat_hand_mean, n_shape=n_shape,
                     fix_left_shapedirs=fix_left_shapedirs, right=right)


def left_shapedirs_fix(spec: str | PathLike | Mapping | None, *,
                       fix_left_shapedirs: bool | None = None) -> LeftShapedirsFix | None:
    """The left-hand shapedirs fix for the left model of `spec` (as load_hand_model takes it), decided as
    articap.solvers.model_files describes: fix_left_shapedirs (the subject's explicit choice) wins, else a
    comparison with the right model of the same spec (its "right" entry, MANO_RIGHT of a folder, or a
    MANO_RIGHT file beside a lone left file), else the heuristic with a warning. None when the left model is
    not a MANO file (the open hand has no such fix) or spec names no left model. Load the left hand with
    load_hand_model(spec, "left", fix_left_shapedirs=<the result>.applied) to use this decision."""
    if isinstance(spec, Mapping) and "left" not in spec:
        return None
    path = _mano_file(spec, "left")
    if path is None:
        return None
    return mano_left_fix(path, None if fix_left_shapedirs is not None else _right_file(spec, path),
                         override=fix_left_shapedirs)


def _is_open(spec) -> bool:
    return spec is None or (isinstance(spec, str) and spec.strip().lower() == "open")


def _mano_file(spec, side: str) -> Path | None:
    """The MANO file of `side` named by spec (a folder's file found by its standard names), None for the
    open hand; a file that is not there is returned all the same (load_mano reports it)."""
    if isinstance(spec, Mapping):
        spec = spec.get(side)
    if _is_open(spec):
        return None
    path = Path(spec).expanduser()
    if path.is_dir():
        for name in (f"MANO_{side.upper()}.pkl", f"MANO_{side.upper()}.npz", f"mano_{side}.pkl", f"mano_{side}.npz"):
            if (path / name).is_file():
                return path / name
        return path / f"MANO_{side.upper()}.pkl"  # reported as not found
    return path


def _right_file(spec, left: Path) -> Path | None:
    """The right-hand MANO file to compare the left file `left` with: the subject's right model whatever its
    name (a mapping's "right"; a folder's MANO_RIGHT), else a MANO_RIGHT file beside the left one (None:
    nothing to compare with)."""
    if isinstance(spec, Mapping) and not _is_open(spec.get("right")):
        return _mano_file(spec, "right")   # named by the subject: must be readable
    if not isinstance(spec, Mapping) and Path(spec).expanduser().is_dir():
        right = _mano_file(spec, "right")
        if right.is_file():
            return right
    return None   # load_mano / mano_left_fix look beside the left file
