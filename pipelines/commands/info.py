"""`articap info FILE [--json]`: what a capture holds (rate, frames, markers, units, writer, gaps)."""
from __future__ import annotations

HELP = "show a capture's rate, frames, markers, units, writer and per-marker visibility and gaps"


def add_arguments(parser) -> None:
    parser.add_argument("file", metavar="FILE", help="capture file (.c3d, .mcap, ARCTIC mocap .npy)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def run(args) -> int:
    import json

    from capture.io import read_markers
    from capture.summary import format_summary, summarize

    summary = summarize(read_markers(args.file))
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    return 0
