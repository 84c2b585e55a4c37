"""Marker data: MarkerStream, capture readers and writers, marker layouts, cleaning, simulated captures."""
from .errors import (ArticapError, CalibrationError, CaptureFormatError, LayoutError, MarkerDataError,
                     ModelError)
from .io import read_markers, write_markers
from .stream import MarkerStream

__all__ = [
    "ArticapError", "CalibrationError", "CaptureFormatError", "LayoutError", "MarkerDataError", "ModelError",
    "MarkerStream", "read_markers", "write_markers",
]
