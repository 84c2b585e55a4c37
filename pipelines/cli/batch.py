"""`articap batch DATASET [GLOB]`: every sequence of a dataset through the pipeline, in parallel; one failing
sequence does not stop the others; the end prints a row per sequence (articap.pipelines.runner.batch)."""
from __future__ import annotations

from articap.pipelines.cli._options import add_run_options, run_overrides

HELP = "run every sequence of a dataset (or those GLOB matches) through the pipeline, in parallel"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="dataset folder holding articap.toml")
    parser.add_argument("glob", nargs="?", default=None, metavar="GLOB",
                        help="only the sequences whose SUBJECT/SEQUENCE matches, e.g. 's01/*' (default all)")
    parser.add_argument("--executor", choices=("local", "dask"), default="local",
                        help="local process pool (default) or Dask distributed (pip install 'articap[dask]')")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="Dask scheduler address, e.g. tcp://10.0.0.1:8786 (default: a local cluster)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="worker processes (default: one per core)")
    add_run_options(parser)


def run(args) -> int:
    from articap.pipelines.runner.batch import format_table, run_batch, summary_line, write_batch_index

    result = run_batch(args.dataset, args.glob, executor=args.executor, scheduler=args.scheduler,
                       workers=args.workers, force=args.force, overrides=run_overrides(args))
    rows = result["rows"]
    print(format_table(rows))
    print(summary_line(rows))
    print(f"index of the reports: {write_batch_index(args.dataset, rows)}")
    return 1 if any(r["status"] == "failed" for r in rows) else 0
