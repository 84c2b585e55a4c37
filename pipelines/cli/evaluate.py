"""`articap evaluate PRED_DIR TRUTH_DIR [--json] [--no-skip]`: ARCTIC's metrics of solved sequences against truth."""
from __future__ import annotations

HELP = ("score solved sequences against their truth with ARCTIC's metrics (MPJPE, MRRPE, AAE, SR, CDev, MDev, "
        "ACC, field errors): per sequence, per object and overall, frame-weighted")


def add_arguments(parser) -> None:
    parser.add_argument("pred", metavar="PRED_DIR", help="a solved-sequence folder (sequence.json) or a folder of them")
    parser.add_argument("truth", metavar="TRUTH_DIR", help="the truth, as PRED_DIR; sequences pair by relative path, "
                        "then by name")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--no-skip", action="store_true",
                        help="score every frame (ARCTIC skips the first and last 10 frames of each sequence)")


def run(args) -> int:
    import json

    from articap.pipelines.operations.evaluate import evaluate, format_report
    from articap.solvers.arctic_metrics import SKIP_FRAMES

    report = evaluate(args.pred, args.truth, skip=0 if args.no_skip else SKIP_FRAMES)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0
