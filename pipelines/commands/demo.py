"""articap demo DIR: simulate the embedded default dataset, then run every stage on it with errors against truth."""
from __future__ import annotations

from pathlib import Path

HELP = "simulate a small capture dataset in DIR, process it and print errors against the ground truth"


def add_arguments(p):
    p.add_argument("dir", type=Path, metavar="DIR", help="output folder (dataset in DIR/data, results in DIR/out)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated dataset (default 0)")


def run(args) -> int:
    from articap.pipelines.capture_demo import demo_captures
    from articap.pipelines.demo_dataset import write_dataset
    from articap.pipelines.hand_demo import demo_hands
    from articap.pipelines.object_demo import demo_objects

    data = args.dir / "data"
    written = write_dataset(data, seed=args.seed)
    print(f"== simulated dataset: {len(written)} files in {data}")
    demo_captures(data)

    print("\n== objects: axis calibration and per-frame solve, errors against truth")
    demo_objects(data, args.dir / "out" / "objects")

    print("\n== hands: stage I (shape, marker offsets) and stage II (every frame), errors against truth")
    demo_hands(data, args.dir / "out" / "hands")
    return 0
