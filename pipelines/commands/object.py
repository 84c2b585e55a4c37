"""`articap object OBJECT_DIR CAPTURE --out DIR`: solve an object's pose and articulation per frame.

DIR becomes (or stays) a solved-sequence folder (articap.pipelines.sequences): sequence.json is written
beside object.npz, keeping the subject and hand model a hands run of the same capture put there; a
sequence.json of another capture (other name or frame count) is refused before any work."""
from __future__ import annotations

HELP = ("solve an object's base pose and articulation per frame; writes DIR/object.npz, DIR/<capture>.object.npy "
        "(ARCTIC) and DIR/sequence.json")


def add_arguments(parser) -> None:
    parser.add_argument("object_dir", metavar="OBJECT_DIR", help="object folder with object.json (and calib.json for an articulated object)")
    parser.add_argument("capture", metavar="CAPTURE", help="capture file (.c3d, .mcap or ARCTIC .npy)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--outlier-mm", type=float, default=3.0, metavar="MM",
                        help="drop a marker for a frame when it is farther than this from the solved object (default 3)")
    parser.add_argument("--topic", default=None, help="MCAP topic to read when the file has several marker topics")
    parser.add_argument("--truth", default=None, metavar="NPZ",
                        help="simulated ground truth (truth/<subject>/<capture>.npz) to print errors against")


def run(args) -> int:
    import numpy as np

    from articap.capture.summary import format_ranges
    from articap.errors import ArticapError, MarkerDataError
    from articap.pipelines.object_files import (
        capture_stem,
        capture_truth,
        check_output,
        object_positions,
        save_solution,
    )
    from articap.pipelines.project_files import load_calibration, load_object, require_markers
    from articap.pipelines.reports import format_errors
    from articap.pipelines.sequences import check_sequence_output, update_sequence
    from articap.solvers.evaluation import object_errors
    from articap.solvers.object_solve import solve_object

    if not args.outlier_mm > 0:
        raise ArticapError(f"--outlier-mm must be > 0, got {args.outlier_mm}")
    stem = capture_stem(args.capture)
    check_output(args.out, stem)   # before the work: fail fast
    check_sequence_output(args.out, stem)
    obj = load_object(args.object_dir)
    require_markers(obj, args.object_dir)
    cal = load_calibration(args.object_dir, obj)
    pos, stream = object_positions(obj, args.capture, args.topic)
    check_sequence_output(args.out, stem, stream.n_frames)
    truth = capture_truth(args.truth, obj, pos) if args.truth else None   # before solving: fail fast, write nothing
    sol = solve_object(obj, pos, calib=cal, outlier_mm=args.outlier_mm)
    if not sol.valid.any():   # an all-NaN result is a failed run, not an output: say why, write nothing
        b = obj.part_mask("base")
        seen = np.isfinite(pos[..., 0])
        nb = int(seen[:, b].sum(axis=1).max()) if len(pos) else 0
        if nb < 3:
            why = f"at most {nb} of the base markers {obj.labels_of('base')} are seen in one frame (3 are needed)"
        elif sol.base_valid.any():
            why = (f"the base is solved in {int(sol.base_valid.sum())} frames, but none of them sees a moving "
                   f"marker of {obj.labels_of('moving')} that fits the calibration")
        else:
            why = "no frame has 3 non-collinear base markers that fit object.json"
        raise MarkerDataError(f"{args.capture}: object {obj.name}: none of the {len(pos)} frames could be solved: {why}")
    npz, npy = save_solution(args.out, stem, sol, cal)
    seq = update_sequence(args.out, name=stem, rate=stream.rate, first_frame=stream.first_frame,
                          frames=stream.n_frames, object_dir=args.object_dir)
    s = sol.summary()
    print(f"object {obj.name}: {s['valid']} of {s['frames']} frames valid; marker residual median "
          f"{s['residual_mm_median']:.3f} mm, 95% {s['residual_mm_p95']:.3f} mm, max {s['residual_mm_max']:.3f} mm; "
          f"{s['rejected_markers']} outlier marker samples dropped")
    counts = sol.rejected.sum(axis=0)
    if counts.any():
        print("  outliers dropped per marker: " + ", ".join(f"{lab} {int(c)}" for lab, c in zip(sol.labels, counts) if c))
    if not sol.valid.all():
        print(f"  invalid frames (rows): {format_ranges(~sol.valid, most=20, more=' ...')}")
    if truth is not None:
        e = object_errors(obj, sol, cal, truth)
        print("  against truth: " + format_errors(e))
    print(f"wrote {npz}\nwrote {npy}\nwrote {seq}")
    return 0
