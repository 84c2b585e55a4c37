import json

import numpy as np
import pytest

from articap.capture.clean import clean, find_gaps
from articap.capture.stream import MarkerStream

RATE = 120.0
NOISE = 3e-4  # metres: 0.3 mm per axis, a good Vicon day


def _motion(rng, T=1200, M=12, rate=RATE):
    """(T, M, 3) metres: smooth hand/object-like trajectories, mean speed ~0.5-0.7 m/s, peak ~14 m/s^2."""
    t = np.arange(T)[:, None] / rate
    pos = np.empty((T, M, 3))
    for m in range(M):
        for k in range(3):
            f, a, ph = rng.uniform(0.3, 1.5, 3), rng.uniform(0.02, 0.07, 3), rng.uniform(0, 2 * np.pi, 3)
            pos[:, m, k] = (a * np.sin(2 * np.pi * f * t + ph)).sum(axis=1) + rng.uniform(-0.3, 0.3)
    return pos


def _stream(pos, visible=None):
    return MarkerStream(pos, visible=visible, labels=[f"m{i}" for i in range(pos.shape[1])], rate=RATE)


def _with_gap(pos, m, start, length):
    pos = pos.copy()
    pos[start:start + length, m] = np.nan
    return pos


def test_motion_fixture_is_realistic(rng):
    truth = _motion(rng)
    speed = np.linalg.norm(np.diff(truth, axis=0), axis=2) * RATE
    acc = np.linalg.norm(np.diff(truth, 2, axis=0), axis=2) * RATE ** 2
    assert 0.4 < speed.mean() < 0.9 and speed.max() > 1.0 and 5 < acc.max() < 20


def test_gap_of_max_gap_is_filled_within_0p3mm_of_truth_and_flagged(rng):
    truth = _motion(rng)
    pos = truth.copy()
    for m in range(12):
        pos[500 + 20 * m:512 + 20 * m, m] = np.nan  # 12 frames = 0.1 s at 120 Hz, one gap per marker
    out, rep = clean(_stream(pos))
    err = np.linalg.norm(out.positions - truth, axis=2)[~np.isfinite(pos[..., 0])]
    assert err.max() < 3e-4  # 0.3 mm at the fixture's peak dynamics (cubic error grows as gap^4)
    assert out.filled.sum() == 144 and (out.filled == ~np.isfinite(pos[..., 0])).all()
    assert not (out.visible & out.filled).any()
    assert [(g.label, g.start, g.length, g.filled) for g in rep.gaps] == [
        (f"m{m}", 500 + 20 * m, 12, True) for m in range(12)]
    assert rep.n_filled == 144 and rep.n_missing == 0 and rep.max_gap_frames == 12


def test_short_gap_is_filled_within_0p05mm_of_truth(rng):
    truth = _motion(rng)
    out, _ = clean(_stream(_with_gap(truth, 3, 700, 6)))
    assert np.linalg.norm(out.positions[700:706, 3] - truth[700:706, 3], axis=1).max() < 5e-5  # 0.05 mm


def test_noisy_gap_fill_stays_within_noise_of_truth_and_beats_interpolation(rng):
    from scipy.interpolate import CubicSpline

    truth = _motion(rng)
    noisy = truth + rng.normal(scale=NOISE, size=truth.shape)
    pos = noisy.copy()
    starts = np.arange(60, 1100, 80)
    for m in range(12):
        for s in starts + 3 * m:
            pos[s:s + 10, m] = np.nan  # 13 gaps of 10 frames per marker
    out, rep = clean(_stream(pos))
    hole = ~np.isfinite(pos[..., 0])
    assert rep.n_filled == hole.sum() == 12 * 13 * 10
    err = np.linalg.norm(out.positions - truth, axis=2)[hole]
    assert np.sqrt(np.mean(err ** 2)) < 5e-4 and err.max() < 1.5e-3  # rms < 0.5 mm, max < 1.5 mm
    # the obvious alternative, CubicSpline through 4 seen frames each side, carries the noise in
    base = []
    for m in range(12):
        for s in starts + 3 * m:
            k = np.r_[s - 4:s, s + 10:s + 14]
            base.append(np.linalg.norm(CubicSpline(k, noisy[k, m])(np.arange(s, s + 10)) - truth[s:s + 10, m], axis=1))
    assert np.sqrt(np.mean(np.square(base))) > 2 * np.sqrt(np.mean(err ** 2))


