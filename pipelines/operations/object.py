"""The object verb: an object's base pose and articulation in every frame of a capture, with every check,
warning and refusal of `articap object` and of the pipeline's object stage.

`solve(obj, calib, stream)` -> (ObjectSolution, statistics); it touches no file (the CLI and the runner
write object.npz and <capture>.object.npy, articap.pipelines.files.solutions). Refusals (one line naming the
capture): an object without markers, a marker of object.json the capture lacks (unless allow_missing, then a
warning), marker spacing off object.json's (another unit, another object), and a capture of which no frame
can be solved, saying why.
"""
from __future__ import annotations

import warnings

import numpy as np

from articap.errors import ArticapError, MarkerDataError

from .markers import MISSING_HINT


def object_positions(obj, stream, *, allow_missing: bool = False) -> tuple[np.ndarray, list[str]]:
    """The capture's columns of the object's markers: (T, M, 3) metres in obj.marker_labels order, NaN where
    unseen, and the labels of object.json the capture lacks. A marker of object.json absent from the capture is a LayoutError listing it with the closest
    capture labels, unless allow_missing (then a warning); marker spacing off object.json's is refused."""
    from articap.capture.layout import check_labels
    from articap.solvers.object_solve import check_marker_scale, stream_positions

    src = stream.meta.get("source", "capture")
    check_labels(obj.marker_labels, stream.labels, where=src, owner=f"object {obj.name} (object.json)",
                 allow_missing=allow_missing, hint=MISSING_HINT)
    pos, missing = stream_positions(obj, stream)
    if missing:
        warnings.warn(f"{src}: object {obj.name}: markers {missing} are not in the capture; solving without them")
    check_marker_scale(obj, pos, src)
    return pos, missing


def solve(obj, calib, stream, *, outlier_mm: float = 3.0, allow_missing: bool = False, folder=None,
          sequence: bool = True, bridge_s: float = 0.25):
    """The object's pose and articulation in every frame of `stream` (measured samples only) -> (ObjectSolution,
    stats). calib : AxisCalibration, None for a rigid object ; folder : the object's, named in errors.
    sequence : the sequence estimate (articap.solvers.object_sequence) from the per-frame solve, bridging runs
    of unsolvable frames up to bridge_s seconds (flagged `bridged`); False keeps the per-frame solve."""
    from articap.pipelines.files.project import require_markers
    from articap.solvers.object_solve import solve_object

    from .markers import measured

    if not outlier_mm > 0:
        raise ArticapError(f"outlier_mm (--outlier-mm) must be > 0, got {outlier_mm}")
    if not bridge_s >= 0:
        raise ArticapError(f"bridge_s (--bridge-s) must be >= 0 seconds, got {bridge_s}")
    require_markers(obj, folder if folder is not None else obj.name)
    src = stream.meta.get("source", "capture")
    stream = measured(stream)
    pos, missing = object_positions(obj, stream, allow_missing=allow_missing)
    sol = solve_object(obj, pos, calib=calib, outlier_mm=outlier_mm)
    if not sol.valid.any():   # an all-NaN result is a failed run, not an output: say why, write nothing
        raise MarkerDataError(f"{src}: object {obj.name}: none of the {len(pos)} frames could be solved: "
                              f"{_why_unsolved(obj, pos, sol)}")
    stats = {}
    if sequence:
        from articap.solvers.object_sequence import SequenceConfig, solve_object_sequence

        sol, report = solve_object_sequence(obj, pos, calib, rate=float(stream.rate), outlier_mm=outlier_mm,
                                            config=SequenceConfig(bridge_s=bridge_s), per_frame=sol)
        stats = report.summary()
    return sol, {**sol.summary(), **stats, "missing_markers": missing}


def _why_unsolved(obj, pos, sol) -> str:
    b = obj.part_mask("base")
    seen = np.isfinite(pos[..., 0])
    nb = int(seen[:, b].sum(axis=1).max()) if len(pos) else 0
    if nb < 3:
        return f"at most {nb} of the base markers {obj.labels_of('base')} are seen in one frame (3 are needed)"
    if sol.base_valid.any():
        return (f"the base is solved in {int(sol.base_valid.sum())} frames, but none of them sees a moving "
                f"marker of {obj.labels_of('moving')} that fits the calibration")
    return "no frame has 3 non-collinear base markers that fit object.json"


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
