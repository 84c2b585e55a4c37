"""One module per CLI verb. Each defines HELP (one line), add_arguments(parser) and run(args) -> int.

Top-level imports stay light (the CLI imports every command to build its parser); heavy imports go in run().
"""


def out_folder(text: str) -> str:
    """argparse type of --out: a folder name, not empty (an empty --out would write into the working folder)."""
    import argparse

    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty name")
    return text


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
