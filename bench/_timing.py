"""Timing helper shared by the bench scripts (they run as `python bench/bench_<x>.py`, so this imports directly)."""
import time


def best_of(fn, repeat=3, *, clock=time.perf_counter):
    """-> (fastest of `repeat` runs in seconds, fn's last result); the minimum is the least noisy figure."""
    times, out = [], None
    for _ in range(repeat):
        t0 = clock()
        out = fn()
        times.append(clock() - t0)
    return min(times), out
