"""`articap calibrate OBJECT_DIR CAPTURE`: calibrate an articulated object's rotation axis, write calib.json.
`articap calibrate DATASET OBJECT` does it for an object of a dataset, from the calibration capture its
articap.toml names ([objects.<name>] calibration), with the dataset's calibration_max_rms_mm.

calib.json records the object.json markers it was fitted for (positions and their digest), so a later edit
of object.json makes it stale (articap.calib.axis.AxisCalibration.stale_markers)."""
from __future__ import annotations

HELP = "calibrate the rotation axis of an articulated object from a calibration capture (writes OBJECT_DIR/calib.json)"


def add_arguments(parser) -> None:
    parser.add_argument("object_dir", metavar="OBJECT_DIR|DATASET",
                        help="object folder with object.json and the part meshes, or a dataset folder")
    parser.add_argument("capture", metavar="CAPTURE|OBJECT",
                        help="calibration capture (.c3d, .mcap or ARCTIC .npy) articulating the object through its "
                             "range, or with a dataset folder the object's name")
    parser.add_argument("--rest-frame", type=int, default=None, metavar="N",
                        help="take the moving markers' rest positions from row N of the capture "
                             "(default: their canonical positions in object.json)")
    parser.add_argument("--topic", default=None, help="MCAP topic to read when the file has several marker topics")
    parser.add_argument("--allow-missing", action="store_true",
                        help="calibrate without the object.json markers the capture lacks (default: an error naming them)")
    parser.add_argument("--max-rms-mm", type=float, default=3.0, metavar="MM",
                        help="refuse a calibration whose RMS marker residual exceeds this (default 3: a wrong "
                             "object.json or mislabelled markers, not noise)")


def run(args) -> int:
    from pathlib import Path

    if (Path(args.object_dir) / "articap.toml").is_file() and not Path(args.capture).is_file():
        return _run_dataset(args)
    import numpy as np

    from articap.calib.axis import calibrate_object
    from articap.errors import CalibrationError
    from articap.pipelines.files.project import load_object, require_markers, save_calibration
    from articap.pipelines.files.solutions import object_positions

    obj = load_object(args.object_dir)
    require_markers(obj, args.object_dir, "calibrated from a capture")
    if obj.is_rigid:
        raise CalibrationError(f"{args.object_dir}: object {obj.name} has only a base part; a rigid object needs no calibration")
    pos, stream = object_positions(obj, args.capture, args.topic, allow_missing=args.allow_missing)
    n, first = args.rest_frame, stream.first_frame
    if n is not None and not 0 <= n < stream.n_frames and first <= n < first + stream.n_frames:
        raise CalibrationError(f"{args.capture}: --rest-frame {n} is a row (0..{stream.n_frames - 1}); this file numbers "
                               f"its frames from {first}, so its frame {n} is --rest-frame {n - first}")
    if not args.max_rms_mm > 0:
        raise CalibrationError(f"--max-rms-mm must be > 0, got {args.max_rms_mm}")
    cal = calibrate_object(obj, pos, rest_frame=args.rest_frame, max_rms_mm=args.max_rms_mm, where=str(args.capture))
    path = save_calibration(args.object_dir, cal)
    p, d = cal.axis_point, cal.axis_direction
    print(f"object {obj.name}: axis through ({p[0]*1000:.2f}, {p[1]*1000:.2f}, {p[2]*1000:.2f}) mm "
          f"along ({d[0]:.5f}, {d[1]:.5f}, {d[2]:.5f})")
    a = cal.angles[cal.frames_used]
    print(f"articulation range {cal.range_deg:.1f} deg ({np.degrees(a.min()):.1f} .. {np.degrees(a.max()):.1f}), "
          f"{int(cal.frames_used.sum())} of {stream.n_frames} frames used, RMS residual {cal.rms_mm:.3f} mm, "
          f"{cal.iterations} iterations")
    for lab in cal.marker_circle_rms_mm:
        print(f"  {lab}: radius {cal.marker_radius_mm[lab]:.1f} mm, circle RMS {cal.marker_circle_rms_mm[lab]:.3f} mm, "
              f"fit RMS {cal.marker_rms_mm.get(lab, float('nan')):.3f} mm")
    print(f"wrote {path}")
    return 0


def _run_dataset(args) -> int:
    from articap.pipelines.runner.dataset import DatasetError, load_dataset
    from articap.pipelines.runner.sequence import prepare_object

    dataset = load_dataset(args.object_dir)
    if args.capture not in dataset.objects:
        raise DatasetError(f"{args.object_dir}: no object {args.capture!r} (the dataset has "
                           f"{', '.join(dataset.objects) or 'none'})")
    row = prepare_object(dataset, args.capture, force=True)
    print(f"object {args.capture}: {row['status']} ({row['reason']}) in {row['seconds']:.1f} s")
    if row["status"] == "done":
        print(f"wrote {dataset.objects[args.capture].folder / 'calib.json'}")
    return 0
