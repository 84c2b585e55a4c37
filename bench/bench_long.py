"""Long captures: peak memory per stage and output sizes per minute of capture, against the goals.

Two simulated captures of the box held by both hands at 120 Hz (what `articap synth DIR --seconds S --objects
box` writes), 60 s and 180 s long (ARTICAP_BENCH_LONG="60,180" sets the lengths), each written by synth
and then run through every stage in ONE process, as `articap pipeline` runs them; both in child processes:

* synth's peak resident memory (the child's maxrss, truth contact included);
* the pipeline process's resident memory while each stage runs (sampled every 20 ms; what a stage leaves
  behind counts in the stages after it, as in a real run), its maxrss, and the wall time against the
  capture's duration;
* the sizes of contact.npz, hands.npz and markers.npz per minute of capture.

Memory that grows with a capture grows linearly with its frames, so each stage's peak at 20 minutes is
extrapolated from the two lengths (a + b * minutes through both points); the goals: the pipeline's peak
under 2 GB for a 20-minute capture, synth's too, each stage's growth under 50 MB per minute of capture (half
of the 100 MB a minute that alone would fill 2 GB in 20 minutes), and contact.npz at most 100 MB per minute of
capture. Pass or fail is printed; only a run that fails exits 1.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _timing import target

GOAL_MB = 2000.0
GOAL_MINUTES = 20.0
GROWTH_GOAL_MB_PER_MIN = 50.0
CONTACT_GOAL_MB_PER_MIN = 100.0
KEY = "s01/box_use_01"
FILES = ("contact.npz", "hands.npz", "markers.npz")


def child_synth(folder: str, seconds: float) -> dict:
    from articap.pipelines.demo.dataset import write_dataset

    t = time.perf_counter()
    write_dataset(Path(folder), seed=0, seconds=seconds, objects=("box",))
    return {"seconds": time.perf_counter() - t}


def child_pipeline(folder: str) -> dict:
    """Every stage of KEY in this process, RSS sampled per stage (the stage names from the runner's loop)."""
    import threading

    import articap.pipelines.runner.sequence as runner
    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.prepare import prepare_object, prepare_subject

    def rss_mb() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    now = {"stage": None}
    peaks: dict = {}

    def sample():
        while True:
            s = now["stage"]
            if s is not None:
                peaks[s] = max(peaks.get(s, 0.0), rss_mb())
            time.sleep(0.02)

    threading.Thread(target=sample, daemon=True).start()
    run_stage, seconds = runner._run_stage, {}

    def timed(ctx, stage, forced):
        now["stage"] = stage
        t = time.perf_counter()
        try:
            return run_stage(ctx, stage, forced)
        finally:
            seconds[stage] = time.perf_counter() - t
            peaks[stage] = max(peaks.get(stage, 0.0), rss_mb())

    runner._run_stage = timed
    ds = load_dataset(Path(folder))
    now["stage"] = "calibrate, stage I"
    t = time.perf_counter()
    prepare_object(ds, "box")
    prepare_subject(ds, "s01")
    t_prepare = time.perf_counter() - t
    t = time.perf_counter()
    row = runner.run_sequence(ds, KEY, progress=False)
    wall = time.perf_counter() - t
    now["stage"] = None
    if row["status"] != "done":
        raise SystemExit(f"pipeline: {row['status']}: {row['reason']}")
    import resource

    return {"peaks": peaks, "seconds": seconds, "wall": wall, "prepare": t_prepare,
            "maxrss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def run_child(*args) -> tuple[dict, float]:
    """This script as a child process -> (its JSON answer, its maxrss in MB)."""
    out = tempfile.NamedTemporaryFile("w+", suffix=".json", delete=False)
    proc = subprocess.Popen([sys.executable, __file__, "--child", out.name, *map(str, args)])
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, args))}: exit {proc.returncode}")
    answer = json.loads(Path(out.name).read_text())
    os.unlink(out.name)
    return answer, usage.ru_maxrss / 1024


