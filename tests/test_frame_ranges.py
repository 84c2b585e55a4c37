"""Runs of frames (articap.capture.summary.frame_ranges / format_ranges): calib.json's frames_unused and
the commands' "invalid frames" lines."""
import numpy as np

from articap.capture.summary import format_ranges, frame_ranges


def test_frame_ranges_are_half_open_runs_including_both_ends():
    mask = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1], bool)
    assert frame_ranges(mask) == [[0, 2], [4, 5], [6, 9]]
    assert all(type(x) is int for r in frame_ranges(mask) for x in r)   # JSON-ready
    assert frame_ranges(np.zeros(5, bool)) == [] and frame_ranges(np.zeros(0, bool)) == []
    assert frame_ranges(np.ones(3, bool)) == [[0, 3]]


def test_format_ranges_writes_inclusive_rows_and_cuts_after_most():
    mask = np.zeros(40, bool)
    mask[[3, 10, 11, 12, 20, 30, 31]] = True
    assert format_ranges(mask) == "3, 10-12, 20, 30-31"
    assert format_ranges(mask, most=2) == "3, 10-12, ... (4 runs)"
    assert format_ranges(mask, most=2, more=" ...") == "3, 10-12 ..."
    assert format_ranges(np.zeros(4, bool)) == ""
