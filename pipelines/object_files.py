"""Outputs of the object solve: OUT/object.npz and the ARCTIC <capture>.object.npy (atomic writes), and the
capture side of the object stages (reading an object's marker columns). The project's own files (object.json,
calib.json) are articap.pipelines.project_files."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from articap.errors import ArticapError


def save_solution(out_dir, stem: str, solution, calibration) -> tuple[Path, Path]:
    """Write OUT/object.npz (arti, rot, trans, valid, residual_mm, rejected, labels, capture = stem) and
    OUT/<stem>.object.npy (ARCTIC float32 (T, 7)), atomically and together (both or neither)."""
    from articap.capture.formats.arctic_export import arctic_rows
    from articap.capture.formats.atomic import atomic_paths

    out_dir = Path(out_dir)
    check_output(out_dir, stem)
    npz, npy = out_dir / "object.npz", out_dir / f"{stem}.object.npy"
    rows = arctic_rows(solution, calibration)
    with atomic_paths(npz, npy) as (tmp_npz, tmp_npy):   # both or neither: never a new npz beside an old npy
        with open(tmp_npz, "wb") as f:
            np.savez(f, arti=solution.arti, rot=solution.rot, trans=solution.trans, valid=solution.valid,
                     residual_mm=solution.residual_mm, rejected=solution.rejected,
                     labels=np.array(solution.labels, dtype=str), capture=np.array(stem))
        with open(tmp_npy, "wb") as f:
            np.save(f, rows)
    return npz, npy


def check_output(out_dir, stem: str) -> None:
    """Refuse to replace OUT/object.npz of another capture: a loop writing every take into one folder
    would keep only the last take's solution, beside every take's .object.npy."""
    npz = Path(out_dir) / "object.npz"
    if not npz.is_file():
        return
    try:
        with np.load(npz, allow_pickle=False) as z:
            owner = str(z["capture"]) if "capture" in z.files else None
    except Exception:  # noqa: BLE001 - an unreadable old file is replaced like any half-written one
        return
    if owner is not None and owner != stem:
        raise ArticapError(f"{npz}: holds the solution of capture {owner}; give {stem} its own output folder "
                           f"(e.g. --out {Path(out_dir) / stem})")


def capture_stem(path) -> str:
    """Capture file name without its extension (box_use_01.c3d -> box_use_01; 2024.05.01_take.c3d ->
    2024.05.01_take: only the extension goes, or takes named by date would share one output name)."""
    return Path(path).stem


def object_positions(obj, capture_path, topic=None):
    """Read a capture and take the object's marker columns; warns about markers absent from it.
    -> (positions (T, M, 3) metres, MarkerStream)."""
    from articap.capture.formats import read_markers
    from articap.solvers.object_solve import check_marker_scale, stream_positions

    stream = read_markers(capture_path, topic=topic)
    pos, missing = stream_positions(obj, stream)
    if missing:
        warnings.warn(f"{capture_path}: object {obj.name}: markers {missing} are not in the capture; solving without them")
    check_marker_scale(obj, pos, str(capture_path))
    return pos, stream
