"""articap.capture.clean: gap-fill accuracy, spike detection rates and speed, on simulated 120 Hz captures.

Baselines, run in the same process:
  * fill: scipy CubicSpline through 4 seen frames each side (interpolating the neighbours exactly);
    prints rms / max error of both against the noise-free truth and the ratio.
  * speed: the same jump scores with numpy's np.nanmedian instead of the sort-based median.
  * swaps: 50 seeded single swaps in simulated hand-held object captures (articap.sim.captures, procedural
    objects, 5% gaps, 0.3 mm noise), found with the right pair and frames within +-1, against the
    shorter-side rule for unpaired events (`_unpaired_run` switched off), and false swaps on 50
    swap-free captures of the same kind.
Exits 1 if the least-squares fill is not better on noisy data, a spike of >= 8 mm is missed, clean
noisy data raises a false spike, swap or jump, swap recall is below 90%, or a swap-free capture raises
a swap.
"""
import importlib
import sys
import time

import numpy as np

C = importlib.import_module("articap.capture.clean")  # the module: the name `articap.capture.clean` is the function
from articap.capture.stream import MarkerStream

RATE, NOISE = 120.0, 3e-4


def motion(rng, T, M):
    t = np.arange(T)[:, None] / RATE
    pos = np.empty((T, M, 3))
    for m in range(M):
        for k in range(3):
            f, a, ph = rng.uniform(0.3, 1.5, 3), rng.uniform(0.02, 0.07, 3), rng.uniform(0, 2 * np.pi, 3)
            pos[:, m, k] = (a * np.sin(2 * np.pi * f * t + ph)).sum(axis=1) + rng.uniform(-0.3, 0.3)
    return pos


def stream(pos):
    return MarkerStream(pos, labels=[f"m{i}" for i in range(pos.shape[1])], rate=RATE)


def fill_accuracy(rng, failures):
    from scipy.interpolate import CubicSpline

    truth = motion(rng, 3000, 12)
    noisy = truth + rng.normal(scale=NOISE, size=truth.shape)
    print("gap fill vs truth (mm), 12 markers x 28 gaps each; baseline CubicSpline through 4+4 frames")
    for n in (3, 6, 12):
        for name, data in (("noise-free", truth), ("0.3 mm noise", noisy)):
            pos = data.copy()
            starts = np.arange(100, 2900, 100)
            for m in range(12):
                for s in starts + m:
                    pos[s:s + n, m] = np.nan
            out, _ = C.clean(stream(pos), max_gap_frames=n, detect_spikes=False, detect_swaps=False)
            hole = ~np.isfinite(pos[..., 0])
            ours = np.linalg.norm(out.positions - truth, axis=2)[hole]
            base = []
            for m in range(12):
                for s in starts + m:
                    k = np.r_[s - 4:s, s + n:s + n + 4]
                    base.append(np.linalg.norm(CubicSpline(k, data[k, m])(np.arange(s, s + n)) - truth[s:s + n, m],
                                               axis=1))
            base = np.concatenate(base)
            rms_o, rms_b = np.sqrt(np.mean(ours ** 2)), np.sqrt(np.mean(base ** 2))
            print(f"  {n:2d} frames, {name:12s}: lsq spline rms {rms_o * 1e3:.3f} max {ours.max() * 1e3:.3f} | "
                  f"CubicSpline rms {rms_b * 1e3:.3f} max {base.max() * 1e3:.3f} | error ratio {rms_o / rms_b:.2f}")
            if name != "noise-free" and rms_o >= rms_b:
                failures.append(f"lsq fill not better than interpolation on noisy {n}-frame gaps")


def spike_rates(rng, failures):
    truth = motion(rng, 2400, 20)
    noisy = truth + rng.normal(scale=NOISE, size=truth.shape)
    _, rep = C.clean(stream(noisy))
    print(f"clean noisy data (2400 x 20): spikes {len(rep.spikes)}, swaps {len(rep.swaps)}, jumps {len(rep.jumps)}")
    if rep.spikes or rep.swaps or rep.jumps:
        failures.append("false detections on clean noisy data")
    print("spike recall / false positives by size (200 single-frame spikes per size)")
    for size in (0.003, 0.004, 0.005, 0.006, 0.008, 0.012, 0.02):
        pos = noisy.copy()
        truth_set = set()
        for m in range(20):
            for f in np.arange(20, 2380, 240) + rng.integers(0, 100):
                d = rng.normal(size=3)
                pos[f, m] += d / np.linalg.norm(d) * size
                truth_set.add((f"m{m}", int(f)))
        _, rep = C.clean(stream(pos))
        found = {(s.label, s.frame) for s in rep.spikes}
        recall = len(found & truth_set) / len(truth_set)
        print(f"  {size * 1e3:4.0f} mm: recall {recall:.3f}, false positives {len(found - truth_set)}")
        if size >= 0.008 and (recall < 1 or found - truth_set):
            failures.append(f"spikes of {size * 1e3:.0f} mm: recall {recall:.3f}, {len(found - truth_set)} false")


