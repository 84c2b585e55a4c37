"""File edge of the object stages: calib.json, object.npz and the ARCTIC object.npy (atomic writes)."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from articap.errors import ArticapError, CalibrationError

CALIB_NAME = "calib.json"


def save_calibration(object_dir, calibration) -> Path:
    """Write OBJECT_DIR/calib.json atomically; returns its path."""
    from articap.capture.formats.atomic import write_text

    path = Path(object_dir) / CALIB_NAME
    write_text(path, json.dumps(calibration.to_dict(), indent=2) + "\n")
    return path


def load_calibration(object_dir, obj=None):
    """Read OBJECT_DIR/calib.json -> AxisCalibration, or None for a rigid object (a calib.json there is ignored)."""
    from articap.calib.axis import AxisCalibration

    path = Path(object_dir) / CALIB_NAME
    if obj is not None and obj.is_rigid:
        return None
    try:
        spec = json.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no axis calibration for this articulated object; "
                               f"run `articap calibrate {object_dir} CALIBRATION_CAPTURE` first") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CalibrationError(f"{path}: not valid JSON ({e})") from None
    except OSError as e:
        raise CalibrationError(f"{path}: cannot read the calibration ({e.strerror or e})") from None
    if not isinstance(spec, dict):
        raise CalibrationError(f"{path}: expected a JSON object")
    cal = AxisCalibration.from_dict(spec, where=str(path))
    if obj is not None and cal.moving_rest:
        # a calib.json copied from another object, or an object.json edited since: its axis is meaningless here
        ours = set(obj.labels_of("moving"))
        if not ours & set(cal.moving_rest):
            raise CalibrationError(f"{path}: calibrated for moving markers {sorted(cal.moving_rest)}, but object "
                                   f"{obj.name} has {sorted(ours)}; recalibrate with `articap calibrate {object_dir} "
                                   f"CALIBRATION_CAPTURE`")
    return cal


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
