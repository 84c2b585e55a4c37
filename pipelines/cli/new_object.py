"""`articap new-object OBJECT_DIR CAPTURE --base LABEL... [--moving LABEL...] [--frame N] [--mesh BASE [MOVING]]`:
write OBJECT_DIR/object.json for a new marker cluster from a static stretch of a capture.

The markers' canonical positions are the median over rows N-5..N+5 (default: the stillest such window
that sees every marker). Without --mesh they are given in the frame of the base markers (articap.calib
.new_object: origin at their mean, x towards the first --base marker, z normal to their plane, the first
markers turning counterclockwise about z), the static pose being articulation 0; the parts then have no
mesh (pose-only: solve and calibrate work, contact and vertices say they need one). With --mesh the
markers are registered to the meshes (their centres --offset-mm outside the surface), the fit RMS is
printed, and a fit over --max-fit-mm is refused. Nothing is written on any error.
"""
from __future__ import annotations

HELP = "write object.json for a new object from a static frame of a capture (markers in the base markers' frame or registered to meshes)"


def add_arguments(parser) -> None:
    parser.add_argument("object_dir", metavar="OBJECT_DIR", help="object folder to write (object.json, the meshes)")
    parser.add_argument("capture", metavar="CAPTURE", help="capture (.c3d, .mcap) holding the object still")
    parser.add_argument("--base", nargs="+", required=True, metavar="LABEL",
                        help="labels of the base part's markers (3 or more; the first and their order define the frame)")
    parser.add_argument("--moving", nargs="+", default=[], metavar="LABEL",
                        help="labels of the moving part's markers (3 or more) for an articulated object")
    parser.add_argument("--frame", type=int, default=None, metavar="N",
                        help="row of the static frame, 0-based (default: the stillest stretch seeing every marker)")
    parser.add_argument("--mesh", nargs="+", default=[], metavar="FILE",
                        help="the base part's mesh [and the moving part's], canonical frame at articulation 0, metres")
    parser.add_argument("--name", default=None, help="object name (default: the folder's name)")
    parser.add_argument("--offset-mm", type=float, default=1.5, metavar="MM",
                        help="marker centre to mesh surface, with --mesh (default 1.5: a 3 mm marker's radius)")
    parser.add_argument("--max-fit-mm", type=float, default=1.0, metavar="MM",
                        help="refuse a mesh registration whose RMS exceeds this (default 1)")
    parser.add_argument("--topic", default=None, help="MCAP topic to read when the file has several marker topics")
    parser.add_argument("--force", action="store_true", help="replace an existing object.json")


def run(args) -> int:
    from pathlib import Path

    from articap.pipelines.operations.new_object import run_new_object

    res = run_new_object(Path(args.object_dir), args.capture, base=args.base, moving=args.moving, row=args.frame,
                         meshes=args.mesh, name=args.name, offset_mm=args.offset_mm, max_fit_mm=args.max_fit_mm,
                         topic=args.topic, force=args.force)
    obj, row = res["object"], res["row"]
    print(f"object {obj.name}: static pose at frame {res['first_frame'] + row} (row {row}), median of "
          f"{res['rows']} rows; canonical frame: {res['frame']}")
    if res["registration"] is not None:
        reg = res["registration"]
        print(f"  mesh fit RMS {reg.rms_mm:.3f} mm (worst marker {abs(reg.residual_mm).max():.3f} mm off its "
              f"{args.offset_mm:g} mm offset)")
    for lab, part, pos in zip(obj.marker_labels, obj.marker_parts, obj.marker_positions * 1000):
        print(f"  {lab:>12} {part:<6} ({pos[0]:8.2f}, {pos[1]:8.2f}, {pos[2]:8.2f}) mm")
    print(f"wrote {res['written']}")
    return 0
