"""Start-up of the `articap` command, each run a fresh process (what a user waits for):

1. `articap --help` (the parser: every command module imported);
2. `articap pipeline DATASET s01/box_use_01` with every stage up to date (a rerun that finds nothing to do),
   on a small synthesized dataset (one box, one 1 s take) run once for real first.

Median and min/max wall seconds of several runs each (after one untimed run) against the goal (<= 0.3 s),
pass or fail, and the ratio to a bare interpreter start (`python -c pass`, timed here the same way). Timing
alone never fails.

The processes keep their compiled bytecode, as an installed articap does (a cache under the temporary folder,
PYTHONPYCACHEPREFIX, so the checkout gets no __pycache__). When this shell says PYTHONDONTWRITEBYTECODE, the
last lines time both as the shell would run them: every articap module compiled again at each start.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _timing import target

GOAL_S = 0.3
RUNS = 5
KEY = "s01/box_use_01"


def articap() -> list[str]:
    """The console script beside this interpreter (what `make setup` installs), else the module."""
    script = Path(sys.executable).with_name("articap")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "articap.pipelines.cli"]


def wall(cmd: list[str], env: dict, runs: int = RUNS, expect: str | None = None) -> list[float]:
    """Wall seconds of `runs` fresh processes of cmd after an untimed one (each must exit 0 and, if given,
    print `expect`)."""
    times = []
    for _ in range(runs + 1):
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, env=env)
        times.append(time.perf_counter() - t0)
        if r.returncode != 0 or (expect is not None and expect not in r.stdout):
            raise SystemExit(f"{' '.join(cmd)}: exit {r.returncode}\n{r.stdout}{r.stderr}")
    return times[1:]


def line(what: str, times: list[float], base: float) -> str:
    med = statistics.median(times)
    return (f"{what:<34} median {med:.3f} s (min {min(times):.3f}, max {max(times):.3f}; {len(times)} runs) "
            f"= x{med / base:.1f} a bare interpreter; {target(med, '<=', GOAL_S, ' s')}")


def main() -> int:
    cmd = articap()
    shell = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in shell.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = str(Path(tmp) / "pycache")
        ds = Path(tmp) / "ds"
        t0 = time.perf_counter()
        subprocess.run([*cmd, "synth", str(ds), "--seconds", "1", "--objects", "box", "--no-truth-contact"],
                       check=True, capture_output=True, env=env)
        subprocess.run([*cmd, "pipeline", str(ds), KEY], check=True, capture_output=True, env=env)
        print(f"dataset: one box, one 1 s take, synthesized and run once in {time.perf_counter() - t0:.0f} s")
        base = wall([sys.executable, "-c", "pass"], env)
        print(f"{'python -c pass (interpreter start)':<34} median {statistics.median(base):.3f} s "
              f"(min {min(base):.3f}, max {max(base):.3f}; {len(base)} runs)")
        b = statistics.median(base)
        noop = [*cmd, "pipeline", str(ds), KEY]
        up_to_date = f"{KEY}: up to date (nothing changed)"
        print(line("articap --help", wall([*cmd, "--help"], env), b))
        print(line("articap pipeline, nothing to do", wall(noop, env, expect=up_to_date), b))
        if shell.get("PYTHONDONTWRITEBYTECODE"):
            print("as this shell runs them (PYTHONDONTWRITEBYTECODE: articap's modules compiled at every start):")
            for what, times in (("--help", wall([*cmd, "--help"], shell)),
                                ("pipeline, nothing to do", wall(noop, shell, expect=up_to_date))):
                print(f"  {what:<32} median {statistics.median(times):.3f} s (min {min(times):.3f}, "
                      f"max {max(times):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
