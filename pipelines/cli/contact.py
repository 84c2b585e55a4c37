"""`articap contact SEQUENCE_DIR [--threshold-mm X] [--frames A:B] [--threads N]`: contact labels and interaction
fields of a solved sequence from its cached fits (object.npz, hands.npz), without refitting. The frames are
split across N threads (default: $ARTICAP_THREADS, else every core); the labels are the same for any N.

`articap contact --dataset DATASET SUBJECT/SEQUENCE [--threshold-mm X]` does the same for a sequence of a
dataset as its pipeline's contact stage, recorded in the manifest, then the stages after it (export, report).
A threshold given here is kept for that sequence (its settings.json): later pipeline and batch runs use it
until it is given again (articap.toml's value unpins it); without one, the dataset's applies.

`articap contact SEQUENCE_DIR --check N` writes nothing: N frames of its contact.npz are recomputed with python-fcl
and compared (articap.pipelines.operations.contact_check); exit 1 when they differ."""
from __future__ import annotations

import os

HELP = "label hand-object contact and interaction fields of a solved sequence (writes contact.npz and heatmaps)"


def add_arguments(parser) -> None:
    parser.add_argument("sequence", metavar="SEQUENCE",
                        help="the sequence: a solved-sequence folder (sequence.json, object.npz, hands.npz), or with "
                             "--dataset its SUBJECT/SEQUENCE name, e.g. s01/box_use_01")
    parser.add_argument("--dataset", default=None, metavar="DATASET", help="dataset folder holding articap.toml")
    parser.add_argument("--threshold-mm", type=float, default=None, metavar="MM",
                        help="a vertex outside the other mesh is in contact within this distance of its surface "
                             "(default 3, ARCTIC's)")
    parser.add_argument("--frames", default=None, metavar="A:B",
                        help="only the capture's frames A to B-1 (its own frame numbers; default all)")
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="frames split across N threads (default: $ARTICAP_THREADS, else every core)")
    parser.add_argument("--check", type=int, default=None, metavar="N",
                        help="write nothing: recompute N frames of contact.npz with python-fcl (distances, crossing "
                             "triangles; pip install 'articap[fcl]') and report the agreement; exit 1 if it differs")


def run(args) -> int:
    if args.dataset is not None:
        return _run_dataset(args)
    if args.check is not None:
        from articap.pipelines.files.sequence_folder import read_sequence
        from articap.pipelines.operations.contact_check import check

        seq = read_sequence(args.sequence)
        return _print_check(check(seq, args.check, threshold_mm=args.threshold_mm, frames=args.frames))
    written, s, cfg = contact_folder(args.sequence, threshold_mm=args.threshold_mm, frames=args.frames,
                                     threads=args.threads)
    _print_stats(s, cfg.threshold_m * 1e3, cfg.penetration_cutoff_m * 1e3)
    for path in written:
        print(f"wrote {path}")
    return 0


def contact_folder(folder, **options) -> tuple[list, dict, object]:
    """The command on a solved-sequence folder: opened (read_sequence), labelled (operations.contact.contact,
    with its options), contact.npz and the heatmaps written into it -> (paths, stats, ContactConfig)."""
    from articap.pipelines.files.sequence_folder import read_sequence
    from articap.pipelines.operations.contact import contact
    from articap.pipelines.outputs.contact_outputs import write_contact_outputs

    seq = read_sequence(folder)
    run = contact(seq, **options)
    return write_contact_outputs(seq.folder, run), run.stats(), run.config


def _print_check(c: dict) -> int:
    """A line per frame (distance difference, labels, rings per hand-part pair), then the verdict."""
    print(f"check of {c['file']} with python-fcl ({len(c['frames'])} frames; unsigned distances and crossing "
          "triangles by FCL, signs by articap's inside test):")
    for x in c["frames"]:
        crossing = {k: v for k, v in x["pairs"].items() if v["fcl_vertices"] or v["articap_vertices"]}
        rings = ", ".join(f"{k} {v['fcl_pairs']} triangle pairs, ring vertices {v['fcl_vertices']} fcl / "
                          f"{v['articap_vertices']} articap" + (f" ({v['differ']} differ)" if v["differ"] else "")
                          for k, v in crossing.items())
        rest = [k for k in x["pairs"] if k not in crossing]
        print(f"  frame {x['frame']}: max |distance difference| {x['max_diff_m']:.2e} m, labels "
              f"{x['labels'] - x['label_diffs']}/{x['labels']} agree; " + "; ".join(
                  ([rings] if rings else []) + ([f"{', '.join(rest)} not crossing (both)"] if rest else [])))
    verdict = "agree" if c["ok"] else "DISAGREE"
    print(f"{verdict}: max |distance difference| {c['max_diff_m']:.2e} m (tolerance {c['tolerance_m']:g} m), "
          f"{c['label_diffs']} labels and {c['ring_diffs']} ring vertices differ")
    return 0 if c["ok"] else 1


def _run_dataset(args) -> int:
    from articap.errors import ArticapError
    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.sequence import rerun_stage

    if args.frames is not None:
        raise ArticapError("--frames is for a solved-sequence folder; a dataset's contact stage labels every frame")
    if args.check is not None:
        raise ArticapError(f"--check is for a solved-sequence folder: give {args.dataset}/out/{args.sequence}")
    if args.threads is not None:   # the stage reads it as every other run of the pipeline does
        from articap.solvers.frame_threads import ENV, thread_count

        os.environ[ENV] = str(thread_count(args.threads))
    dataset = load_dataset(args.dataset)
    pin = None if args.threshold_mm is None else {"contact_threshold_mm": args.threshold_mm}
    entry = rerun_stage(dataset, args.sequence, "contact", pin=pin, echo=_warn)
    if pin is not None:
        toml = dataset.settings["contact_threshold_mm"]
        print(f"contact_threshold_mm {args.threshold_mm:g} mm kept for {args.sequence}: later pipeline and batch runs "
              + ("follow articap.toml again" if args.threshold_mm == toml else
                 f"use it, not articap.toml's {toml:g} mm (give --threshold-mm {toml:g} to follow articap.toml again)"))
    s = entry["stats"]
    if "frames" not in s:
        print(f"contact: {s.get('contact', 'nothing to label')}")
        return 0
    _print_stats(s, entry["settings"]["contact_threshold_mm"], entry["settings"]["penetration_cutoff_mm"])
    for rel in entry["outputs"]:
        print(f"wrote {dataset.root / 'out' / args.sequence / rel}")
    return 0


def _warn(line: str, warning: bool) -> None:
    import sys

    if warning:
        print(f"warning: {line}", file=sys.stderr)


def _print_stats(s: dict, threshold_mm: float, cutoff_mm: float) -> None:
    print(f"contact: {s['frames']} frames, threshold {threshold_mm:g} mm, penetration cut-off "
          f"{cutoff_mm:g} mm; labels {s['frames'] / max(s['label_seconds'], 1e-9):.0f} "
          f"frames/s, fields {s['frames'] / max(s['field_seconds'], 1e-9):.0f} frames/s")
    from articap.capture.layout import SIDES

    for side in SIDES:
        if side in s:
            h = s[side]
            print(f"  {side} hand: {h['contact_frames']} of {h['valid']} valid frames in contact, "
                  f"{h['mean_vertices']:.0f} vertices on average when touching")
