"""`articap object OBJECT_DIR CAPTURE --out DIR`: solve an object's pose and articulation in every frame (the
sequence estimate, or each frame on its own with --per-frame).

DIR becomes (or stays) a solved-sequence folder (articap.pipelines.files.sequence_folder): sequence.json is written
beside object.npz, keeping the subject and hand model a hands run of the same capture put there. One DIR
holds one sequence: results of another capture (by the file's sha256, or name and frame count) or of
another object are refused before any work."""
from __future__ import annotations

from articap.pipelines.cli._options import frame_rate, out_folder

HELP = ("solve an object's base pose and articulation per frame; writes DIR/object.npz, DIR/<capture>.object.npy "
        "(ARCTIC) and DIR/sequence.json")


def add_arguments(parser) -> None:
    parser.add_argument("object_dir", metavar="OBJECT_DIR", help="object folder with object.json (and calib.json for an articulated object)")
    parser.add_argument("capture", metavar="CAPTURE", help="capture file (.c3d, .mcap or ARCTIC .npy)")
    parser.add_argument("--out", required=True, type=out_folder, metavar="DIR", help="output folder")
    parser.add_argument("--outlier-mm", type=float, default=3.0, metavar="MM",
                        help="drop a marker for a frame when it is farther than this from the solved object "
                             "(default 3); a base marker is dropped only when it is also more than 5 times as far "
                             "as the worst of the other base markers (so one bad marker in a noisy frame goes, "
                             "not the whole frame)")
    parser.add_argument("--allow-missing", action="store_true",
                        help="solve without the object.json markers the capture lacks (default: an error naming them)")
    parser.add_argument("--rate", type=frame_rate, default=None, metavar="HZ",
                        help="frame rate of the ARCTIC .object.npy (default: the capture's; 30 is ARCTIC's release "
                             "rate); rotations resampled by slerp. object.npz keeps every capture frame")
    parser.add_argument("--per-frame", action="store_true",
                        help="solve each frame on its own (default: the whole sequence at once under a motion prior "
                             "learnt from the capture, bridging short occlusions)")
    parser.add_argument("--bridge-s", type=float, default=0.25, metavar="S",
                        help="longest run of frames without enough markers that the sequence estimate bridges, "
                             "seconds (default 0.25); bridged frames are flagged in object.npz, longer runs stay invalid")
    parser.add_argument("--topic", default=None, help="MCAP topic to read when the file has several marker topics")
    parser.add_argument("--truth", default=None, metavar="NPZ",
                        help="simulated ground truth of this capture to print errors against: `articap synth` "
                             "writes truth/objects/<object>_calib.npz for each calibration capture (its interactions' "
                             "truth is a solved-sequence folder, truth/<subject>/<capture>/, for `articap evaluate`)")


def run(args) -> int:
    import numpy as np

    from articap.pipelines.files.provenance import format_frames
    from articap.pipelines.outputs.text import format_errors
    from articap.solvers.evaluation import object_errors

    result = run_object(args.object_dir, args.capture, args.out, outlier_mm=args.outlier_mm, topic=args.topic,
                        truth=args.truth, allow_missing=args.allow_missing, export_rate=args.rate,
                        sequence=not args.per_frame, bridge_s=args.bridge_s)

    obj, sol, truth = result["object"], result["solution"], result["truth"]
    s = sol.summary()
    print(f"object {obj.name}: {s['valid']} of {s['frames']} frames valid; marker residual median "
          f"{s['residual_mm_median']:.3f} mm, 95% {s['residual_mm_p95']:.3f} mm, max {s['residual_mm_max']:.3f} mm; "
          f"{s['rejected_markers']} outlier marker samples dropped")
    counts = sol.rejected.sum(axis=0)
    if counts.any():
        print("  outliers dropped per marker: " + ", ".join(f"{lab} {int(c)}" for lab, c in zip(sol.labels, counts) if c))
    shown = sol.valid if sol.bridged is None else sol.valid | sol.bridged
    if sol.bridged is not None and sol.bridged.any():
        print(f"  bridged frames (too few markers, estimated by the sequence; uncertainty up to "
              f"{np.nanmax(sol.uncertainty_mm):.2f} mm): {format_frames(sol.bridged, result['stream'].first_frame, most=20)}")
    if not shown.all():
        print(f"  invalid frames: {format_frames(~shown, result['stream'].first_frame, most=20)}")
    if truth is not None:
        e = object_errors(obj, sol, result["calib"], truth)
        print("  against truth: " + format_errors(e))
    print("\n".join(f"wrote {p}" for p in result["written"]))
    return 0


def run_object(object_dir, capture, out, *, outlier_mm: float = 3.0, topic=None, truth=None,
               allow_missing: bool = False, export_rate: float | None = None, sequence: bool = True,
               bridge_s: float = 0.25) -> dict:
    """The command's files around the object operation (articap.pipelines.operations.object.solve): another
    capture's or object's folder is refused before any work; the outputs are OUT/object.npz,
    OUT/<capture>.object.npy and OUT/sequence.json (keeping the subject a hands run of the same capture put there).
    -> {"object", "calib", "solution", "stream", "truth" (dict or None), "provenance", "written"}."""
    from articap.capture.formats import read_markers
    from articap.errors import ArticapError
    from articap.pipelines.files.project import load_calibration, load_object, require_markers, require_meshes
    from articap.pipelines.files.provenance import capture_provenance, file_sha256
    from articap.pipelines.files.sequence_folder import check_sequence_output, update_sequence
    from articap.pipelines.files.solutions import capture_stem, check_output, save_solution
    from articap.pipelines.operations.object import capture_truth, solve
    from articap.solvers.object_solve import stream_positions

    if export_rate is not None and not export_rate > 0:
        raise ArticapError(f"--rate must be > 0 Hz, got {export_rate:g}")
    stem = capture_stem(capture)
    check_output(out, stem)   # before the work: fail fast
    check_sequence_output(out, stem)
    obj = load_object(object_dir)
    require_markers(obj, object_dir)
    if truth:   # the truth errors include vertex errors on the part meshes
        require_meshes(obj, "--truth (vertex errors)", object_dir)
    cal = load_calibration(object_dir, obj)
    stream = read_markers(capture, topic=topic)
    check_sequence_output(out, stem, stream.n_frames)
    prov = capture_provenance(stream, capture, entity=f"object:{obj.name}", digest=file_sha256(capture))
    check_output(out, stem, prov)   # the same capture (by digest) and the same object, before solving
    if truth:   # before solving: fail fast, write nothing
        truth = capture_truth(truth, obj, stream_positions(obj, stream)[0])
    sol, _ = solve(obj, cal, stream, outlier_mm=outlier_mm, allow_missing=allow_missing, folder=object_dir,
                   sequence=sequence, bridge_s=bridge_s)
    npz, npy = save_solution(out, stem, sol, cal, provenance=prov, export_rate=export_rate)
    seq = update_sequence(out, name=stem, rate=stream.rate, first_frame=stream.first_frame,
                          frames=stream.n_frames, object_dir=object_dir)
    return {"object": obj, "calib": cal, "solution": sol, "stream": stream, "truth": truth or None,
            "provenance": prov, "written": [npz, npy, seq]}
