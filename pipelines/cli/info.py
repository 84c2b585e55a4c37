"""`articap info FILE... [--json]`: what captures hold (rate, frames, markers, units, writer, gaps)."""
from __future__ import annotations

HELP = "show captures' rate, frames, markers, units, writer and per-marker visibility and gaps"


def add_arguments(parser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE", help="capture file(s) (.c3d, .mcap, ARCTIC mocap .npy)")
    parser.add_argument("--json", action="store_true",
                        help="print JSON instead of tables: one object for one file, a list of them for several")
    parser.add_argument("--topic", default=None, help="MCAP topic to read when a file has several marker topics")


def run(args) -> int:
    import json
    import warnings

    read = [_summary(path, args.topic) for path in args.files]  # every file read before any output
    for _, caught in read:   # still on stderr, and in the JSON: a script reading --json must not miss them
        for w in caught:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    summaries = [s for s, _ in read]
    if args.json:
        print(json.dumps(summaries[0] if len(summaries) == 1 else summaries, indent=2))
    else:
        from articap.capture.summary import format_summary

        print("\n\n".join(format_summary(s) for s in summaries))
    return 0


def _summary(path, topic):
    """(summarize() of one capture with its reader's warnings under "warnings", the warnings caught)."""
    import warnings

    from articap.capture.formats import read_markers
    from articap.capture.summary import summarize

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        stream = read_markers(path, topic=topic)
    summary = summarize(stream)
    summary["warnings"] = [str(w.message) for w in caught]
    return summary, caught
