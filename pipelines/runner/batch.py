"""`articap batch`: every sequence of a dataset (or those a glob picks) through the pipeline, in parallel.

First, in this process, what sequences share: each object's calibration and each subject's stage I (they
write the object's and subject's folders, so they must not race). Then the sequences, each in its own
output folder, on a local process pool (default) or a Dask distributed cluster (`articap[dask]`). A
failing sequence (or object, or subject) fails only the sequences that need it; the batch goes on, and
ends with one row per sequence: done, up to date, or failed with its one-line reason. So does a problem of
one entry of articap.toml (runner.dataset): a sequence with one is a failed row with it, and the problems
of what the batch leaves out (sequences its GLOB does not match, objects no sequence of it needs) are warnings.
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path

from articap.errors import ArticapError
from articap.pipelines.files.folders import writable_folder
from articap.pipelines.runner.dataset import load_dataset
from articap.pipelines.runner.prepare import prepare_object, prepare_subject
from articap.pipelines.runner.progress import progress_bar
from articap.pipelines.runner.sequence import run_sequence
from articap.solvers.frame_threads import ENV, available_cores
from articap.solvers.kernels import warm_kernels

EXECUTORS = ("local", "dask")


def _one(root: str, key: str, overrides: dict, force: tuple, threads: int | None = None) -> dict:
    """One sequence in a worker: the dataset is read there (a path and a key travel, not the data).
    threads: the worker's share of the cores for the contact stage's threads, unless $ARTICAP_THREADS says."""
    if threads is not None:
        os.environ.setdefault(ENV, str(threads))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the main process already said what the dataset warns about
        dataset = load_dataset(root).with_settings(overrides)
    return run_sequence(dataset, key, force=force, progress=False)


def prepare(dataset, sequences, force=(), echo=print) -> tuple[list[dict], dict]:
    """Calibrate the objects and fit stage I of the subjects these sequences need, saying a line for each.
    -> (one row per object and subject, {sequence key: reason} for sequences whose object or subject failed)."""
    from articap.pipelines.runner.dataset import DatasetError

    rows, blocked = [], {}
    needs = [("object", o, prepare_object, "calibrate") for o in dict.fromkeys(s.object for s in sequences)]
    needs += [("subject", s, prepare_subject, "stage1") for s in dict.fromkeys(s.subject for s in sequences) if s]
    for kind, name, fn, stage in needs:
        ent = (dataset.objects if kind == "object" else dataset.subjects).get(name)
        try:
            if ent is not None and ent.problem:   # articap.toml's: [objects.<name>] calibration that does not exist...
                raise DatasetError(ent.problem)
            row = fn(dataset, name, force=stage in force)
        except ArticapError as e:
            row = {kind: name, "status": "failed", "reason": str(e), "seconds": 0.0}
            for s in sequences:
                if getattr(s, kind) == name:
                    blocked.setdefault(s.key, f"{kind} {name}: {e}")
        rows.append(row)
        echo(f"{kind} {name}: {row['status']} ({row['reason']})")
    return rows, blocked


def run_batch(root, pattern: str | None = None, *, executor: str = "local", scheduler: str | None = None,
              workers: int | None = None, force=(), overrides: dict | None = None, progress: bool | None = None,
              echo=print, warn=None) -> dict:
    """-> {"prepared": rows of objects and subjects, "rows": one row per sequence (runner.run_sequence's)}.
    echo(line) says what is prepared; warn(line) each warning a sequence's stages raised (default: stderr)."""
    import sys

    warn = warn or (lambda line: print(line, file=sys.stderr))
    from articap.pipelines.runner.stages import check_force

    if executor not in EXECUTORS:
        raise ArticapError(f"--executor {executor!r}: expected one of {', '.join(EXECUTORS)}")
    if workers is not None and workers < 1:
        raise ArticapError(f"--workers must be >= 1, got {workers}")
    force = tuple(sorted(check_force(force)))
    overrides = dict(overrides or {})
    dataset = load_dataset(root).with_settings(overrides)
    sequences = dataset.select(pattern)
    writable_folder(dataset.out)   # before any work: every sequence and the index are written there
    dataset.warn_problems(sequences)   # what this batch leaves out; its own sequences' problems are rows
    runnable = [s for s in sequences if not s.problem]
    prepared, blocked = prepare(dataset, runnable, force, echo)
    blocked = {**{s.key: s.problem for s in sequences if s.problem}, **blocked}
    todo = [s.key for s in runnable if s.key not in blocked]
    results = {k: {"sequence": k, "status": "failed", "reason": r, "seconds": 0.0, "report": None}
               for k, r in blocked.items()}
    run = _dask if executor == "dask" else _local
    for row in run(str(dataset.root), todo, overrides, force, workers, scheduler, progress):
        results[row["sequence"]] = row
        for line in row.get("warning_lines", ()):   # said once, when its sequence is done, with its name
            warn(f"warning: {row['sequence']}: {line}")
    rows = [results[s.key] for s in sequences]
    return {"prepared": prepared, "rows": rows}


def _local(root, keys, overrides, force, workers, scheduler, progress):
    """A process pool (spawned: no inherited threads or locks); one worker runs in this process."""
    if scheduler is not None:
        raise ArticapError("--scheduler is for --executor dask")
    workers = min(workers or os.cpu_count() or 1, max(len(keys), 1))
    bar = progress_bar(len(keys), "batch", progress, unit="seq", leave=True)
    if workers == 1:
        for k in keys:
            yield _one(root, k, overrides, force)
            bar.update()
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        share = max(1, available_cores() // workers)   # workers x threads within the cores
        warm_kernels(labelling=False)   # compiled here once (or loaded): the workers load numba's cache instead of
        # each compiling; the label kernels only where a raw capture needs them (a worker compiles them then)
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_ignore_sigint)
        try:
            with _sigint_blocked():   # the workers start (spawned in submit) with Ctrl-C blocked
                futures = {pool.submit(_one, root, k, overrides, force, share): k for k in keys}
            for f in as_completed(futures):
                yield _row_of(f, futures[f])
                bar.update()
        except BaseException:   # Ctrl-C here: the workers ignore it, so they are stopped, not waited for
            _stop_workers(pool)
            raise
        pool.shutdown()
    bar.close()


def _ignore_sigint() -> None:
    """A pool worker ignores SIGINT: Ctrl-C at a terminal signals the whole process group, and each worker
    would print its own KeyboardInterrupt traceback (in numba's llvmlite, mid-import). The parent says
    'articap: interrupted' and stops them. Spawned with SIGINT blocked, the worker unblocks it once ignored."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


class _sigint_blocked:
    """SIGINT blocked in this thread while the pool spawns its workers (a child inherits the mask, so a Ctrl-C
    before its initializer runs waits, then is ignored); here one that came meanwhile is raised at the exit."""

    def __enter__(self):
        import signal

        self.mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

    def __exit__(self, *exc):
        import signal

        signal.pthread_sigmask(signal.SIG_SETMASK, self.mask)


def _stop_workers(pool) -> None:
    """Terminate the pool's workers (SIGTERM; their writes are atomic, a rerun clears what they left) and drop
    its queued tasks."""
    stop = getattr(pool, "terminate_workers", None)   # Python >= 3.14
    if stop is not None:
        stop()
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        p.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.join(timeout=5)


def _row_of(future, key: str) -> dict:
    """A finished task's row; a worker that died (killed, out of memory) fails its sequence, not the batch."""
    try:
        return future.result()
    except Exception as e:  # noqa: BLE001 - a dead worker fails its sequence, not the batch
        return {"sequence": key, "status": "failed", "reason": f"worker failed ({type(e).__name__}: {e})",
                "seconds": 0.0, "report": None}


def _dask(root, keys, overrides, force, workers, scheduler, progress):
    """Dask distributed: the cluster at `scheduler`, or a LocalCluster of `workers` single-threaded processes."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ArticapError("--executor dask needs Dask distributed: pip install 'articap[dask]'") from None
    if scheduler is not None:
        cluster, client = None, Client(scheduler, timeout="10s")
    else:
        warm_kernels(labelling=False)   # as _local: the cluster's workers share this machine's numba cache
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    bar = progress_bar(len(keys), "batch", progress, unit="seq", leave=True)
    try:
        # a task takes one thread (a Dask worker runs as many tasks at once as it has threads, a LocalCluster's
        # one), unless $ARTICAP_THREADS on the worker says otherwise
        futures = client.map(_one, [root] * len(keys), keys, [overrides] * len(keys), [force] * len(keys),
                             [1] * len(keys), pure=False)
        key_of = {f.key: k for f, k in zip(futures, keys)}
        for f in as_completed(futures):
            yield _row_of(f, key_of[f.key])
            bar.update()
    finally:
        bar.close()
        client.close()
        if cluster is not None:
            cluster.close()


def format_table(rows: list[dict]) -> str:
    """One line per sequence: name, status, seconds, reason."""
    w = max([len("sequence")] + [len(r["sequence"]) for r in rows])
    lines = [f"{'sequence':<{w}}  {'status':<10}  {'seconds':>7}  {'warnings':>8}  reason"]
    lines += [f"{r['sequence']:<{w}}  {r['status']:<10}  {r['seconds']:7.1f}  {r.get('warnings', 0):8d}  {r['reason']}"
              for r in rows]
    return "\n".join(lines)


def summary_line(rows: list[dict]) -> str:
    counts = {s: sum(r["status"] == s for r in rows) for s in ("done", "up to date", "failed")}
    n_warn = sum(r.get("warnings", 0) for r in rows)
    return f"{len(rows)} sequences: " + ", ".join(f"{n} {s}" for s, n in counts.items()) + \
        (f"; {n_warn} warning{'s' if n_warn != 1 else ''} (printed above, and in each report)" if n_warn else "")


def write_batch_index(dataset_root, rows: list[dict]) -> Path:
    """DATASET/out/index.html linking every sequence's report and recording (paths relative to out/) with its
    status."""
    from articap.pipelines.outputs.index_page import write_index

    out = Path(dataset_root) / "out"
    return write_index(out, [{**r, **{k: os.path.relpath(r[k], out) if r.get(k) else None for k in ("report", "recording")}}
                             for r in rows])
