"""Frames split across threads (articap.solvers.frame_threads): the same labels and fields for any number
of threads, bit for bit; pieces that cover every frame once; errors that name the setting."""
import dataclasses
import time

import numpy as np
import pytest

from articap.errors import ArticapError
from articap.pipelines.demo.truth import truth_tracks
from articap.sim.interaction import simulate_interaction
from articap.sim.objects import procedural_objects
from articap.solvers.contact import contact_sequence
from articap.solvers.fields import interaction_fields
from articap.solvers.frame_threads import ENV, MIN_PIECE, pieces, run_pieces, thread_count


@pytest.fixture(scope="module")
def tracks():
    """Both hands holding the laptop over 70 frames; the left hand lost for frames 20-29 and the object for
    45-49, so the frames a hand is labelled on are not one run."""
    _, truth = simulate_interaction(procedural_objects()["laptop"], 70, 30.0, np.random.default_rng(3))
    hands, parts = truth_tracks(truth)
    lv = hands["left"].valid.copy()
    lv[20:30] = False
    hands["left"] = dataclasses.replace(hands["left"], valid=lv)
    for p, tr in parts.items():
        v = tr.valid.copy()
        v[45:50] = False
        parts[p] = dataclasses.replace(tr, valid=v)
    return hands, parts


@pytest.mark.parametrize("threads", [2, 3])
def test_labels_and_fields_are_the_same_on_any_number_of_threads(tracks, threads):
    hands, parts = tracks
    one = {**contact_sequence(hands, parts, threads=1), **interaction_fields(hands, parts, threads=1)}
    many = {**contact_sequence(hands, parts, threads=threads), **interaction_fields(hands, parts, threads=threads)}
    assert one.keys() == many.keys()
    for k in one:
        assert np.array_equal(one[k], many[k], equal_nan=True), k
    assert (one["left_part"] > 0).sum() > 100 and (one["base_hand"] > 0).any()   # the hands do touch it
    assert np.isnan(one["left_distance"][20:30]).all() and np.isnan(one["base_distance"][45:50]).all()
    assert np.isfinite(one["left_distance"][:20]).all() and np.isfinite(one["right_distance"][20:30]).all()


def test_progress_counts_every_labelled_hand_frame_once(tracks):
    hands, parts = tracks
    seen = []
    contact_sequence(hands, parts, threads=2, progress=seen.append)
    obj = parts["base"].valid & parts["moving"].valid
    assert sum(seen) == int((hands["left"].valid & obj).sum() + (hands["right"].valid & obj).sum())
    assert len(seen) > 1   # one update a piece, not one at the end


@pytest.mark.parametrize("n, threads, most", [(0, 2, 256), (1, 1, 256), (70, 1, 256), (70, 2, 256), (600, 1, 256),
                                              (600, 3, 256), (1000, 8, 64), (17, 4, 256)])
def test_pieces_cover_every_frame_once_in_order(n, threads, most):
    ps = pieces(n, threads, most)
    assert np.array_equal(np.concatenate([np.arange(n)[p] for p in ps] or [np.zeros(0, int)]), np.arange(n))
    assert all(0 < p.stop - p.start <= most for p in ps)
    if threads == 1:
        assert len(ps) == -(-n // most)   # one thread: as few calls as the memory bound allows
    elif n >= 4 * threads * MIN_PIECE:
        assert len(ps) >= 4 * threads   # several a thread, so the last one does not leave the others idle


def test_the_first_error_of_a_piece_is_raised_and_later_pieces_are_dropped():
    ran = []

    def work(p):
        ran.append(p.start)
        if p.start == 0:
            raise ValueError("piece 0 failed")
        time.sleep(0.001)   # the rest would take 0.1 s on two threads

    with pytest.raises(ValueError, match="piece 0 failed"):
        run_pieces(work, 4000, 2, 16)
    assert len(ran) < len(pieces(4000, 2, 16))


def test_thread_count_from_the_argument_the_environment_or_the_cores(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    assert thread_count() >= 1 and thread_count(3) == 3
    monkeypatch.setenv(ENV, "2")
    assert thread_count() == 2 and thread_count(1) == 1
    monkeypatch.setenv(ENV, "two")
    with pytest.raises(ArticapError, match=f"{ENV} must be a whole number"):
        thread_count()
    monkeypatch.setenv(ENV, "0")
    with pytest.raises(ArticapError, match="--threads must be >= 1, got 0"):
        thread_count()
    with pytest.raises(ArticapError, match="--threads must be >= 1, got -1"):
        thread_count(-1)


def test_a_batch_worker_takes_its_share_of_the_cores_unless_the_environment_says(monkeypatch, tmp_path):
    from articap.pipelines.runner.batch import _one

    monkeypatch.delenv(ENV, raising=False)
    with pytest.raises(ArticapError):
        _one(str(tmp_path / "no dataset"), "s01/x", {}, (), 3)
    assert thread_count() == 3
    monkeypatch.setenv(ENV, "1")
    with pytest.raises(ArticapError):
        _one(str(tmp_path / "no dataset"), "s01/x", {}, (), 3)
    assert thread_count() == 1
