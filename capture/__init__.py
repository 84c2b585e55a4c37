"""Marker data: MarkerStream, capture readers and writers, marker layouts, cleaning, simulated captures."""
from articap.errors import ArticapError, CalibrationError, CaptureFormatError, LayoutError, MarkerDataError, ModelError

from .clean import CleanReport, clean
from .io import read_markers, write_markers
from .layout import Layout, LayoutMatch, combine, load_layout
from .stream import MarkerStream
from .summary import summarize

__all__ = [
    "ArticapError", "CalibrationError", "CaptureFormatError", "LayoutError", "MarkerDataError", "ModelError",
    "MarkerStream", "read_markers", "write_markers", "Layout", "LayoutMatch", "load_layout", "combine",
    "clean", "CleanReport", "summarize",
]
