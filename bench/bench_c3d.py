"""Benchmark read_c3d against the `c3d` package's read_frames loop on a 60-marker x 60000-frame file.

Run from the repo root: python bench/bench_c3d.py. The file (written by articap's writer, ~2 %
gaps, real residuals) lives in a temporary folder. Both readers run in this process on the same
file; their values must be identical to float32 resolution (the file's own resolution), or the
script exits 1. Timing alone never fails it; the goal is articap >= 5x faster.
"""
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from _timing import best_of, target

from articap.capture.formats.c3d import read_c3d, write_c3d
from articap.capture.stream import MarkerStream

T, M = 60_000, 60
GOAL = 5.0


def make_stream(rng) -> MarkerStream:
    t = np.arange(T)[:, None, None] / 120.0
    base = rng.uniform(-1.0, 1.0, size=(1, M, 3))
    pos = base + 0.2 * np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 6, size=(1, M, 3)))
    visible = rng.random((T, M)) > 0.02
    residual = np.where(visible, rng.uniform(0.0, 0.002, size=(T, M)), np.nan)
    return MarkerStream(np.where(visible[..., None], pos, np.nan), visible,
                        labels=[f"M{i:02d}" for i in range(M)], rate=120.0, first_frame=1, residual=residual)


def read_with_c3d_package(path):
    """The baseline: c3d.Reader(...).read_frames(), points collected frame by frame into an array."""
    import c3d

    with warnings.catch_warnings(), open(path, "rb") as fh:
        warnings.simplefilter("ignore")
        reader = c3d.Reader(fh)
        points = np.empty((reader.frame_count, reader.point_used, 5), np.float32)
        n = 0
        for _, pts, _ in reader.read_frames(copy=False):
            points[n] = pts
            n += 1
    return points[:n]




def main() -> int:
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.c3d"
        t0 = time.perf_counter()
        write_c3d(make_stream(rng), path)
        t_write = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6
        # interleaved rounds, best of each: both readers see the same machine load
        t_ours = t_base = float("inf")
        for _ in range(2):
            t, s = best_of(lambda: read_c3d(path), 3)
            t_ours = min(t_ours, t)
            t, ref = best_of(lambda: read_with_c3d_package(path), 1)
            t_base = min(t_base, t)

    ok = True
    gaps_ref = ref[..., 3] < 0
    if not np.array_equal(~gaps_ref, s.visible):
        print("MISMATCH: gaps differ from the c3d package")
        ok = False
    # identical to the file's float32 millimetres
    ours_mm = (s.positions * 1000.0).astype(np.float32)
    vis = s.visible
    if not np.array_equal(ours_mm[vis], ref[..., :3][vis]):
        print(f"MISMATCH: positions differ, max {np.abs(ours_mm[vis] - ref[..., :3][vis]).max()} mm")
        ok = False
    res_ref = ref[..., 3][vis].astype(np.float64)
    if np.abs(s.residual[vis] * 1000.0 - res_ref).max() > 1e-6 * max(1.0, res_ref.max()):
        print("MISMATCH: residuals differ")
        ok = False

    ratio = t_base / t_ours
    print(f"C3D {M} markers x {T} frames ({size_mb:.1f} MB, {1 - vis.mean():.1%} gaps); write {t_write:.2f} s")
    print(f"  articap read_c3d        {t_ours * 1e3:8.1f} ms (best of 6)")
    print(f"  c3d read_frames loop    {t_base * 1e3:8.1f} ms (best of 2)")
    print(f"  speed-up                {ratio:8.1f}x ({target(ratio, '>=', GOAL, 'x')})")
    print(f"  values identical to float32: {'yes' if ok else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
