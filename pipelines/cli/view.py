"""`articap view SEQUENCE_DIR [--out FILE.rrd] [--mesh-rate HZ] [--spawn]`: a Rerun recording of a solved sequence (markers,
the object's parts and the hands as meshes on the capture's timeline, contact colours, the axis, per-frame
plots), opened with `rerun FILE.rrd`. Needs the optional extra: pip install 'articap[view]'."""
from __future__ import annotations

HELP = "write a Rerun recording (.rrd) of a solved sequence for the Rerun viewer (needs pip install 'articap[view]')"


def add_arguments(parser) -> None:
    from articap.pipelines.cli._options import frame_rate

    parser.add_argument("sequence", metavar="SEQUENCE_DIR",
                        help="a solved-sequence folder (sequence.json, object.npz, hands.npz, markers.npz, contact.npz)")
    parser.add_argument("--out", default=None, metavar="FILE.rrd",
                        help="where to write the recording (default: SEQUENCE_DIR/<sequence>.rrd)")
    parser.add_argument("--mesh-rate", type=frame_rate, default=None, metavar="HZ",
                        help="pose the hands at HZ frames per second (e.g. 30: about a third of the file); "
                             "default every frame (markers, contact colours and plots keep every frame)")
    parser.add_argument("--spawn", action="store_true",
                        help="open the recording in the Rerun viewer when one is installed")


def run(args) -> int:
    from articap.pipelines.operations.view import open_viewer, record

    s = record(args.sequence, args.out, mesh_rate=args.mesh_rate)
    print(f"wrote {s['path']}: {s['frames']} frames, {s['markers']} markers, "
          f"{'with' if s['contact'] else 'no'} contact labels, {s['bytes'] / 1e6:.1f} MB in {s['seconds']:.1f} s")
    why = open_viewer(s["path"]) if args.spawn else None
    if args.spawn and why is None:
        print("opened in the Rerun viewer")
    else:
        print(("" if why is None else f"not opened: {why}; ") + f"open it with: rerun {s['path']}")
    return 0
