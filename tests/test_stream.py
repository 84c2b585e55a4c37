import numpy as np
import pytest

from articap.capture import MarkerStream
from articap.capture.stream import label_twins, unique_labels
from articap.errors import ArticapError, MarkerDataError


def _stream(rng, T=20, M=4):
    pos = rng.normal(size=(T, M, 3))
    pos[3, 1] = np.nan
    return MarkerStream(pos, labels=[f"m{i}" for i in range(M)], rate=100.0)


def test_visible_is_derived_from_finite_positions(rng):
    s = _stream(rng)
    assert s.visible.shape == (20, 4) and not s.visible[3, 1] and s.visible.sum() == 79


def test_duplicate_labels_are_named(rng):
    with pytest.raises(ArticapError, match=r"duplicate marker labels \['a'\]"):
        MarkerStream(rng.normal(size=(2, 3, 3)), labels=["a", "b", "a"])


def test_visible_sample_must_be_finite(rng):
    pos = rng.normal(size=(5, 2, 3))
    pos[2, 0] = np.nan
    with pytest.raises(ValueError, match="marker a is visible at frame 2"):
        MarkerStream(pos, visible=np.ones((5, 2), bool), labels=["a", "b"])


def test_unvouched_positions_become_missing_without_touching_input(rng):
    pos = rng.normal(size=(5, 2, 3))
    vis = np.ones((5, 2), bool)
    vis[1, 1] = False
    s = MarkerStream(pos, visible=vis, labels=["a", "b"])
    assert np.isnan(s.positions[1, 1]).all() and np.isfinite(pos[1, 1]).all()


def test_bad_rate_and_shapes(rng):
    with pytest.raises(MarkerDataError, match="rate"):
        MarkerStream(rng.normal(size=(2, 1, 3)), rate=0)
    # a wrong array shape is the caller's bug, not bad input
    with pytest.raises(ValueError, match=r"expected positions of shape \(T, M, 3\), got \(2, 3\)"):
        MarkerStream(rng.normal(size=(2, 3)))
    with pytest.raises(ValueError, match=r"2 labels for 1 markers"):
        MarkerStream(rng.normal(size=(2, 1, 3)), labels=["a", "b"])
    for field in ("visible", "filled", "residual"):
        with pytest.raises(ValueError, match=rf"expected {field} of shape \(2, 1\), got \(3,\)"):
            MarkerStream(rng.normal(size=(2, 1, 3)), **{field: np.zeros(3)})


def test_select_contiguous_is_a_view_and_missing_label_is_named(rng):
    s = _stream(rng)
    sub = s.select(["m1", "m2"])
    assert sub.labels == ("m1", "m2") and np.shares_memory(sub.positions, s.positions)
    assert s.select(["m3", "m0"]).labels == ("m3", "m0")
    with pytest.raises(ArticapError, match="missing markers \\['zz'\\]"):
        s.select(["zz"])


def test_frames_moves_first_frame(rng):
    s = _stream(rng).replace(first_frame=10)
    sub = s.frames(5, 8)
    assert sub.n_frames == 3 and sub.first_frame == 15
    np.testing.assert_allclose(sub.times, (15 + np.arange(3)) / 100.0)


def test_repeated_file_labels_are_renamed_stably_skipping_names_in_use():
    assert unique_labels(["A", "A", "A~2", "A"]) == (["A", "A~3", "A~2", "A~4"], {"A~3": "A", "A~4": "A"})
    assert unique_labels(["A", "B"]) == (["A", "B"], {})
    labels = ["A", "A~3", "B", "A~x", "A~4"]
    assert label_twins(0, labels) == [0, 1, 4] and label_twins(2, labels) == [2] and label_twins(1, labels) == [1]


def test_a_stream_from_memory_numbers_its_frames_from_1(rng):
    s = MarkerStream(rng.normal(size=(3, 1, 3)), rate=100.0)
    assert s.first_frame == 1 and s.times[0] == pytest.approx(0.01)
