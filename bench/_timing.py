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


_OPS = {">=": lambda a, b: a >= b, "<=": lambda a, b: a <= b, "<": lambda a, b: a < b, ">": lambda a, b: a > b}


def target(value: float, op: str, goal: float, unit: str = "") -> str:
    """A measured figure against its target, to print beside it: 'target >= 200: pass' (or FAIL).
    op: '>=', '<=', '<' or '>'; unit is printed after the goal ('x', ' s'). Timing alone never fails a bench
    script (shared machines are noisy): this only says."""
    ok = _OPS[op](value, goal)
    return f"target {op} {goal:g}{unit}: {'pass' if ok else 'FAIL'}"