def test_gap_longer_than_max_gap_stays_missing(rng):
    truth = _motion(rng)
    out, rep = clean(_stream(_with_gap(truth, 2, 300, 13)))
    assert np.isnan(out.positions[300:313, 2]).all() and not out.filled.any()
    assert [(g.start, g.length, g.filled) for g in rep.gaps] == [(300, 13, False)] and rep.n_missing == 13


def test_leading_and_trailing_gaps_are_never_extrapolated(rng):
    truth = _motion(rng, T=300)
    pos = truth.copy()
    pos[:3, 1] = np.nan
    pos[-2:, 5] = np.nan
    out, rep = clean(_stream(pos))
    assert np.isnan(out.positions[:3, 1]).all() and np.isnan(out.positions[-2:, 5]).all()
    assert not out.filled.any() and sorted((g.label, g.start, g.length) for g in rep.gaps) == [
        ("m1", 0, 3), ("m5", 298, 2)]


def test_max_gap_in_frames_or_seconds_and_zero_fills_nothing(rng):
    truth = _motion(rng, T=300)
    s = _stream(_with_gap(_with_gap(truth, 0, 100, 5), 1, 200, 8))
    out, _ = clean(s, max_gap_frames=5)
    assert out.filled[:, 0].sum() == 5 and out.filled[:, 1].sum() == 0
    out, _ = clean(s, max_gap=8 / RATE)
    assert out.filled.sum() == 13
    out, rep = clean(s, max_gap=0)
    assert out.filled.sum() == 0 and rep.n_missing == 13


def test_clean_is_pure(rng):
    pos = _with_gap(_motion(rng, T=300), 0, 100, 5)
    pos[150, 2] += 0.02
    s = _stream(pos)
    before = s.positions.copy(), s.visible.copy()
    out, _ = clean(s)
    np.testing.assert_array_equal(s.positions, before[0])
    np.testing.assert_array_equal(s.visible, before[1])
    assert not s.filled.any() and out is not s and not np.shares_memory(out.positions, s.positions)


def test_clean_noisy_data_flags_nothing(rng):
    truth = _motion(rng, T=1200, M=20)
    noisy = truth + rng.normal(scale=NOISE, size=truth.shape)
    vis = rng.random((1200, 20)) > 0.02  # scattered dropouts too, as real captures have
    _, rep = clean(_stream(np.where(vis[..., None], noisy, np.nan)))
    assert rep.spikes == [] and rep.swaps == [] and rep.jumps == []
    thr = np.array(list(rep.thresholds.values()))
    assert np.all((thr > 3e-3) & (thr < 6e-3))  # 8 x robust scale of 0.3 mm noise: 4-5 mm
    _, rep = clean(_stream(truth))  # noise-free: the absolute floor holds
    assert rep.spikes == [] and rep.jumps == [] and set(rep.thresholds.values()) == {0.004}


def test_injected_spikes_are_all_found_without_false_positives(rng):
    truth = _motion(rng, T=1200, M=12)
    noisy = truth + rng.normal(scale=NOISE, size=truth.shape)
    spiked = noisy.copy()
    injected = set()
    for m in range(12):
        frames = np.sort(rng.choice(np.arange(0, 1200, 10), 4, replace=False)) + rng.integers(0, 3)
        for f in frames:
            d = rng.normal(size=3)
            spiked[f, m] += d / np.linalg.norm(d) * rng.uniform(0.008, 0.04)  # 8 mm to 4 cm
            injected.add((f"m{m}", int(f)))
    out, rep = clean(_stream(spiked))
    found = {(s.label, s.frame) for s in rep.spikes}
    assert found == injected  # recall 1, no false positives
    assert rep.swaps == [] and rep.jumps == []
    t = np.array([f for _, f in injected])
    m = np.array([int(lab[1:]) for lab, _ in injected])
    interior = (t > 0) & (t < 1199)
    assert out.filled[t[interior], m[interior]].all()
    err = np.linalg.norm(out.positions[t[interior], m[interior]] - truth[t[interior], m[interior]], axis=1)
    assert err.max() < 2e-3  # refilled to within 2 mm of the truth (noise-limited)


