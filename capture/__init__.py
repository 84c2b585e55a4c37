"""Marker data and capture files.

The marker data model: `stream` (MarkerStream), `layout` (marker layouts and label matching), `clean`
(gaps, spikes, swaps), `summary`. The file formats, in `formats`: C3D, MCAP (ROS 2 / ROS 1 / articap
schemas), ARCTIC mocap npy, with `read_markers` / `write_markers` choosing by extension.
"""

from .clean import CleanReport, clean
from .formats import read_markers, write_markers
from .layout import Layout, LayoutMatch, combine, load_layout
from .stream import MarkerStream
from .summary import summarize

__all__ = [
    "MarkerStream", "read_markers", "write_markers", "Layout", "LayoutMatch", "load_layout", "combine",
    "clean", "CleanReport", "summarize",
]
