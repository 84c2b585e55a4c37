"""The QA report and the mesh exports of one simulated solved sequence of 2800 frames (23 s at 120 Hz, both
hands and the box, contact labelled): seconds per report, GLB (full rate and 30 Hz keyframes) and PLY
frame, the GLB's size, and the Rerun recording (`articap view`, when rerun-sdk is installed). Target: the report in at most ~3 s.

The folder is the tests' (tests/solved_folder.py: the simulated truth with invalid runs put in, contact by
`articap contact`, markers.npz and clean.json by articap.capture.clean); building it takes about a minute."""
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

from _timing import best_of, target

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from solved_folder import solved_folder  # noqa: E402

from articap.pipelines.operations.view import record  # noqa: E402
from articap.pipelines.outputs.meshes import write_glb, write_ply_frames  # noqa: E402
from articap.pipelines.outputs.report_page import write_report  # noqa: E402

FRAMES = 2800


def main():
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "seq"
        folder.mkdir()
        t0 = time.perf_counter()
        solved_folder(folder, frames=FRAMES)
        print(f"built a {FRAMES}-frame solved-sequence folder in {time.perf_counter() - t0:.0f} s")
        t0 = time.perf_counter()
        write_report(folder)
        cold = time.perf_counter() - t0
        t, path = best_of(lambda: write_report(folder))
        print(f"report.html: {t:.2f} s ({cold:.2f} s the first time in the process, imports included), "
              f"{path.stat().st_size / 1e3:.0f} kB ({target(t, '<=', 3, ' s')})")
        for rate in (None, 30.0):
            t, glb = best_of(lambda rate=rate: write_glb(folder, folder / "s.glb", rate=rate))
            size = glb.stat().st_size
            print(f"GLB at {'every frame' if rate is None else f'{rate:g} Hz keyframes'}: {t:.2f} s, "
                  f"{size / 1e6:.2f} MB ({size / FRAMES / 1e3:.2f} kB per capture frame)")
        frames = range(1000, 1100)
        t, paths = best_of(lambda: write_ply_frames(folder, folder / "meshes", frames), repeat=1)
        print(f"PLY: {1e3 * t / len(paths):.1f} ms per frame ({len(paths)} frames)")
        if importlib.util.find_spec("rerun") is None:
            print("Rerun recording: skipped (pip install 'articap[view]')")
            return
        t, stats = best_of(lambda: record(folder, folder / "s.rrd"))
        print(f"Rerun recording: {t:.2f} s ({FRAMES / t:.0f} frames/s), {stats['bytes'] / 1e6:.1f} MB "
              f"({stats['bytes'] / FRAMES / 1e3:.1f} kB per capture frame)")


if __name__ == "__main__":
    main()