def test_spike_bursts_at_ends_and_next_to_gaps_are_found(rng):
    truth = _motion(rng, T=400, M=4)
    pos = truth.copy()
    pos[0, 0] += [0.02, 0, 0]                  # first frame
    pos[399, 1] += [0, 0.02, 0]                # last frame
    pos[200:202, 2] += [0, 0, 0.03]            # a two-frame burst
    pos[100:105, 3] = np.nan
    pos[105, 3] += [0.015, 0.015, 0]           # first sample after a gap
    out, rep = clean(_stream(pos))
    assert {(s.label, s.frame) for s in rep.spikes} == {("m0", 0), ("m1", 399), ("m2", 200), ("m2", 201),
                                                         ("m3", 105)}
    assert np.abs(out.positions[200:202, 2] - truth[200:202, 2]).max() < 1e-4
    assert out.filled[100:106, 3].all() and np.abs(out.positions[100:106, 3] - truth[100:106, 3]).max() < 1e-4
    assert np.isnan(out.positions[0, 0]).all() and np.isnan(out.positions[399, 1]).all()  # not extrapolated


def test_injected_swap_is_found_with_labels_and_frames_and_marked_unseen(rng):
    truth = _motion(rng, T=1200, M=12)
    noisy = truth + rng.normal(scale=NOISE, size=truth.shape)
    swapped = noisy.copy()
    swapped[400:460, [3, 7]] = noisy[400:460, [7, 3]]
    out, rep = clean(_stream(swapped))
    assert [(s.label_a, s.label_b, s.start, s.stop, s.repaired) for s in rep.swaps] == [("m3", "m7", 400, 460, False)]
    assert rep.spikes == [] and rep.jumps == []
    assert not out.visible[400:460, [3, 7]].any() and np.isnan(out.positions[400:460, [3, 7]]).all()
    assert out.visible[:, [0, 1, 2, 4, 5, 6, 8, 9, 10, 11]].all() and out.visible[:400].all()
    assert rep.counts()["swapped_samples"] == 120


def test_swap_repair_puts_the_trajectories_back(rng):
    truth = _motion(rng, T=600, M=6)
    noisy = truth + rng.normal(scale=NOISE, size=truth.shape)
    swapped = noisy.copy()
    swapped[200:203, [1, 4]] = noisy[200:203, [4, 1]]  # a 3-frame swap: not mistaken for spikes
    out, rep = clean(_stream(swapped), swap_action="repair")
    assert [(s.label_a, s.label_b, s.start, s.stop, s.repaired) for s in rep.swaps] == [("m1", "m4", 200, 203, True)]
    np.testing.assert_array_equal(out.positions, noisy)
    assert out.visible.all() and rep.spikes == []


def test_unpaired_swap_lasts_until_either_marker_is_lost(rng):
    truth = _motion(rng, T=600, M=6)
    pos = truth.copy()
    pos[300:, [0, 2]] = truth[300:, [2, 0]]
    pos[450:470, 2] = np.nan
    out, rep = clean(_stream(pos))
    assert [(s.label_a, s.label_b, s.start, s.stop) for s in rep.swaps] == [("m0", "m2", 300, 450)]
    assert out.visible[470:, [0, 2]].all()


def test_unpaired_swap_near_the_start_takes_the_shorter_side(rng):
    truth = _motion(rng, T=600, M=6)
    pos = truth.copy()
    pos[:40, [1, 3]] = truth[:40, [3, 1]]  # labelled the wrong way round until frame 40
    out, rep = clean(_stream(pos), swap_action="repair")
    assert [(s.label_a, s.label_b, s.start, s.stop) for s in rep.swaps] == [("m1", "m3", 0, 40)]
    np.testing.assert_array_equal(out.positions, truth)


def test_a_lasting_step_is_reported_as_a_jump_and_left_alone(rng):
    truth = _motion(rng, T=600, M=4)
    pos = truth.copy()
    pos[350:, 1] += [0.02, 0.0, 0.0]  # the marker slipped 2 cm on the skin
    out, rep = clean(_stream(pos))
    assert [(j.label, j.frame) for j in rep.jumps] == [("m1", 350)]
    assert abs(rep.jumps[0].size - 0.02) < 1e-3 and rep.spikes == [] and rep.swaps == []
    assert out.visible.all()


