"""Frames split across threads: contact labels and interaction fields run per frame, their compiled
kernels release the GIL (numba nogil), so pieces of a capture run at once in one process, each writing
its own rows of the outputs. A frame's result does not depend on which piece it is in, so the outputs
are the same for any number of threads (tests/test_frame_threads.py checks it bit for bit).

The number of threads: the caller's, else ARTICAP_THREADS, else every core this process may run on.
A batch of sequences in several worker processes sets ARTICAP_THREADS so that workers x threads does
not exceed the cores (articap.pipelines.batch)."""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

from articap.errors import ArticapError

ENV = "ARTICAP_THREADS"
MIN_PIECE = 16   # frames: a piece's fixed costs (posing, grouping, the calls) stay small against its kernels


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity, e.g. a container's or taskset's share)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:   # not on Linux
        return os.cpu_count() or 1


def thread_count(threads: int | None = None) -> int:
    """threads if given, else $ARTICAP_THREADS, else available_cores(); at least 1."""
    if threads is None:
        env = os.environ.get(ENV, "").strip()
        if not env:
            return available_cores()
        try:
            threads = int(env)
        except ValueError:
            raise ArticapError(f"{ENV} must be a whole number of threads, got {env!r}") from None
    if threads < 1:
        raise ArticapError(f"--threads must be >= 1, got {threads}")
    return int(threads)


def pieces(n: int, threads: int, most: int) -> list[slice]:
    """Contiguous pieces of range(n), none longer than `most`: one thread takes them `most` at a time;
    several take about four pieces each (of at least MIN_PIECE frames), so one slow piece does not
    leave the other threads idle at the end."""
    size = most if threads == 1 else min(most, max(MIN_PIECE, -(-n // (4 * threads))))
    return [slice(a, min(a + size, n)) for a in range(0, n, size)]


def run_pieces(work, n: int, threads: int, most: int, done=None) -> None:
    """work(piece) for pieces(n, threads, most), on `threads` threads (this one when 1); done(piece), if
    given, is called in this thread as each piece finishes (a progress bar's update). The first error
    raised in a piece is raised here, once the pieces already running finish."""
    parts = pieces(n, threads, most)
    if threads == 1 or len(parts) == 1:
        for p in parts:
            work(p)
            if done is not None:
                done(p)
        return
    pool = ThreadPoolExecutor(min(threads, len(parts)))
    try:
        futures = [(p, pool.submit(work, p)) for p in parts]
        for p, f in futures:
            f.result()
            if done is not None:
                done(p)
    finally:   # after an error the pieces not started are dropped
        pool.shutdown(wait=True, cancel_futures=True)
