"""`articap synth DIR`: write the simulated default dataset (articap.pipelines.demo.dataset) with its truth."""
from __future__ import annotations

HELP = ("write a simulated dataset with exact ground truth: objects, a subject, calibration, ROM and "
        "interaction captures (the demo's and tests' default data)")


def add_arguments(parser) -> None:
    parser.add_argument("dir", metavar="DIR", help="dataset folder to write (created if missing)")
    parser.add_argument("--seed", type=int, default=0, help="random seed; the same seed writes the same files (default 0)")
    parser.add_argument("--rate", type=float, default=120.0, help="capture rate in Hz (default 120)")
    parser.add_argument("--seconds", type=float, default=4.0, help="length of each interaction capture in seconds (default 4)")
    parser.add_argument("--takes", type=int, default=1, help="interaction captures per object (default 1)")
    parser.add_argument("--objects", nargs="+", default=["box", "laptop"], metavar="NAME",
                        help="simulated objects (default: box laptop; also scissors)")
    parser.add_argument("--format", default="c3d", choices=["c3d", "mcap"], help="capture file format (default c3d)")
    parser.add_argument("--noise", type=float, default=0.3, help="marker noise std per coordinate in mm (default 0.3)")
    parser.add_argument("--gaps", type=float, default=0.05, help="fraction of object marker samples occluded (default 0.05)")
    parser.add_argument("--body", action="store_true",
                        help="the subject's whole body too: the open body (a sampled shape, Plug-in Gait markers) "
                             "seated and reaching with the simulated hands, its markers in every capture beside the "
                             "hands' and the object's, subject.json's \"body\", body.npz in the truth")
    parser.add_argument("--raw", action="store_true",
                        help="write the interaction captures raw, as a lab's system gives them before labelling: every "
                             "trajectory in pieces in anonymous slots (*0, *1, ...), swaps, ghosts near the hands and the "
                             "object; their true labels in truth/<subject>/<capture>/raw_labels.npz")
    parser.add_argument("--no-truth-contact", action="store_true",
                        help="skip the contact labels of the true poses in truth/ (the slow part of writing)")


def run(args) -> int:
    from pathlib import Path

    from articap.errors import ArticapError
    from articap.pipelines.demo.dataset import write_dataset

    if args.noise < 0 or not 0 <= args.gaps < 1:
        raise ArticapError("need --noise >= 0 and 0 <= --gaps < 1")
    written = write_dataset(Path(args.dir), seed=args.seed, rate=args.rate, seconds=args.seconds, takes=args.takes,
                            objects=tuple(args.objects), capture_format=args.format, noise=args.noise * 1e-3,
                            gap_fraction=args.gaps, truth_contact=not args.no_truth_contact, body=args.body,
                            raw=args.raw)
    for rel in written:
        print(f"wrote {Path(args.dir) / rel}")
    print(f"{len(written)} files in {args.dir} (seed {args.seed}, {args.rate:g} Hz, {args.seconds:g} s per "
          f"interaction); run it with `articap batch {args.dir}`")
    return 0
