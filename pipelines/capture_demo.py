"""The captures part of `articap demo`: every simulated capture of a dataset read back and cleaned, and
its measurement error, spikes, swaps and filled gaps scored against the simulation's ground truth."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from articap.capture import clean, read_markers, summarize
from articap.sim.captures import load_truth


def demo_captures(dataset_dir: str | Path) -> None:
    """Print one line per capture file listed in dataset_dir/articap.toml (written by
    articap.pipelines.demo_dataset): frames, markers, visible fraction, median error against the truth
    (mm), clean's spikes and swaps that are true ones, gaps filled."""
    data = Path(dataset_dir)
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


def matched_detections(report, truth) -> tuple[int, int]:
    """How many of clean's spikes and swaps ARE true ones: same marker and frame; same pair with start
    and stop within 2 frames. Counting detections alone would score a swap found at the wrong frames
    as found."""
    true_spikes = {(lab, int(f)) for lab, f in truth["spikes"]}
    spikes = sum((sp.label, sp.frame) in true_spikes for sp in report.spikes)
    swaps = sum(any({w.label_a, w.label_b} == {a, b} and abs(w.start - s0) <= 2 and abs(w.stop - s1) <= 2
                    for a, b, s0, s1 in truth["swaps"]) for w in report.swaps)
    return spikes, swaps
