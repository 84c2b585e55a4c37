"""`articap demo [DIR]`: simulate the default dataset in DIR, run the batch on it and score it against the truth."""
from __future__ import annotations

from pathlib import Path

HELP = "simulate a small dataset (two objects, a subject, interactions) in DIR, run the batch, score it against the truth"


def add_arguments(p):
    p.add_argument("dir", type=Path, nargs="?", default=Path("out/demo"), metavar="DIR",
                   help="dataset folder to write and process (default out/demo; results in DIR/out)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated dataset (default 0)")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="worker processes (default: one per core)")


def run(args) -> int:
    from articap.pipelines.demo.run import run_demo

    result = run_demo(args.dir, seed=args.seed, workers=args.workers)
    return 1 if any(r["status"] == "failed" for r in result["batch"]["rows"]) else 0
