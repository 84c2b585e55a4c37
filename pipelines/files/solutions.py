"""The solutions of a solved-sequence folder, written atomically: object.npz with the ARCTIC
<capture>.object.npy (save_solution), hands.npz with the ARCTIC <capture>.mano.npy (save_hands), and the
check that keeps one folder to one capture and one object (check_output)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from articap.capture.formats.atomic import atomic_paths
from articap.errors import ArticapError
from articap.pipelines.files.provenance import check_same_capture, check_same_entity


def save_solution(out_dir, stem: str, solution, calibration, *, provenance: dict | None = None,
                  export_rate: float | None = None, owned: bool = False) -> tuple[Path, Path]:
    """Write OUT/object.npz (arti, rot, trans, valid, residual_mm, rejected, labels, capture = stem, bridged and
    uncertainty_mm from a sequence estimate with per_frame (T, 7), the per-frame solve it started from, and the
    provenance keys when given: articap.pipelines.files.provenance.capture_provenance) and OUT/<stem>.object.npy
    (ARCTIC float32 (T, 7)), atomically and together (both or neither).

    owned : the folder is the dataset runner's (out/<subject>/<sequence>/): the results of an earlier version
        of the capture are replaced, not refused as another capture's.
    export_rate : Hz of the .object.npy (articap.capture.formats.arctic, slerp); None keeps the capture's rate.
        Resampling needs the capture's rate, provenance["rate"]. object.npz always keeps every capture row.
    """
    from articap.capture.formats.arctic import arctic_rows

    out_dir = Path(out_dir)
    if not owned:   # a dataset's runner owns its sequence folders: a re-exported capture replaces the solution
        check_output(out_dir, stem, provenance)
    npz, npy = out_dir / "object.npz", out_dir / f"{stem}.object.npy"
    rows = arctic_rows(solution, calibration)
    if export_rate is not None:
        from articap.capture.formats.arctic import resample_object_rows

        if provenance is None:
            raise ArticapError(f"{npy}: resampling to {export_rate:g} Hz needs the capture's rate (provenance)")
        rows = resample_object_rows(rows, float(provenance["rate"]), export_rate)
    with atomic_paths(npz, npy) as (tmp_npz, tmp_npy):   # both or neither: never a new npz beside an old npy
        with open(tmp_npz, "wb") as f:
            extra = {}
            if solution.bridged is not None:   # the sequence estimate's bridged frames, with their uncertainty
                extra = {"bridged": solution.bridged, "uncertainty_mm": solution.uncertainty_mm}
            if solution.per_frame is not None:
                extra["per_frame"] = solution.per_frame
            np.savez(f, arti=solution.arti, rot=solution.rot, trans=solution.trans, valid=solution.valid,
                     residual_mm=solution.residual_mm, rejected=solution.rejected, **extra,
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


def write_hands_npz(fh, arrays: dict) -> None:
    """hands.npz's members into an open file, deflated (np.savez_compressed: the same keys and arrays, read by
    np.load as before). The fits are float64 values whose low bytes are the fit's noise: deflate saves ~6 %."""
    np.savez_compressed(fh, **arrays)


def save_hands(out_dir, stem: str, fits: dict, *, provenance: dict | None = None,
               export_rate: float | None = None) -> tuple[Path, Path]:
    """Write OUT/hands.npz (deflated; per side <side>_rot, _pose, _trans, _shape, _joints, _valid, _fitting_err metres,
    and _bridged, _uncertainty_mm (mm) from a sequence estimate;
    capture = stem; the provenance keys when given) and OUT/<stem>.mano.npy (ARCTIC's pickled dict,
    fitting_err in mm), both or neither. fits : {side: HandFit}. export_rate : Hz of the .mano.npy
    (articap.capture.formats.arctic, slerp), needing provenance["rate"]; None keeps the capture's rate."""
    out = Path(out_dir)
    arrays = {}
    for side, fit in fits.items():
        arrays.update({f"{side}_rot": fit.rot, f"{side}_pose": fit.pose, f"{side}_trans": fit.trans,
                       f"{side}_shape": fit.shape, f"{side}_joints": fit.joints, f"{side}_valid": fit.valid,
                       f"{side}_fitting_err": fit.fitting_err})
        if fit.bridged is not None:   # the sequence estimate's bridged frames, with their uncertainty
            arrays.update({f"{side}_bridged": fit.bridged, f"{side}_uncertainty_mm": fit.uncertainty_mm})
    arctic = {side: fit.to_arctic() for side, fit in fits.items()}
    if export_rate is not None:
        from articap.capture.formats.arctic import resample_mano

        if provenance is None:
            raise ArticapError(f"{out}: resampling to {export_rate:g} Hz needs the capture's rate (provenance)")
        arctic = resample_mano(arctic, float(provenance["rate"]), export_rate)
    npz = out / "hands.npz"
    mano = out / f"{stem}.mano.npy"
    try:
        # both written before either is renamed into place: a failure leaves the old pair, never a mixed one
        with atomic_paths(npz, mano) as (tmp_npz, tmp_mano):
            with open(tmp_npz, "wb") as fh:
                write_hands_npz(fh, {"capture": np.array(stem), **arrays, **(provenance or {})})
            with open(tmp_mano, "wb") as fh:
                np.save(fh, np.array(arctic, dtype=object), allow_pickle=True)
    except OSError as e:  # disk full, permissions: no half file is left (atomic), say which
        raise ArticapError(f"{out}: cannot write the outputs ({e.strerror or e})") from None
    return npz, mano
