"""`articap pipeline DATASET SUBJECT/SEQUENCE`: one sequence of a dataset through every stage, each only
when its inputs, settings or articap's version changed (articap.pipelines.runner.sequence)."""
from __future__ import annotations

from articap.pipelines.cli._options import add_run_options, run_overrides

HELP = "run one sequence of a dataset through every stage (cached: only what changed reruns)"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="dataset folder holding articap.toml")
    parser.add_argument("sequence", metavar="SUBJECT/SEQUENCE", help="the sequence, e.g. s01/box_use_01")
    add_run_options(parser)


def run(args) -> int:
    from articap.errors import ArticapError
    from articap.pipelines.runner.batch import prepare
    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.sequence import read_pinned, run_sequence
    from articap.pipelines.runner.stages import check_force

    force = check_force(args.force)
    dataset = load_dataset(args.dataset).with_settings(run_overrides(args))
    entry = dataset.sequence(args.sequence)   # its problem in articap.toml, if any, is the error
    dataset.warn_problems([entry])             # the other entries' problems: a warning each
    _, blocked = prepare(dataset, [entry], force)
    if blocked:
        raise ArticapError(blocked[entry.key])
    folder = dataset.out_dir(entry)
    pinned = {k: v for k, v in read_pinned(folder).items() if k not in dataset.run_settings}
    if pinned:
        print(f"{entry.key}: settings kept for this sequence ({folder / 'settings.json'}): "
              + ", ".join(f"{k} = {v}" for k, v in pinned.items()))
    row = run_sequence(dataset, entry.key, force=force, echo=_say)
    if row["status"] == "failed":
        print(f"{entry.key}: failed after {row['seconds']:.1f} s; log in {folder / 'log.txt'}")
        raise ArticapError(row["reason"])
    print(f"{entry.key}: {row['status']} ({row['reason']}) in {row['seconds']:.1f} s; outputs in {folder}")
    if row["report"]:
        print(f"report: {row['report']}")
    return 0


def _say(line: str, warning: bool) -> None:
    """A stage's line as it finishes (stdout), a warning as it is raised (stderr)."""
    import sys

    if warning:
        print(f"warning: {line}", file=sys.stderr)
    else:
        print(line, flush=True)