def line(a: float, b: float, x: float, y: float, at: float) -> float:
    """The straight line through (a, x) and (b, y) at `at`."""
    return x + (y - x) * (at - a) / (b - a)


def main() -> int:
    lengths = [float(s) for s in os.environ.get("ARTICAP_BENCH_LONG", "60,180").split(",")]
    if len(lengths) != 2 or not 0 < lengths[0] < lengths[1]:
        raise SystemExit("ARTICAP_BENCH_LONG: two lengths in seconds, shorter first (e.g. 60,180)")
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for seconds in lengths:
            folder = Path(tmp) / f"s{seconds:g}"
            synth, synth_mb = run_child("synth", folder, seconds)
            pipe, pipe_mb = run_child("pipeline", folder)
            out = folder / "out" / KEY
            sizes = {name: (out / name).stat().st_size / 1e6 / (seconds / 60) for name in FILES}
            runs[seconds] = {"synth": synth, "synth_mb": synth_mb, "pipe": pipe, "pipe_mb": pipe_mb, "sizes": sizes}
            frames = round(seconds * 120)
            print(f"{seconds:g} s capture ({frames} frames at 120 Hz, both hands and the box): synth {synth['seconds']:.0f} s, "
                  f"peak {synth_mb:.0f} MB; pipeline {pipe['wall']:.0f} s = {pipe['wall'] / seconds:.2f} x its duration, "
                  f"peak {pipe_mb:.0f} MB")
            print("  peak while each stage runs (MB): " + ", ".join(
                f"{s} {pipe['peaks'][s]:.0f}" for s in pipe["peaks"]))
            print("  per minute of capture: " + ", ".join(f"{n} {mb:.1f} MB" for n, mb in sizes.items()))
    a, b = lengths
    ra, rb = runs[a], runs[b]
    at = 60 * GOAL_MINUTES
    print(f"at {GOAL_MINUTES:g} minutes, straight lines through the {a:g} s and {b:g} s peaks (MB):")
    stages = [s for s in rb["pipe"]["peaks"] if s in ra["pipe"]["peaks"]]
    ext = {s: line(a, b, ra["pipe"]["peaks"][s], rb["pipe"]["peaks"][s], at) for s in stages}
    growth = {s: (rb["pipe"]["peaks"][s] - ra["pipe"]["peaks"][s]) / ((b - a) / 60) for s in stages}
    print("  " + ", ".join(f"{s} {ext[s]:.0f} ({growth[s]:+.0f}/min)" for s in stages))
    worst = max(stages, key=growth.get)
    print(f"largest growth: {worst} {growth[worst]:+.0f} MB per minute, "
          f"{target(growth[worst], '<', GROWTH_GOAL_MB_PER_MIN, ' MB/min')}")
    pipe_20 = max(line(a, b, ra["pipe_mb"], rb["pipe_mb"], at), max(ext.values()))
    synth_20 = line(a, b, ra["synth_mb"], rb["synth_mb"], at)
    print(f"pipeline peak at {GOAL_MINUTES:g} min: {pipe_20:.0f} MB, {target(pipe_20, '<', GOAL_MB, ' MB')}")
    print(f"synth peak at {GOAL_MINUTES:g} min: {synth_20:.0f} MB, {target(synth_20, '<', GOAL_MB, ' MB')}")
    worst = max(ra["sizes"]["contact.npz"], rb["sizes"]["contact.npz"])
    print(f"contact.npz: {ra['sizes']['contact.npz']:.1f} and {rb['sizes']['contact.npz']:.1f} MB per minute of "
          f"capture, {target(worst, '<=', CONTACT_GOAL_MB_PER_MIN, ' MB')}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        import warnings

        warnings.simplefilter("ignore")
        answer_path, what, *rest = sys.argv[2:]
        answer = child_synth(rest[0], float(rest[1])) if what == "synth" else child_pipeline(rest[0])
        Path(answer_path).write_text(json.dumps(answer))
        sys.exit(0)
    sys.exit(main())
