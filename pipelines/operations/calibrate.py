"""The calibrate verb: an articulated object's rotation axis from a capture sweeping its moving part, with
every check and refusal of `articap calibrate` and of the dataset runner's per-object calibration.

`calibrate(obj, stream)` -> AxisCalibration (articap.calib.axis); it touches no file (the caller writes
calib.json, articap.pipelines.files.project.save_calibration). Refusals (CalibrationError, one line): an
object without markers or without a moving part, a --rest-frame given as the file's frame number, a
residual above max_rms_mm (a wrong object.json or mislabelled markers, not noise). A raw capture (unlabelled
trajectories, the object's markers not all named) is labelled first (articap.pipelines.operations.label).
"""
from __future__ import annotations

from articap.errors import CalibrationError

from .object import object_positions


def calibrate(obj, stream, *, rest_frame: int | None = None, max_rms_mm: float = 3.0, allow_missing: bool = False,
              folder=None):
    """The axis of obj's moving part from `stream` -> AxisCalibration. folder : the object's, named in errors.
    rest_frame : row of the capture giving the moving markers' rest positions (None: object.json's)."""
    from articap.calib.axis import calibrate_object
    from articap.pipelines.files.project import require_markers

    where = folder if folder is not None else obj.name
    require_markers(obj, where, "calibrated from a capture")
    if obj.is_rigid:
        raise CalibrationError(f"{where}: object {obj.name} has only a base part; a rigid object needs no calibration")
    if not max_rms_mm > 0:
        raise CalibrationError(f"calibration_max_rms_mm (--max-rms-mm) must be > 0, got {max_rms_mm}")
    src = stream.meta.get("source", "capture")
    n, first = rest_frame, stream.first_frame
    if n is not None and not 0 <= n < stream.n_frames and first <= n < first + stream.n_frames:
        raise CalibrationError(f"{src}: --rest-frame {n} is a row (0..{stream.n_frames - 1}); this file numbers "
                               f"its frames from {first}, so its frame {n} is --rest-frame {n - first}")
    from .label import label_if_raw

    stream, _ = label_if_raw(stream, obj, wanted=obj.marker_labels)   # a raw capture: its markers named first
    pos, _ = object_positions(obj, stream, allow_missing=allow_missing)
    return calibrate_object(obj, pos, rest_frame=rest_frame, max_rms_mm=max_rms_mm, where=src)
