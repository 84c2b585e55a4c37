"""One module per CLI verb. Each defines HELP (one line), add_arguments(parser) and run(args) -> int.

Top-level imports stay light (the CLI imports every command to build its parser); heavy imports go in run().
"""


def out_folder(text: str) -> str:
    """argparse type of --out: a folder name, not empty (an empty --out would write into the working folder)."""
    import argparse

    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty name")
    return text


def add_run_options(parser) -> None:
    """--force and --set, shared by `articap pipeline` and `articap batch`."""
    parser.add_argument("--force", action="append", default=[], metavar="STAGE",
                        help="rerun STAGE even if up to date (calibrate, stage1, read, clean, object, hands, "
                             "contact, export, report, or all; repeatable)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                        help="override a setting of articap.toml's [settings] for this run (repeatable)")


def run_overrides(args) -> dict:
    from articap.pipelines.runner.dataset import parse_setting

    return dict(parse_setting(s) for s in args.settings)


def frame_rate(text: str) -> float:
    """argparse type of --rate: a finite frame rate in Hz, > 0."""
    import argparse
    import math

    try:
        hz = float(text)
    except ValueError:
        hz = math.nan
    if not 0 < hz < math.inf:
        raise argparse.ArgumentTypeError(f"expected a frame rate in Hz > 0, got {text!r}")
    return hz
