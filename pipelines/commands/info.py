"""`articap info FILE [--json]`: what a capture holds (rate, frames, markers, units, writer, gaps)."""
from __future__ import annotations

HELP = "show a capture's rate, frames, markers, units, writer and per-marker visibility and gaps"


def add_arguments(parser) -> None:
    parser.add_argument("file", metavar="FILE", help="capture file (.c3d, .mcap, ARCTIC mocap .npy)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--topic", default=None, help="MCAP topic to read when the file has several marker topics")


def run(args) -> int:
    import json
    import warnings

    from articap.capture.formats import read_markers
    from articap.capture.summary import format_summary, summarize

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        stream = read_markers(args.file, topic=args.topic)
    for w in caught:   # still on stderr, and in the JSON: a script reading --json must not miss them
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    summary = summarize(stream)
    summary["warnings"] = [str(w.message) for w in caught]
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    return 0