def test_spike_and_swap_detection_can_be_switched_off(rng):
    pos = _motion(rng, T=300, M=4)
    pos[100, 0] += 0.02
    pos[150:, [1, 2]] = pos[150:, [2, 1]]
    out, rep = clean(_stream(pos), detect_spikes=False, detect_swaps=False)
    assert rep.spikes == [] and rep.swaps == [] and out.visible.all()
    assert {(j.label, j.frame) for j in rep.jumps} >= {("m0", 100), ("m0", 101), ("m1", 150), ("m2", 150)}


def test_refills_come_from_measured_samples_only(rng):
    truth = _motion(rng, T=300, M=3)
    s = _stream(_with_gap(truth, 0, 100, 6))
    once, _ = clean(s)
    twice, rep = clean(once)
    np.testing.assert_allclose(twice.positions, once.positions, atol=1e-12)
    np.testing.assert_array_equal(twice.filled, once.filled)
    assert [(g.start, g.length, g.filled) for g in rep.gaps] == [(100, 6, True)]


def test_report_to_dict_is_json_ready(rng):
    pos = _with_gap(_motion(rng, T=300, M=3), 0, 100, 20)
    pos[200, 1] += [0.03, 0, 0]
    _, rep = clean(_stream(pos))
    d = json.loads(json.dumps(rep.to_dict()))
    assert d["counts"]["spikes"] == 1 and d["counts"]["gaps"] == 2 and d["counts"]["samples_missing"] == 20
    assert d["spikes"] == [{"label": "m1", "frame": 200, "size": pytest.approx(0.03, abs=1e-3)}]
    assert d["gaps"][0] == {"label": "m0", "start": 100, "length": 20, "filled": False}
    assert d["markers"]["m0"] == {"gaps": 1, "gaps_filled": 0, "samples_filled": 0, "samples_missing": 20,
                                  "longest_missing": 20, "spikes": 0, "jumps": 0, "swaps": 0}
    assert d["markers"]["m1"]["spikes"] == 1 and d["markers"]["m1"]["samples_filled"] == 1


def _gaps_naive(missing):
    out = []
    for m in range(missing.shape[1]):
        t = 0
        while t < missing.shape[0]:
            if missing[t, m]:
                s = t
                while t < missing.shape[0] and missing[t, m]:
                    t += 1
                out.append((m, s, t - s))
            else:
                t += 1
    return out


def test_find_gaps_matches_the_naive_loop(rng):
    missing = rng.random((200, 7)) < 0.3
    missing[:, 3] = True
    missing[:, 4] = False
    gm, gs, gl = find_gaps(missing)
    assert list(zip(gm.tolist(), gs.tolist(), gl.tolist())) == _gaps_naive(missing)


@pytest.mark.parametrize("kw, msg", [({"max_gap": -1}, "max_gap"), ({"max_gap_frames": -2}, "max_gap_frames"),
                                     ({"swap_action": "delete"}, "swap_action"), ({"spike_threshold": 0}, "spike")])
def test_bad_settings_are_value_errors(rng, kw, msg):
    with pytest.raises(ValueError, match=msg):
        clean(_stream(_motion(rng, T=20, M=2)), **kw)


def test_tiny_streams_are_fine():
    out, rep = clean(MarkerStream(np.zeros((2, 1, 3)), labels=["a"]))
    assert out.visible.all() and rep.gaps == []
    out, rep = clean(MarkerStream(np.full((4, 1, 3), np.nan), labels=["a"]))
    assert [(g.start, g.length, g.filled) for g in rep.gaps] == [(0, 4, False)]


def test_real_vicon_capture_cleans_without_flags():
    import warnings

    from conftest import shared_data

    from articap.capture.formats import read_markers

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = read_markers(shared_data("c3d", "Vicon.c3d"))
    out, rep = clean(s)  # Nexus output: smooth, ~1% gaps
    assert rep.spikes == [] and rep.swaps == [] and rep.jumps == []
    short = [g for g in rep.gaps if 0 < g.start and g.start + g.length < s.n_frames and g.length <= 10]
    assert len(short) > 10                      # not vacuous: Nexus leaves short gaps
    assert all(g.filled for g in short) and rep.n_filled == sum(g.length for g in short) == out.filled.sum()