def swap_rates(failures, n=50, T=1200):
    from articap.sim import captures as synth
    from articap.sim.objects import procedural_objects

    sims = procedural_objects()
    names = sorted(sims)
    cases = []
    for seed in range(n):
        sim = sims[names[seed % len(names)]]
        s, truth = synth.simulate_sequence(sim, T, RATE, np.random.default_rng([11, seed]), noise=NOISE,
                                           gap_fraction=0.05, swaps=1)
        free, _ = synth.simulate_sequence(sim, T, RATE, np.random.default_rng([12, seed]), noise=NOISE,
                                          gap_fraction=0.05, swaps=0)
        cases.append((s, truth["swaps"][0], free))

    def score():
        hit = wrong = false_free = 0
        for s, (a, b, s0, s1), free in cases:
            _, rep = C.clean(s)
            ok = [w for w in rep.swaps if {w.label_a, w.label_b} == {a, b} and abs(w.start - s0) <= 1
                  and abs(w.stop - s1) <= 1]
            hit += bool(ok)
            wrong += len(rep.swaps) - len(ok)
            false_free += len(C.clean(free)[1].swaps)
        return hit, wrong, false_free

    t = time.perf_counter()
    ours = score()
    t_ours = time.perf_counter() - t
    orig = C._unpaired_run
    C._unpaired_run = lambda *a, **k: None  # the shorter-side rule alone
    try:
        base = score()
    finally:
        C._unpaired_run = orig
    print(f"swaps: {n} seeded single swaps ({T} frames, 5% gaps, 0.3 mm noise, procedural objects), "
          f"right pair and frames +-1; false swaps on {n} swap-free captures")
    for name, (hit, wrong, free) in (("shorter-side rule", base), ("return across gaps", ours)):
        print(f"  {name:18s}: recall {hit}/{n} = {hit / n:.2f}, wrong detections {wrong}, false on swap-free {free}")
    print(f"  recall ratio {ours[0] / max(base[0], 1):.2f}, {2 * n} cleans in {t_ours:.1f} s")
    if ours[0] < 0.9 * n or ours[2]:
        failures.append(f"swaps: recall {ours[0]}/{n}, {ours[2]} false on swap-free captures")


def speed(rng):
    T, M = 12000, 40  # 100 s at 120 Hz
    pos = motion(rng, T, M) + rng.normal(scale=NOISE, size=(T, M, 3))
    pos[rng.random((T, M)) < 0.01] = np.nan
    s = stream(pos)
    C.clean(stream(pos[:200]))  # warm imports
    t = time.perf_counter()
    _, rep = C.clean(s)
    t_clean = time.perf_counter() - t
    t = time.perf_counter()
    C._jump_scores(s.positions)
    t_ours = time.perf_counter() - t
    orig = C._nanmedian
    C._nanmedian = lambda a, min_count: _np_nanmedian(a, min_count)
    try:
        t = time.perf_counter()
        C._jump_scores(s.positions)
        t_np = time.perf_counter() - t
    finally:
        C._nanmedian = orig
    print(f"speed, {T} frames x {M} markers, 1% gaps ({rep.counts()['gaps']} gaps filled or reported):")
    print(f"  clean() {t_clean:.3f} s ({T * M / t_clean / 1e6:.2f} M samples/s)")
    print(f"  jump scores: sort-based median {t_ours:.3f} s vs np.nanmedian {t_np:.3f} s: {t_np / t_ours:.1f}x faster")


def _np_nanmedian(a, min_count):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(a, axis=-1)
    med[np.sum(~np.isnan(a), axis=-1) < min_count] = np.nan
    return med


def main():
    rng = np.random.default_rng(7)
    failures = []
    fill_accuracy(rng, failures)
    spike_rates(rng, failures)
    swap_rates(failures)
    speed(rng)
    for f in failures:
        print("FAIL:", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
