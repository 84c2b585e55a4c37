"""Capture file formats (C3D, MCAP, ARCTIC npy) and atomic writes; `read_markers` / `write_markers` are the
one entry point per direction, the format chosen by the extension."""
from __future__ import annotations

import importlib
import os
from pathlib import Path

from articap.capture.stream import MarkerStream
from articap.errors import CaptureFormatError


class CaptureWarning(UserWarning):
    """A capture file was read, but something in it was odd (the message names the file)."""


# extension -> (module, reader, writer); writer None where the format is read-only
_FORMATS = {
    ".c3d": ("articap.capture.formats.c3d", "read_c3d", "write_c3d"),
    ".mcap": ("articap.capture.formats.mcap", "read_mcap", "write_mcap"),
    ".npy": ("articap.capture.formats.arctic", "read_arctic_npy", None),
}


def _lookup(path: Path, kind: str):
    ext = path.suffix.lower()
    if kind == "read" and ext not in _FORMATS and path.is_dir():
        raise CaptureFormatError(f"{path}: is a directory, not a capture file")
    if ext not in _FORMATS:
        known = ", ".join(sorted(_FORMATS))
        raise CaptureFormatError(f"{path}: unsupported capture extension {ext or '(none)'!r}; articap reads {known}")
    module, reader, writer = _FORMATS[ext]
    name = reader if kind == "read" else writer
    if name is None:
        raise CaptureFormatError(f"{path}: articap reads {ext} files but does not write them")
    return getattr(importlib.import_module(module), name)


def read_markers(path: str | os.PathLike, *, topic: str | None = None, **options) -> MarkerStream:
    """Read a capture file (.c3d, .mcap, ARCTIC mocap .npy) into a MarkerStream in metres.

    topic : the MCAP topic to read when the file has several marker topics (MCAP only).
    """
    path = Path(path)
    reader = _lookup(path, "read")
    if not path.is_file():
        raise CaptureFormatError(f"{path}: " + ("is a directory, not a capture file" if path.is_dir() else "no such file"))
    if topic is not None:
        if path.suffix.lower() != ".mcap":
            raise CaptureFormatError(f"{path}: a topic ({topic!r}) applies to MCAP files only")
        options["topic"] = topic
    return reader(path, **options)


def write_markers(stream: MarkerStream, path: str | os.PathLike, **options) -> Path:
    """Write a MarkerStream (.c3d or .mcap), atomically; returns the path."""
    path = Path(path)
    _lookup(path, "write")(stream, path, **options)
    return path