def test_real_qualisys_reconstruction_steps_are_not_eaten_whole():
    import warnings

    from conftest import shared_data

    from articap.capture.formats import read_markers

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = read_markers(shared_data("c3d", "Qualisys.c3d"))
    _, rep = clean(s)  # 200 Hz, real camera-set steps of 4-11 mm: reported as jumps, short runs removed
    bad = np.zeros(s.visible.shape, bool)
    for sp in rep.spikes:
        bad[sp.frame, s.labels.index(sp.label)] = True
    _, _, runs = find_gaps(bad)
    assert runs.max() <= 10 and bad.sum() < 0.01 * bad.size and len(rep.jumps) > 0


# -- swaps whose other end is hidden by a gap ---------------------------------------------------------
def _swap_with_hidden_end(rng, end):
    """m3 and m7 exchanged over rows 400:460 of a noisy 12-marker capture; at the `end` ("return" or
    "start") of the run one marker vanishes and the other reappears in the same row, so no double
    jump shows there."""
    truth = _motion(rng, T=1200, M=12)
    noisy = truth + rng.normal(scale=NOISE, size=truth.shape)
    swapped = noisy.copy()
    swapped[400:460, [3, 7]] = noisy[400:460, [7, 3]]
    if end == "return":
        swapped[440:460, 3] = np.nan   # m7's track, seen under label m3, ends 20 rows before the return
        swapped[460:475, 7] = np.nan   # and m3 is unseen for 15 rows after it
    else:
        swapped[385:400, 3] = np.nan
        swapped[400:412, 7] = np.nan
    return noisy, swapped


@pytest.mark.parametrize("end", ["return", "start"])
def test_swap_with_an_end_hidden_by_gaps_is_found_with_its_true_rows(rng, end):
    noisy, swapped = _swap_with_hidden_end(rng, end)
    out, rep = clean(_stream(swapped), swap_action="repair")
    assert [(s.label_a, s.label_b, s.start, s.stop) for s in rep.swaps] == [("m3", "m7", 400, 460)]
    np.testing.assert_array_equal(out.positions[400:460][out.visible[400:460]],
                                  noisy[400:460][out.visible[400:460]])  # put back, not guessed
    assert rep.spikes == [] and rep.jumps == []


def test_demo_box_use_swap_is_found_at_its_true_rows():
    from articap.sim import captures as synth

    cap = next(c for c in synth.simulate_dataset(seed=0, objects=["box"]) if c["name"] == "box_use")
    s, truth = cap["stream"], cap["truth"]
    assert truth["swaps"] == [("box_b1", "box_m1", 43, 92)]  # the demo's case: the return is at a gap
    out, rep = clean(s)
    assert [(w.label_a, w.label_b, w.start, w.stop) for w in rep.swaps] == [("box_b1", "box_m1", 43, 92)]
    i, j = s.labels.index("box_b1"), s.labels.index("box_m1")
    assert not out.visible[43:92, [i, j]].any()
    fixed, rep = clean(s, swap_action="repair")
    err = np.linalg.norm(fixed.positions - truth["markers"], axis=2)[fixed.visible]
    assert err.max() < 3e-3  # every sample left visible is the right marker (0.3 mm noise, 10 sigma)


def _object_captures(seed0, n, swaps, T=600):
    from articap.sim import captures as synth
    from articap.sim.objects import procedural_objects

    sims = procedural_objects()
    names = sorted(sims)
    for seed in range(n):
        yield synth.simulate_sequence(sims[names[seed % len(names)]], T, RATE,
                                      np.random.default_rng([seed0, seed]), noise=NOISE, gap_fraction=0.05,
                                      swaps=swaps)


def test_injected_swaps_in_object_captures_are_found_with_pair_and_frames():
    found = wrong = total = 0
    for s, truth in _object_captures(31, 40, swaps=1):
        _, rep = clean(s)
        (a, b, s0, s1), = truth["swaps"]
        hit = [w for w in rep.swaps if {w.label_a, w.label_b} == {a, b} and abs(w.start - s0) <= 1
               and abs(w.stop - s1) <= 1]
        found += bool(hit)
        wrong += len(rep.swaps) - len(hit)
        total += 1
    assert total == 40 and found >= 38 and wrong == 0, (found, wrong)
    # measured: 39/40, 0 wrong (the miss shows no jump at either end); the shorter-side rule alone for
    # unpaired events found 34/40 and put 5 swaps at the wrong rows


def test_swap_free_object_captures_raise_no_swap():
    n = 0
    for s, _ in _object_captures(32, 40, swaps=0):
        _, rep = clean(s)
        assert rep.swaps == []
        n += 1
    assert n == 40
