"""`articap synth DIR`: write a small simulated dataset (objects, C3D/MCAP captures, ground truth)."""
from __future__ import annotations

HELP = "write a small simulated dataset with exact ground truth (the demo's and tests' default data)"


def add_arguments(parser) -> None:
    parser.add_argument("dir", metavar="DIR", help="dataset folder to write (created if missing)")
    parser.add_argument("--seed", type=int, default=0, help="random seed; the same seed writes the same files (default 0)")
    parser.add_argument("--rate", type=float, default=120.0, help="capture rate in Hz (default 120)")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each capture in seconds (default 10)")
    parser.add_argument("--objects", nargs="+", default=None, metavar="NAME",
                        help="simulated objects to include (default: all of box, laptop, scissors)")
    parser.add_argument("--formats", nargs="+", default=["c3d", "mcap"], choices=["c3d", "mcap"],
                        help="capture file formats to write (default: c3d mcap)")
    parser.add_argument("--noise", type=float, default=0.3, help="marker noise std per coordinate in mm (default 0.3)")
    parser.add_argument("--gaps", type=float, default=0.05, help="fraction of samples occluded (default 0.05)")
    parser.add_argument("--spikes", type=int, default=2, help="spikes per use capture (default 2)")
    parser.add_argument("--swaps", type=int, default=1, help="label swaps per use capture (default 1)")


def run(args) -> int:
    from pathlib import Path

    from articap.errors import ArticapError
    from articap.pipelines.demo_dataset import write_dataset

    if not args.rate > 0 or not args.seconds > 0 or args.noise < 0 or not 0 <= args.gaps < 1 or args.spikes < 0 or args.swaps < 0:
        raise ArticapError("need --rate > 0, --seconds > 0, --noise >= 0, 0 <= --gaps < 1, --spikes/--swaps >= 0")
    written = write_dataset(Path(args.dir), seed=args.seed, rate=args.rate, seconds=args.seconds,
                            objects=args.objects, formats=tuple(args.formats), noise=args.noise * 1e-3, gap_fraction=args.gaps,
                            spikes=args.spikes, swaps=args.swaps)
    for rel in written:
        print(f"wrote {Path(args.dir) / rel}")
    print(f"{len(written)} files in {args.dir} (seed {args.seed}, {args.rate:g} Hz, {args.seconds:g} s per capture)")
    return 0
