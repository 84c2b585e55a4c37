"""Outputs of the object solve: OUT/object.npz and the ARCTIC <capture>.object.npy (atomic writes), and the
capture side of the object stages (reading an object's marker columns). The project's own files (object.json,
calib.json) are articap.pipelines.files.project."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from articap.errors import ArticapError, MarkerDataError
from articap.pipelines.files.provenance import NPZ_ERRORS, check_same_capture, check_same_entity  # noqa: F401  (NPZ_ERRORS: its old home)


def save_solution(out_dir, stem: str, solution, calibration, *, provenance: dict | None = None,
                  export_rate: float | None = None) -> tuple[Path, Path]:
    """Write OUT/object.npz (arti, rot, trans, valid, residual_mm, rejected, labels, capture = stem, and the
    provenance keys when given: articap.pipelines.files.provenance.capture_provenance) and OUT/<stem>.object.npy
    (ARCTIC float32 (T, 7)), atomically and together (both or neither).

    export_rate : Hz of the .object.npy (articap.pipelines.files.arctic, slerp); None keeps the capture's rate.
        Resampling needs the capture's rate, provenance["rate"]. object.npz always keeps every capture row.
    """
    from articap.capture.formats.arctic_export import arctic_rows
    from articap.capture.formats.atomic import atomic_paths

    out_dir = Path(out_dir)
    check_output(out_dir, stem, provenance)
    npz, npy = out_dir / "object.npz", out_dir / f"{stem}.object.npy"
    rows = arctic_rows(solution, calibration)
    if export_rate is not None:
        from articap.pipelines.files.arctic import resample_object_rows

        if provenance is None:
            raise ArticapError(f"{npy}: resampling to {export_rate:g} Hz needs the capture's rate (provenance)")
        rows = resample_object_rows(rows, float(provenance["rate"]), export_rate)
    with atomic_paths(npz, npy) as (tmp_npz, tmp_npy):   # both or neither: never a new npz beside an old npy
        with open(tmp_npz, "wb") as f:
            np.savez(f, arti=solution.arti, rot=solution.rot, trans=solution.trans, valid=solution.valid,
                     residual_mm=solution.residual_mm, rejected=solution.rejected,
                     labels=np.array(solution.labels, dtype=str), capture=np.array(stem), **(provenance or {}))
        with open(tmp_npy, "wb") as f:
            np.save(f, rows)
    return npz, npy


def check_output(out_dir, stem: str, provenance: dict | None = None) -> None:
    """Refuse to write into OUT a solution of another capture or another object than the one there: a loop
    writing every take into one folder would keep only the last take's solution, beside every take's
    .object.npy. With provenance (capture_provenance's keys) the capture is compared by the file's sha256
    (object.npz and hands.npz), else by capture name."""
    check_same_capture(out_dir, provenance or {}, stem=stem)
    if provenance is not None:
        check_same_entity(Path(out_dir) / "object.npz", str(provenance["entity"]))


def capture_stem(path) -> str:
    """Capture file name without its extension (box_use_01.c3d -> box_use_01; 2024.05.01_take.c3d ->
    2024.05.01_take: only the extension goes, or takes named by date would share one output name)."""
    return Path(path).stem


def object_positions(obj, capture_path, topic=None, *, allow_missing: bool = False):
    """Read a capture and take the object's marker columns. A marker of object.json absent from the capture is
    a LayoutError listing it with the closest capture labels, unless allow_missing (then a warning).
    -> (positions (T, M, 3) metres, MarkerStream)."""
    from articap.capture.formats import read_markers
    from articap.capture.layout import check_labels
    from articap.solvers.object_solve import check_marker_scale, stream_positions

    stream = read_markers(capture_path, topic=topic)
    check_labels(obj.marker_labels, stream.labels, where=str(capture_path), owner=f"object {obj.name} (object.json)",
                 allow_missing=allow_missing)
    pos, missing = stream_positions(obj, stream)
    if missing:
        warnings.warn(f"{capture_path}: object {obj.name}: markers {missing} are not in the capture; solving without them")
    check_marker_scale(obj, pos, str(capture_path))
    return pos, stream


def capture_truth(path, obj, pos) -> dict:
    """The simulated ground truth (articap.sim.captures.load_truth) of this very capture, or a MarkerDataError:
    errors against another capture's truth (same length, other object or take) would print confident nonsense.

    obj : the ArticulatedObject ; pos : (T, M, 3) metres, the capture's columns of obj (object_positions)
    """
    from articap.sim.captures import load_truth

    truth = load_truth(path)
    labels = [str(s) for s in truth["labels"]]
    lacking = [s for s in obj.marker_labels if s not in labels]
    if lacking:
        raise MarkerDataError(f"{path}: truth of markers {labels[:4]}..., not of object {obj.name} (lacks {lacking})")
    ideal = np.asarray(truth["markers"], dtype=np.float64)
    if ideal.shape[0] != len(pos):
        raise MarkerDataError(f"{path}: truth has {ideal.shape[0]} frames, the capture {len(pos)}")
    ideal = ideal[:, [labels.index(s) for s in obj.marker_labels]]
    d = np.linalg.norm(pos - ideal, axis=-1)
    gap = float(np.nanmedian(d)) if np.isfinite(d).any() else float("nan")
    if not gap < 0.01:   # measurement noise is ~0.5 mm; another take is decimetres off
        raise MarkerDataError(f"{path}: truth is not of this capture (its markers lie a median {gap * 1000:.0f} mm "
                              f"from the captured ones)")
    return truth
