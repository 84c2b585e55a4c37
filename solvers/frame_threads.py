"""Frames split across threads: contact labels and interaction fields run per frame, their compiled
kernels release the GIL (numba nogil), so pieces of a capture run at once in one process, each writing
its own rows of the outputs. A frame's result does not depend on which piece it is in, so the outputs
are the same for any number of threads (tests/test_frame_threads.py checks it bit for bit).

The number of threads: the caller's, else ARTICAP_THREADS, else every core this process may run on.
A batch of sequences in several worker processes sets ARTICAP_THREADS so that workers x threads does
not exceed the cores (articap.pipelines.runner.batch)."""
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
    several take about four pieces each (of at least MIN_PIECE frames): frames differ in cost (a hand
    touching the object costs more than one far from it), so one slow piece must not leave the other
    threads idle at the end."""
    size = most if threads == 1 else min(most, max(MIN_PIECE, -(-n // (4 * threads))))
    return [slice(a, min(a + size, n)) for a in range(0, n, size)]


def run_tasks(tasks: list, threads: int, done=None) -> None:
    """Each task() (no arguments) on `threads` threads (in this thread when 1), in the order given; done(i),
    if given, is called in this thread as task i finishes (a progress bar's update). The first error raised
    in a task is raised here, once the tasks already running finish; the tasks not started are dropped."""
    if threads == 1 or len(tasks) <= 1:
        for i, task in enumerate(tasks):
            task()
            if done is not None:
                done(i)
        return
    pool = ThreadPoolExecutor(min(threads, len(tasks)))
    try:
        futures = [pool.submit(task) for task in tasks]
        for i, f in enumerate(futures):
            f.result()
            if done is not None:
                done(i)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def run_pieces(work, n: int, threads: int, most: int, done=None) -> None:
    """work(piece) for each of pieces(n, threads, most) on `threads` threads; done(piece) as each finishes."""
    parts = pieces(n, threads, most)
    run_tasks([lambda p=p: work(p) for p in parts], threads, None if done is None else (lambda i: done(parts[i])))
