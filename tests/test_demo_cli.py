from articap.capture.clean import Spike, Swap
from articap.pipelines.capture_demo import matched_detections


class _Report:
    def __init__(self, spikes, swaps):
        self.spikes, self.swaps = spikes, swaps


def test_detections_count_as_found_only_where_the_truth_is():
    truth = {"spikes": [("b4", 964), ("b3", 1052)], "swaps": [("b1", "m1", 43, 92)]}
    right = _Report([Spike("b3", 1052, 0.05), Spike("b4", 964, 0.05)], [Swap("m1", "b1", 43, 92, True)])
    assert matched_detections(right, truth) == (2, 1)
    # the right markers at the wrong frames (a swap flagged on rows 38..42 while 43..91 stay swapped)
    wrong = _Report([Spike("b3", 1000, 0.05)], [Swap("b1", "m1", 38, 43, False)])
    assert matched_detections(wrong, truth) == (0, 0)
