"""Progress bars on stderr (tqdm) when it is a terminal, and nothing (not even tqdm's import) when not."""
from __future__ import annotations

import sys


def progress_bar(total: int, desc: str, enabled: bool | None, unit: str = "stage", leave: bool = False):
    """A tqdm bar on stderr when it is a terminal (enabled None) or when asked; silent otherwise."""
    on = sys.stderr.isatty() if enabled is None else enabled
    if not on:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=leave, file=sys.stderr)


class _NoBar:
    """A bar that is off: what tqdm(disable=True) does for the calls made here (nothing), without importing tqdm."""

    def update(self, n=1):
        pass

    def set_postfix_str(self, s="", refresh=True):
        pass

    def close(self):
        pass
