"""`articap calibrate OBJECT CAPTURE`: calibrate an articulated object's rotation axis, write calib.json.
`articap calibrate --dataset DATASET OBJECT [CAPTURE]` does it for an object of a dataset: OBJECT is its name
there and CAPTURE defaults to the calibration capture articap.toml names ([objects.<name>] calibration);
the dataset's calibration_max_rms_mm and allow_missing_markers apply unless given here.

calib.json records the object.json markers it was fitted for (positions and their digest), so a later edit
of object.json makes it stale (articap.calib.axis.AxisCalibration.stale_markers)."""
from __future__ import annotations

HELP = "calibrate the rotation axis of an articulated object from a calibration capture (writes calib.json)"


def add_arguments(parser) -> None:
    parser.add_argument("object", metavar="OBJECT",
                        help="the object: its folder (object.json and the part meshes), or with --dataset its name")
    parser.add_argument("capture", nargs="?", default=None, metavar="CAPTURE",
                        help="calibration capture (.c3d, .mcap or ARCTIC .npy) articulating the object through its "
                             "range (with --dataset: default the one articap.toml names)")
    parser.add_argument("--dataset", default=None, metavar="DATASET", help="dataset folder holding articap.toml")
    parser.add_argument("--rest-frame", type=int, default=None, metavar="N",
                        help="take the moving markers' rest positions from row N of the capture "
                             "(default: their canonical positions in object.json)")
    parser.add_argument("--topic", default=None, help="MCAP topic to read when the file has several marker topics")
    parser.add_argument("--allow-missing", action="store_true", default=None,
                        help="calibrate without the object.json markers the capture lacks (default: an error naming them)")
    parser.add_argument("--max-rms-mm", type=float, default=None, metavar="MM",
                        help="refuse a calibration whose RMS marker residual exceeds this (default 3: a wrong "
                             "object.json or mislabelled markers, not noise)")


def run(args) -> int:
    if args.dataset is not None:
        return _run_dataset(args)
    from articap.errors import ArticapError

    if args.capture is None:
        raise ArticapError("calibrate: give the calibration CAPTURE (or --dataset DATASET to take the one its "
                           "articap.toml names)")
    from articap.capture.formats import read_markers
    from articap.pipelines.files.project import load_object, save_calibration
    from articap.pipelines.operations.calibrate import calibrate

    obj = load_object(args.object)
    stream = read_markers(args.capture, topic=args.topic)
    cal = calibrate(obj, stream, rest_frame=args.rest_frame, folder=args.object,
                    max_rms_mm=3.0 if args.max_rms_mm is None else args.max_rms_mm,
                    allow_missing=bool(args.allow_missing))
    _print(obj.name, cal, stream.n_frames)
    print(f"wrote {save_calibration(args.object, cal)}")
    return 0


def _print(name: str, cal, frames: int) -> None:
    import numpy as np

    p, d = cal.axis_point, cal.axis_direction
    print(f"object {name}: axis through ({p[0]*1000:.2f}, {p[1]*1000:.2f}, {p[2]*1000:.2f}) mm "
          f"along ({d[0]:.5f}, {d[1]:.5f}, {d[2]:.5f})")
    a = cal.angles[cal.frames_used]
    print(f"articulation range {cal.range_deg:.1f} deg ({np.degrees(a.min()):.1f} .. {np.degrees(a.max()):.1f}), "
          f"{int(cal.frames_used.sum())} of {frames} frames used, RMS residual {cal.rms_mm:.3f} mm, "
          f"{cal.iterations} iterations")
    for lab in cal.marker_circle_rms_mm:
        print(f"  {lab}: radius {cal.marker_radius_mm[lab]:.1f} mm, circle RMS {cal.marker_circle_rms_mm[lab]:.3f} mm, "
              f"fit RMS {cal.marker_rms_mm.get(lab, float('nan')):.3f} mm")


def _run_dataset(args) -> int:
    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.prepare import prepare_object

    dataset = load_dataset(args.dataset)
    over = {k: v for k, v in (("calibration_max_rms_mm", args.max_rms_mm),
                              ("allow_missing_markers", args.allow_missing)) if v is not None}
    if over:
        dataset = dataset.with_settings(over)
    row = prepare_object(dataset, args.object, force=True, capture=args.capture, rest_frame=args.rest_frame,
                         topic=args.topic)
    print(f"object {args.object}: {row['status']} ({row['reason']}) in {row['seconds']:.1f} s")
    if row.get("calibration") is not None:
        _print(args.object, row["calibration"], row["frames"])
        print(f"wrote {dataset.objects[args.object].folder / 'calib.json'}")
    return 0
