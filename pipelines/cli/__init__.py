"""The `articap` command line: one subcommand per module of this package (those not starting with "_"),
named after the module with "_" written "-" (import_arctic.py is `articap import-arctic`).

A user error (ArticapError) prints one line to stderr and exits 2; anything else is a bug and keeps its traceback.
Ctrl-C, wherever it lands (casadi, or trimesh's imports, which catch BaseException), prints "articap:
interrupted" and exits 130; atomic writes leave no half file behind.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import warnings

from articap.errors import ArticapError


def _commands():
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            yield info.name.replace("_", "-"), importlib.import_module(f"{__name__}.{info.name}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="articap", description="Capture-side processing for hand-object datasets.",
        epilog="`articap COMMAND --help` shows a command's options. Bad input (a missing, empty, truncated or "
               "foreign file, an unknown marker) prints one line naming it and exits with status 2.")
    from articap import __version__

    parser.add_argument("--version", action="version", version=f"articap {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module in _commands():
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr if file is None else file)


class _Interrupt:
    """Ctrl-C that cannot be swallowed. SIGINT raises KeyboardInterrupt as Python's own handler does, and is
    remembered: trimesh wraps its imports (and some of its features) in `except BaseException`, so a Ctrl-C
    while it loads would vanish and the run go on. The audit hook raises it again at the next module import
    and main() checks it once the command returns."""

    pending = False
    hooked = False

    @classmethod
    def handler(cls, signum, frame):
        cls.pending = True
        raise KeyboardInterrupt

    @classmethod
    def audit(cls, event, args):
        if cls.pending and event == "import":
            raise KeyboardInterrupt

    @classmethod
    def install(cls):
        """-> the previous SIGINT handler (None when not on the main thread: signals are not ours there)."""
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            return None
        if not cls.hooked:   # audit hooks cannot be removed: one for the process, idle unless pending
            sys.addaudithook(cls.audit)
            cls.hooked = True
        cls.pending = False
        return signal.signal(signal.SIGINT, cls.handler)


def main(argv: list[str] | None = None) -> int:
    previous = _Interrupt.install()
    try:
        code = _main(argv)
        if _Interrupt.pending:   # swallowed somewhere (trimesh) and the command went on: still an interrupt
            raise KeyboardInterrupt
        return code
    except KeyboardInterrupt:
        _Interrupt.pending = False
        print("articap: interrupted", file=sys.stderr)
        return 130
    finally:
        _Interrupt.pending = False
        if previous is not None:
            import signal

            signal.signal(signal.SIGINT, previous)


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    warnings.showwarning = _one_line_warning
    try:
        return int(args._run(args) or 0)
    except ArticapError as e:
        print(f"articap {args.command}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and closed early: not an error of ours
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (FileNotFoundError, NotADirectoryError, IsADirectoryError, FileExistsError, PermissionError) as e:
        if not e.filename:
            raise
        # a path the user gave that cannot be read or written: their error, not ours (no traceback)
        from articap.capture.formats.atomic import path_problem
        print(f"articap {args.command}: error: {path_problem(e)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
