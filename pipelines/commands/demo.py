"""articap demo DIR: simulate the embedded default dataset, then run every stage on it with errors against truth."""
from __future__ import annotations

import time
from pathlib import Path

HELP = "simulate a small capture dataset in DIR, process it and print errors against the ground truth"


def add_arguments(p):
    p.add_argument("dir", type=Path, metavar="DIR", help="output folder (dataset in DIR/data, results in DIR/out)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated dataset (default 0)")


def run(args) -> int:
    from articap.pipelines.capture_demo import demo_captures
    from articap.pipelines.demo_dataset import write_dataset
    from articap.pipelines.hand_demo import demo_hands
    from articap.pipelines.interaction_demo import SUBJECT, demo_interaction, sequence_name
    from articap.pipelines.object_demo import demo_objects

    data = args.dir / "data"
    steps = {}
    t = time.perf_counter()
    written = write_dataset(data, seed=args.seed)
    print(f"== simulated dataset: {len(written)} files in {data}")
    demo_captures(data)
    steps["dataset"] = time.perf_counter() - t

    print("\n== objects: axis calibration and per-frame solve, errors against truth")
    t = time.perf_counter()
    demo_objects(data, args.dir / "out" / "objects")
    steps["objects"] = time.perf_counter() - t

    print("\n== hands: stage I (shape, marker offsets) and stage II (every frame), errors against truth")
    t = time.perf_counter()
    demo_hands(data, args.dir / "out" / "hands")
    steps["hands"] = time.perf_counter() - t

    print("\n== interaction: both hands and the object in one capture -> object, hands, contact, evaluate")
    t = time.perf_counter()
    demo_interaction(data, args.dir / "out" / SUBJECT / sequence_name(), seed=args.seed)
    steps["interaction"] = time.perf_counter() - t
    print("\n== time: " + ", ".join(f"{k} {v:.1f} s" for k, v in steps.items())
          + f"; total {sum(steps.values()):.1f} s")
    return 0
