"""articap demo DIR: simulate the embedded default dataset, then run every stage on it with errors against truth."""
from __future__ import annotations

from pathlib import Path

HELP = "simulate a small capture dataset in DIR, process it and print errors against the ground truth"


def add_arguments(p):
    p.add_argument("dir", type=Path, metavar="DIR", help="output folder (dataset in DIR/data, results in DIR/out)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated dataset (default 0)")


def run(args) -> int:
    import tomllib

    import numpy as np

    from articap.capture import clean, read_markers, summarize
    from articap.pipelines.demo_dataset import write_dataset
    from articap.sim.captures import load_truth

    data = args.dir / "data"
    written = write_dataset(data, seed=args.seed)
    print(f"== simulated dataset: {len(written)} files in {data}")
    config = tomllib.loads((data / "articap.toml").read_text())
    print(f"{'capture':28s} {'frames':>6s} {'markers':>7s} {'visible':>8s} {'median error':>13s} "
          f"{'spikes found/true':>17s} {'swaps found/true':>16s} {'gaps filled':>11s}")
    for cap in config["captures"]:
        truth = load_truth(data / cap["truth"])
        for rel in cap["files"]:
            stream = read_markers(data / rel)
            s = summarize(stream)
            seen = stream.visible
            ideal = truth["markers"][:, [list(truth["labels"]).index(lab) for lab in stream.labels]]
            # median error is measurement noise plus format resolution: the truth is noiseless
            err = np.linalg.norm(stream.positions[seen] - ideal[seen], axis=-1)
            _, report = clean(stream)
            c = report.counts()
            hit_sp, hit_sw = matched_detections(report, truth)
            extra = (c["spikes"] - hit_sp) + (c["swaps"] - hit_sw)
            print(f"{rel.split('/')[-1]:28s} {s['frames']:6d} {s['markers']:7d} {s['visible']:8.1%} "
                  f"{np.median(err) * 1e3:10.3f} mm {hit_sp:>10d}/{len(truth['spikes'])} "
                  f"{hit_sw:>14d}/{len(truth['swaps'])} {c['gaps_filled']:>5d}/{c['gaps']}"
                  + (f"  (false detections: {extra})" if extra else ""))

    from articap.pipelines.object_demo import demo_objects

    print("\n== objects: axis calibration and per-frame solve, errors against truth")
    demo_objects(data, args.dir / "out" / "objects")

    from articap.pipelines.hand_demo import demo_hands

    print("\n== hands: stage I (shape, marker offsets) and stage II (every frame), errors against truth")
    demo_hands(data, args.dir / "out" / "hands")
    return 0


def matched_detections(report, truth) -> tuple[int, int]:
    """How many of clean's spikes and swaps ARE true ones: same marker and frame; same pair with start
    and stop within 2 frames. Counting detections alone would score a swap found at the wrong frames
    as found."""
    true_spikes = {(lab, int(f)) for lab, f in truth["spikes"]}
    spikes = sum((sp.label, sp.frame) in true_spikes for sp in report.spikes)
    swaps = sum(any({w.label_a, w.label_b} == {a, b} and abs(w.start - s0) <= 2 and abs(w.stop - s1) <= 2
                    for a, b, s0, s1 in truth["swaps"]) for w in report.swaps)
    return spikes, swaps
