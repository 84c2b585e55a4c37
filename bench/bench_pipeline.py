"""The dataset pipeline end to end, in one run:

1. One simulated 23 s sequence at 120 Hz (2760 frames; both hands and the box in one capture) through every
   stage on ONE core (affinity pinned, BLAS threads 1): wall time against the capture's own duration
   (below 1 = faster than real time), and each stage's share. Calibration and stage I, once per object and
   subject, are timed apart.
2. The same run again with nothing changed: how many times faster (the manifest's cache).
3. `articap batch` on 4 sequences (box and laptop, two takes of 4 s each), 2 Dask workers against 1.
4. From (1), ARCTIC's scale on paper: ~0.93M MoCap frames at 120 Hz (339 sequences).

`--body`: (1) and (2) with the subject's whole body in the capture too (`articap synth --body`: the open body,
Plug-in Gait), its stage coupled to the fitted hands; (3) skipped.
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

from _timing import target

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

ARCTIC_FRAMES = 0.93e6   # 2.1M images / 9 views at 30 fps -> 233k time steps -> x4 at 120 Hz


def one_core():
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})


def long_sequence(root: Path, body: bool = False) -> dict:
    from articap.pipelines.demo.dataset import write_dataset
    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.prepare import prepare_object, prepare_subject
    from articap.pipelines.runner.sequence import run_sequence

    seconds = 23.0
    t = time.perf_counter()
    write_dataset(root, seed=11, seconds=seconds, objects=("box",), truth_contact=False, body=body)
    t_sim = time.perf_counter() - t
    ds = load_dataset(root)
    t = time.perf_counter()
    prepare_object(ds, "box")
    t_cal = time.perf_counter() - t
    t = time.perf_counter()
    prepare_subject(ds, "s01")
    t_s1 = time.perf_counter() - t
    key = ds.sequences[0].key
    t = time.perf_counter()
    first = run_sequence(ds, key, progress=False)
    t_first = time.perf_counter() - t
    assert first["status"] == "done", first
    t = time.perf_counter()
    second = run_sequence(ds, key, progress=False)
    t_second = time.perf_counter() - t
    assert second["status"] == "up to date", second
    import json

    manifest = json.loads((ds.out_dir(ds.sequences[0]) / "manifest.json").read_text())
    shares = {s: e["seconds"] for s, e in manifest["stages"].items()}
    frames = manifest["stages"]["read"]["stats"]["frames"]
    # the same sequence per frame (the sequence estimates off): what they cost, on the machine as it is now
    t = time.perf_counter()
    per = run_sequence(ds.with_settings({"object_sequence": False, "hand_sequence": False, "body_sequence": False}), key,
                       progress=False)
    t_per = time.perf_counter() - t
    assert per["status"] == "done", per
    per_manifest = json.loads((ds.out_dir(ds.sequences[0]) / "manifest.json").read_text())
    per_shares = {s: e["seconds"] for s, e in per_manifest["stages"].items() if s in ("object", "hands", "body")}
    return {"seconds": seconds, "frames": frames, "simulate": t_sim, "calibrate": t_cal, "stage1": t_s1,
            "first": t_first, "second": t_second, "shares": shares, "per_frame": per_shares, "per_frame_total":
            t_per + sum(v for k, v in shares.items() if k not in per["stages"] or per["stages"][k] != "ran")}


def batch_scaling(root: Path) -> dict:
    from articap.pipelines.demo.dataset import write_dataset
    from articap.pipelines.runner.batch import run_batch
    from articap.pipelines.runner.prepare import prepare_object, prepare_subject

    write_dataset(root, seed=12, seconds=4.0, objects=("box", "laptop"), takes=2, truth_contact=False)
    from articap.pipelines.runner.dataset import load_dataset

    ds = load_dataset(root)
    for o in ds.objects:
        prepare_object(ds, o)
    prepare_subject(ds, "s01")
    out = {}
    for n in (1, 2):
        shutil.rmtree(root / "out", ignore_errors=True)
        t = time.perf_counter()
        rows = run_batch(root, executor="dask", workers=n, echo=lambda s: None, progress=False)["rows"]
        out[n] = time.perf_counter() - t
        assert all(r["status"] == "done" for r in rows), rows
    return out


def main() -> int:
    warnings.simplefilter("ignore")
    cores = len(os.sched_getaffinity(0))
    body = "--body" in sys.argv[1:]   # the subject's whole body too (articap synth --body), its stage coupled to the hands
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if body:
            print("batch scaling: skipped with --body")
        elif cores >= 2:
            scale = batch_scaling(tmp / "batch")
            print(f"batch of 4 sequences (4 s each) on Dask: 1 worker {scale[1]:.1f} s, 2 workers {scale[2]:.1f} s: "
                  f"x{scale[1] / scale[2]:.2f} ({target(scale[1] / scale[2], '>=', 1.7, 'x')})")
        else:
            print("batch scaling: skipped, this machine gives one core")
        one_core()
        r = long_sequence(tmp / "long", body=body)
    rt = r["first"] / r["seconds"]
    what = "both hands, the box and the whole body" if body else "both hands and the box"
    print(f"one {r['seconds']:.0f} s sequence ({r['frames']} frames at 120 Hz, {what}) on one core: "
          f"{r['first']:.1f} s = {rt:.2f} x its duration (faster than real time: {target(rt, '<=', 1.0, 'x')})")
    total = sum(r["shares"].values())
    print("  stage shares: " + ", ".join(f"{s} {t:.1f} s ({100 * t / total:.0f}%)" for s, t in r["shares"].items()))
    pf = r["per_frame"]
    print(f"  per frame instead (object_sequence, hand_sequence, body_sequence off; the stages they change run again): "
          f"object {pf.get('object', float('nan')):.1f} s, hands {pf.get('hands', float('nan')):.1f} s"
          + (f", body {pf.get('body', float('nan')):.1f} s" if body else "") + "; the whole run "
          f"~{r['per_frame_total']:.1f} s = {r['per_frame_total'] / r['seconds']:.2f} x its duration")
    print(f"  once per object / subject: calibration {r['calibrate']:.1f} s, stage I {r['stage1']:.1f} s; "
          f"simulating the capture {r['simulate']:.1f} s")
    print(f"second run, nothing changed: {r['second']:.2f} s: x{r['first'] / r['second']:.0f} faster "
          f"({target(r['first'] / r['second'], '>=', 20, 'x')})")
    per_core = r["frames"] / r["first"]
    hours = ARCTIC_FRAMES / per_core / 3600
    print(f"ARCTIC's scale on paper: {ARCTIC_FRAMES / 1e6:.2f}M frames at {per_core:.0f} frames/s per core = "
          f"{hours:.1f} core-hours; on a Dask cluster of N cores ~{hours:.1f}/N h "
          f"(e.g. {60 * hours / 32:.0f} min on 32 cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
