"""The `articap` command line: one subcommand per module in pipelines/commands, named after the module
with "_" written "-" (import_arctic.py is `articap import-arctic`).

A user error (ArticapError) prints one line to stderr and exits 2; anything else is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import warnings

from articap.errors import ArticapError
from articap.pipelines import commands


def _commands():
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            yield info.name.replace("_", "-"), importlib.import_module(f"articap.pipelines.commands.{info.name}")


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


def main(argv: list[str] | None = None) -> int:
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
    except KeyboardInterrupt:
        print("articap: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
