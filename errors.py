"""The one exception family of articap: user errors that the CLI prints as one line (exit 2).

A traceback means a bug; an `ArticapError` means bad input, and its message names the file,
marker or frame and what is wrong with it.
"""


class ArticapError(Exception):
    """Base of every user-facing error."""


class CaptureFormatError(ArticapError):
    """A capture file is empty, truncated, corrupt or of an unsupported kind."""


class MarkerDataError(ArticapError):
    """Marker arrays are inconsistent: shapes, duplicate labels, missing markers, all-NaN."""


class LayoutError(ArticapError):
    """A marker layout or object/subject description is malformed or does not fit the capture."""


class CalibrationError(ArticapError):
    """A calibration capture cannot determine the axis (too little motion, too few markers...)."""


class ModelError(ArticapError):
    """A body/hand model file is missing or unreadable."""
