"""Cleaning a MarkerStream: gap report, short-gap filling, spike and label-swap detection.

`clean(stream)` is a pure function returning a new stream and a `CleanReport`:

1. Jumps.  Per marker, the frame-to-frame step v_t = x_t - x_{t-1} (metres per frame) is compared with
   a robust local step v^_t, the component-wise median of the pair means (v_{t-o} + v_{t+o}) / 2,
   o = 1..3 (see `_jump_scores`).  The norm |v_t - v^_t| is an acceleration outlier score in metres
   (divide by 1/rate^2 for m/s^2).  Unlike a second difference, v^ follows real acceleration exactly
   (a linear trend in v), so 14 m/s^2 of hand motion at 120 Hz does not read as 1 mm of "noise"; and a
   spike at t moves only v_t and v_{t+1}, which the median ignores, so the score rises at the spike
   and its return, not around them.  A jump is a score above max(spike_threshold * s_m, spike_floor),
   s_m the marker's robust score scale (median / 1.538, the median of a 3-dof chi), spike_floor in
   metres so that noise-free data never flags.  At 0.3 mm noise and 120 Hz the threshold is ~4.3 mm.
2. Swaps.  Two markers jumping at the same frame where each lands where the other was headed
   (x_i(t) ~ 2 x_j(t-1) - x_j(t-2) and vice versa; see `_swap_events`) have exchanged labels.  The
   swapped run lasts until the next swap of the same pair.  An unpaired swap usually has its other end
   where one of the two is unseen (one marker vanishes as the other reappears), so no double jump
   shows: rows on either side where neither marker steps smoothly are tried as that end, and the
   nearest one where exchanging the run joins both tracks up (one-step continuity, or over a gap
   unchanged distances to rigid partners; `_unpaired_run`) is taken.  Failing that, the event splits
   the span where both markers are seen without a break, and the shorter side is taken as swapped.  With
   ``swap_action="unseen"`` (default) both markers' samples in the run are marked
   unseen; with ``"repair"`` the two columns are exchanged back over the run and stay visible.
3. Spikes.  Jumps cut each marker's seen track into runs; a run of at most `max_spike` seconds with
   a jump on at least one side is a spike (a single-frame spike at t is the run [t, t] between the
   jumps at t and t+1), its samples marked unseen.  A run between two jumps must also stand off a
   spline bridging its neighbours, so two real steps in a row are not a spike.  A short run between a
   gap (or an end) and a jump goes on length alone, so a good sample between a gap and a spike is
   dropped with it.  Passes take the shortest runs first and rescore, so two spikes a few frames
   apart do not condemn the good run between them.  Jumps left after all that (a marker that really
   slipped, a reconstruction step, a label held by a ghost for a long run, three markers rotating
   labels) are listed as `jumps` and the data left alone.
4. Gaps.  Runs of unseen frames per marker.  Interior gaps of at most max_gap seconds are filled with
   a least-squares cubic spline through up to `context` seen frames on each side (see `_bridge`);
   leading and trailing gaps are never extrapolated.  Filled samples: finite position, visible False,
   filled True.  Filling uses measured samples only: earlier fills in the input are dropped and redone.

Measured (bench/bench_clean.py, 120 Hz, 0.3 mm noise, peak 14 m/s^2): single-frame spikes of 5 mm
are found 97.5% of the time, 6 mm and more 100%, no false spike, swap or jump on clean data; a
12-frame gap fills to 0.40 mm rms (0.08 mm on noise-free data).  Of 50 seeded swaps in simulated
hand-held object captures (5% gaps, 0.3 mm noise) 49 are found with the right pair and rows +-1 (37 with
the shorter-side rule alone), none on 50 swap-free captures.

All frame numbers in the report are 0-based rows of the stream; add `first_frame` for the file's.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .stream import MarkerStream

_CHI3_MEDIAN = 1.5381722  # median of the norm of a standard 3D normal vector
_WINDOW = 3               # frames each side in the robust step estimate
_PIECE = 1 << 16          # samples (frames x markers) per piece of the whole-capture passes: bounds their
                          # temporaries, so a long capture costs its arrays and no multiple of them


@dataclass(frozen=True)
class Gap:
    """A run of unseen frames of one marker: rows start .. start+length-1."""
    label: str
    start: int
    length: int
    filled: bool


@dataclass(frozen=True)
class Spike:
    """A sample marked unseen as a spike; size is the larger jump (m) bounding its run."""
    label: str
    frame: int
    size: float


@dataclass(frozen=True)
class Swap:
    """Markers label_a and label_b exchanged over rows start .. stop-1."""
    label_a: str
    label_b: str
    start: int
    stop: int
    repaired: bool


@dataclass(frozen=True)
class Jump:
    """A jump (m) at `frame` that bounds no spike or swap: reported, data left alone."""
    label: str
    frame: int
    size: float


@dataclass(frozen=True, eq=False)
class CleanReport:
    """What `clean` found and did.

    labels : tuple of str ; rate : Hz ; first_frame : int ; n_frames : int
    max_gap_frames : int, longest gap filled
    gaps : list of Gap, after spike/swap removal, by marker then start
    spikes, swaps, jumps : lists of Spike, Swap, Jump
    thresholds : dict label -> jump threshold used (m), NaN when the marker had too few samples
    """

    labels: tuple
    rate: float
    first_frame: int
    n_frames: int
    max_gap_frames: int
    gaps: list = field(default_factory=list)
    spikes: list = field(default_factory=list)
    swaps: list = field(default_factory=list)
    jumps: list = field(default_factory=list)
    thresholds: dict = field(default_factory=dict)

    @property
    def n_filled(self) -> int:
        """Samples filled."""
        return int(sum(g.length for g in self.gaps if g.filled))

    @property
    def n_missing(self) -> int:
        """Samples still missing after cleaning."""
        return int(sum(g.length for g in self.gaps if not g.filled))

    def gaps_of(self, label: str) -> list:
        return [g for g in self.gaps if g.label == label]

    def counts(self) -> dict:
        return {
            "gaps": len(self.gaps),
            "gaps_filled": sum(g.filled for g in self.gaps),
            "samples_filled": self.n_filled,
            "samples_missing": self.n_missing,
            "spikes": len(self.spikes),
            "swaps": len(self.swaps),
            "swapped_samples": int(sum(2 * (s.stop - s.start) for s in self.swaps)),
            "jumps": len(self.jumps),
        }

    def per_marker(self) -> dict:
        """label -> {gaps, gaps_filled, samples_filled, samples_missing, longest_missing (frames), spikes,
        jumps, swaps}: the per-marker gap report."""
        out = {lab: {"gaps": 0, "gaps_filled": 0, "samples_filled": 0, "samples_missing": 0,
                     "longest_missing": 0, "spikes": 0, "jumps": 0, "swaps": 0} for lab in self.labels}
        for g in self.gaps:
            d = out[g.label]
            d["gaps"] += 1
            if g.filled:
                d["gaps_filled"] += 1
                d["samples_filled"] += g.length
            else:
                d["samples_missing"] += g.length
                d["longest_missing"] = max(d["longest_missing"], g.length)
        for sp in self.spikes:
            out[sp.label]["spikes"] += 1
        for j in self.jumps:
            out[j.label]["jumps"] += 1
        for sw in self.swaps:
            out[sw.label_a]["swaps"] += 1
            out[sw.label_b]["swaps"] += 1
        return out

    def to_dict(self) -> dict:
        """JSON-ready dict (frames are 0-based rows; add first_frame for the file's frame numbers)."""
        return {
            "rate": self.rate,
            "first_frame": self.first_frame,
            "frames": self.n_frames,
            "labels": list(self.labels),
            "max_gap_frames": self.max_gap_frames,
            "counts": self.counts(),
            "markers": self.per_marker(),
            "gaps": [asdict(g) for g in self.gaps],
            "spikes": [asdict(s) for s in self.spikes],
            "swaps": [asdict(s) for s in self.swaps],
            "jumps": [asdict(j) for j in self.jumps],
            "thresholds": {k: (None if not np.isfinite(v) else float(v)) for k, v in self.thresholds.items()},
        }


# -- gap runs (shared with articap.capture.summary) ------------------------------------------
def find_gaps(missing: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of True per column.

    missing : (T, M) bool
    returns marker (G,) int, start (G,) int row, length (G,) int; ordered by marker then start.
    """
    missing = np.asarray(missing, dtype=bool)
    T, M = missing.shape
    padded = np.zeros((M, T + 2), dtype=np.int8)
    padded[:, 1:-1] = missing.T
    d = np.diff(padded, axis=1)
    m0, s = np.nonzero(d == 1)
    _, e = np.nonzero(d == -1)
    return m0.astype(np.intp), s.astype(np.intp), (e - s).astype(np.intp)


# -- the stage ----------------------------------------------------------------------
def clean(stream: MarkerStream, *, max_gap: float = 0.1, max_gap_frames: int | None = None,
          detect_spikes: bool = True, detect_swaps: bool = True, spike_threshold: float = 8.0,
          spike_floor: float = 0.004, max_spike: float = 0.05, swap_action: str = "unseen",
          context: int | None = None) -> tuple[MarkerStream, CleanReport]:
    """Detect swaps and spikes, mark them unseen (or repair swaps), then fill short interior gaps.

    stream          : MarkerStream, (T, M, 3) metres; not modified
    max_gap         : seconds, longest gap filled (default 0.1 s); `max_gap_frames` overrides it in frames
    spike_threshold : multiple of each marker's robust jump-score scale above which a step is a jump
    spike_floor     : metres, smallest jump ever flagged (keeps noise-free data from flagging)
    max_spike       : seconds, longest run of samples that counts as a spike (at least one frame)
    swap_action     : "unseen" (mark swapped runs unseen) or "repair" (exchange them back)
    context         : seen frames each side of a gap that the spline goes through
                      (default 0.1 s worth, at least 4)
    returns (cleaned MarkerStream, CleanReport)
    Settings out of range are the caller's bug (no command exposes them): ValueError.
    """
    if swap_action not in ("unseen", "repair"):
        raise ValueError(f"clean: swap_action must be 'unseen' or 'repair', got {swap_action!r}")
    if max_gap_frames is None:
        if not (np.isfinite(max_gap) and max_gap >= 0):
            raise ValueError(f"clean: max_gap must be >= 0 seconds, got {max_gap}")
        max_gap_frames = int(np.floor(max_gap * stream.rate + 1e-9))
    elif int(max_gap_frames) < 0:
        raise ValueError(f"clean: max_gap_frames must be >= 0, got {max_gap_frames}")
    max_gap_frames = int(max_gap_frames)
    context = max(4, int(round(0.1 * stream.rate))) if context is None else int(context)
    if not (spike_threshold > 0 and spike_floor >= 0 and max_spike >= 0 and context >= 1):
        raise ValueError("clean: spike_threshold must be > 0, spike_floor and max_spike >= 0, context >= 1")
    max_spike_frames = max(1, int(round(max_spike * stream.rate)))

    labels = stream.labels
    T, M = stream.n_frames, stream.n_markers
    vis = stream.visible.copy()
    pos = np.where(vis[..., None], stream.positions, np.nan)  # measured samples only
    res = None if stream.residual is None else stream.residual.copy()
    swaps, spikes, jumps = [], [], []
    thresholds = {lab: float("nan") for lab in labels}

    if T >= 3:  # jumps are always reported; spikes and swaps only acted on when asked
        score = _jump_scores(pos)
        thr = _thresholds(score, spike_threshold, spike_floor)
        thresholds = {lab: float(t) for lab, t in zip(labels, thr)}
        if detect_swaps:
            events = _swap_events(pos, score, thr)
            for i, j, start, stop in _swap_runs(events, vis, pos, score, thr):
                if swap_action == "repair":
                    for arr in (pos, vis) + ((res,) if res is not None else ()):
                        arr[start:stop, [i, j]] = arr[start:stop, [j, i]]
                else:
                    vis[start:stop, [i, j]] = False
                    pos[start:stop, [i, j]] = np.nan
                swaps.append(Swap(labels[i], labels[j], int(start), int(stop), swap_action == "repair"))
            if swaps:
                score = _jump_scores(pos)
        if detect_spikes:
            taken = []   # (marker, first row, rows, size m) of each spike run, in the order passes took them
            before = vis.copy()
            for _ in range(2 * max_spike_frames + 2):  # each pass takes the shortest spikes, then rescores
                runs = _spike_segments(pos, vis, before, score, thr, max_spike_frames, context)
                if not runs:
                    break
                for m, t0, n, _sz in runs:
                    vis[t0:t0 + n, m] = False
                    pos[t0:t0 + n, m] = np.nan
                taken += runs
                cols = np.unique([m for m, *_ in runs])
                score[:, cols] = _jump_scores(pos, cols)
            rows = [(m, t, sz) for m, t0, n, sz in taken for t in range(t0, t0 + n)
                    if sz > 0 and not vis[t, m] and stream.visible[t, m]]
            spikes = [Spike(labels[m], t, float(sz)) for m, t, sz in sorted(rows)]
        t_idx, m_idx = _jump_rows(score, thr)
        order = np.lexsort((t_idx, m_idx))
        jumps = [Jump(labels[m], int(t), float(score[t, m])) for t, m in zip(t_idx[order], m_idx[order])]

    filled = np.zeros((T, M), bool)
    gm, gs, gl = find_gaps(~vis)
    interior = (gs > 0) & (gs + gl < T)
    fill = interior & (gl <= max_gap_frames)
    if fill.any():
        _fill_gaps(pos, vis, gm[fill], gs[fill], gl[fill], context)
        for m, s, n in zip(gm[fill], gs[fill], gl[fill]):
            filled[s:s + n, m] = True
    gaps = [Gap(labels[m], int(s), int(n), bool(f)) for m, s, n, f in zip(gm, gs, gl, fill)]
    if res is not None:
        res[~vis] = np.nan

    meta = dict(stream.meta)
    meta["clean"] = {"max_gap_frames": max_gap_frames, "spike_threshold": spike_threshold,
                     "spike_floor": spike_floor, "max_spike_frames": max_spike_frames,
                     "swap_action": swap_action, "context": context}
    out = stream.replace(positions=pos, visible=vis, filled=filled, residual=res, meta=meta)
    report = CleanReport(labels=labels, rate=stream.rate, first_frame=stream.first_frame, n_frames=T,
                         max_gap_frames=max_gap_frames, gaps=gaps, spikes=spikes, swaps=swaps, jumps=jumps,
                         thresholds=thresholds)
    return out, report


# -- detection helpers ------------------------------------------------------------------
def _jump_scores(pos: np.ndarray, cols=None) -> np.ndarray:
    """Robust step outliers.

    pos  : (T, M, 3) float, NaN where unseen
    cols : (C,) int, the markers to score (default all)
    returns score (T, C) metres |v_t - v^_t|, NaN where undefined, v_t = x_t - x_{t-1} the step and v^_t
    the robust step (`_robust_step`).  Worked out `_PIECE` samples of frames at a time (each piece with the
    _WINDOW + 1 rows around it that its steps need), so its temporaries do not grow with the capture.
    """
    T, M, _ = pos.shape
    cols = slice(None) if cols is None else np.asarray(cols, dtype=np.intp)
    C = M if isinstance(cols, slice) else len(cols)
    score = np.empty((T, C))
    rows = max(256, _PIECE // max(1, C))
    for a in range(0, T, rows):
        b = min(T, a + rows)
        lo, hi = max(0, a - _WINDOW - 1), min(T, b + _WINDOW)
        v = _steps(pos[lo:hi, cols])
        score[a:b] = np.linalg.norm(v[a - lo:b - lo] - _robust_step(v)[a - lo:b - lo], axis=2)
    return score


def _steps(p: np.ndarray) -> np.ndarray:
    """(n, C, 3) frame-to-frame steps x_t - x_{t-1} of rows p (n, C, 3); the first row NaN."""
    v = np.full_like(p, np.nan)
    v[1:] = p[1:] - p[:-1]
    return v


def _robust_step(v: np.ndarray) -> np.ndarray:
    """v^ (n, C, 3) of steps v (n, C, 3) (NaN where unseen), metres per frame: the component-wise median of the
    three symmetric pair means (v_{t-o} + v_{t+o}) / 2, o = 1, 2, 3: each is exact for a linear trend in v
    (constant acceleration), one outlying step spoils only one pair, and the two opposite steps of a spike
    fall on opposite sides of the median.  Where a gap (or the rows given) leaves fewer than three pairs, the
    median of the (at least three) single steps is used."""
    before = np.full(v.shape + (_WINDOW,), np.nan)
    after = np.full(v.shape + (_WINDOW,), np.nan)
    for k, o in enumerate(range(1, _WINDOW + 1)):
        before[o:, ..., k] = v[:-o]
        after[:-o, ..., k] = v[o:]
    est = _nanmedian(0.5 * (before + after), min_count=_WINDOW)
    short = np.isnan(est)   # few (next to gaps and the ends): the single steps' median only there
    if short.any():
        est[short] = _nanmedian(np.concatenate([before[short], after[short]], axis=-1), min_count=3)
    return est


def _robust_step_at(pos: np.ndarray, t: int, cols) -> np.ndarray:
    """(C, 3) v^ of markers cols at row t, from the rows around t alone (the same numbers as over all rows)."""
    lo, hi = max(0, t - _WINDOW - 1), min(len(pos), t + _WINDOW + 1)
    return _robust_step(_steps(pos[lo:hi][:, cols]))[t - lo]


def _jumps(score: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """(T, M) bool: score above the marker's threshold (NaN is not), `_PIECE` samples of markers at a time."""
    T, M = score.shape
    out = np.empty((T, M), bool)
    step = max(1, _PIECE // max(1, T))
    for c in range(0, M, step):
        out[:, c:c + step] = np.nan_to_num(score[:, c:c + step], nan=0.0) > thr[c:c + step]
    return out


def _jump_rows(score: np.ndarray, thr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, markers) of every jump (np.nonzero of `_jumps`)."""
    return np.nonzero(_jumps(score, thr))


def _nanmedian(a: np.ndarray, min_count: int) -> np.ndarray:
    """Median over the last axis ignoring NaN; NaN where fewer than min_count values (sort-based, fast)."""
    s = np.sort(a, axis=-1)  # NaN sort last
    n = np.sum(~np.isnan(a), axis=-1)
    lo = np.maximum((n - 1) // 2, 0)[..., None]
    hi = np.maximum(n // 2, 0)[..., None]
    med = 0.5 * (np.take_along_axis(s, lo, -1) + np.take_along_axis(s, hi, -1))[..., 0]
    med[n < min_count] = np.nan
    return med


def _thresholds(score: np.ndarray, k: float, floor: float) -> np.ndarray:
    """(M,) metres: max(k * robust scale, floor) per marker; floor where a marker has no scores."""
    T, M = score.shape
    scale = np.full(M, np.nan)
    step = max(1, _PIECE // max(1, T))
    for c in range(0, M, step):   # pieces of markers (the median of each is its own)
        sc = score[:, c:c + step]
        finite = np.isfinite(sc)
        has = finite.any(axis=0)
        if has.any():
            scale[c + np.flatnonzero(has)] = np.nanmedian(np.where(finite[:, has], sc[:, has], np.nan),
                                                          axis=0) / _CHI3_MEDIAN
    return np.fmax(k * scale, floor)


def _swap_events(pos, score, thr) -> list[tuple[int, int, int]]:
    """(frame, i, j), i < j, where markers i and j both jump and each lands where the other was headed.

    The prediction is one-sided, x(t-1) + (x(t-1) - x(t-2)) (v^ would mix the two markers' speeds
    across the swap); it is off by a*h^2 (1 mm at 14 m/s^2 and 120 Hz), so a landing counts when it is
    within the marker's threshold or a quarter of the jump, and the crossed errors must be less than half
    the direct ones.
    """
    jump = _jumps(score, thr)
    frames = np.flatnonzero(jump.sum(axis=1) >= 2)
    events = []
    for t in frames:  # few frames: only where two or more markers jump together
        if t < 1:
            continue
        c = np.flatnonzero(jump[t])
        step = pos[t - 1, c] - pos[t - 2, c] if t >= 2 else np.full((len(c), 3), np.nan)
        if np.isnan(step).any():
            step = np.where(np.isnan(step), _robust_step_at(pos, int(t), c), step)
        pred = pos[t - 1, c] + step                                   # (k, 3) where each was headed
        cross = np.linalg.norm(pos[t, c][:, None] - pred[None], axis=2)  # [a, b]: a landed where b was headed
        direct = np.diag(cross)
        tol = np.maximum(np.maximum(thr[c][:, None], thr[c][None]), 0.25 * np.minimum.outer(direct, direct))
        ok = (cross < tol) & (cross.T < tol) & (cross + cross.T < 0.5 * np.add.outer(direct, direct))
        np.fill_diagonal(ok, False)
        a, b = np.nonzero(np.triu(ok))
        used = set()
        for k in np.argsort(cross[a, b] + cross[b, a]):  # best pairs first, each marker once
            i, j = int(c[a[k]]), int(c[b[k]])
            if i not in used and j not in used:
                used.update((i, j))
                events.append((int(t), min(i, j), max(i, j)))
    return events


def _swap_runs(events, vis, pos=None, score=None, thr=None) -> list[tuple[int, int, int, int]]:
    """(i, j, start, stop) runs: each swap event pairs with the next one of the same markers.

    An event left unpaired usually has its other end where one of the two markers is unseen, so no
    double jump shows there.  With `pos`, `score` and `thr` given, each frame on either side where
    neither marker steps smoothly into the frame is tried as that other end (`_return_evidence`):
    the nearest one whose exchange joins both markers' tracks up and whose absence does not, is taken.
    Failing that, the event splits the span where both markers are seen without a break (a tracker
    re-identifies markers after an occlusion) into [a, s) and [s, b); the shorter side is taken as
    the swapped one (label errors are the exception), the part after s on a tie.
    """
    by_pair: dict = {}
    for t, i, j in events:
        by_pair.setdefault((i, j), []).append(t)
    runs = []
    for (i, j), ts in sorted(by_pair.items()):
        ts = sorted(ts)
        for k in range(0, len(ts), 2):
            start = ts[k]
            if k + 1 < len(ts):
                runs.append((i, j, start, ts[k + 1]))
                continue
            if pos is not None:
                lo = runs[-1][3] if runs and runs[-1][:2] == (i, j) else 0
                run = _unpaired_run(pos, vis, score, thr, i, j, start, lo)
                if run is not None:
                    runs.append((i, j) + run)
                    continue
            both = vis[:, i] & vis[:, j]
            before = np.flatnonzero(~both[:start])
            after = np.flatnonzero(~both[start:])
            a = int(before[-1]) + 1 if len(before) else 0
            b = start + int(after[0]) if len(after) else len(both)
            runs.append((i, j, a, start) if start - a < b - start else (i, j, start, b))
    return runs


def _unpaired_run(pos, vis, score, thr, i, j, s, lo) -> tuple[int, int] | None:
    """The run (start, stop) of an unpaired swap event at s, from a return found in or next to a gap.

    The other end of the run can only be a frame t where neither marker steps smoothly into t (a
    marker seen at t-1 and t without a jump keeps its identity, so the labels cannot change there);
    candidates are taken nearest first on each side (after s; before s, not before row lo), and one is
    accepted when `_return_evidence` says the exchange ending (or starting) there explains the data.
    When both sides have one, the stronger evidence wins.  None when no candidate is accepted.
    """
    T = vis.shape[0]
    smooth = np.zeros((T, 2), bool)  # column steps smoothly into row t
    cols = [i, j]
    smooth[1:] = vis[1:, cols] & vis[:-1, cols] & ~(np.nan_to_num(score[1:, cols], nan=np.inf) > thr[cols])
    cand = np.flatnonzero(~smooth.any(axis=1))
    cand = cand[cand > 0]
    best = None
    for side, ts in (("after", cand[cand > s]), ("before", cand[(cand < s) & (cand > lo)][::-1])):
        for t in ts[:_MAX_RETURN_TRIES]:
            a, b = (s, int(t)) if side == "after" else (int(t), s)
            ev = _return_evidence(pos, vis, thr, i, j, a, b, int(t), side)
            if ev is not None:
                if best is None or ev > best[0]:
                    best = (ev, (a, b))
                break
    return None if best is None else best[1]


_MAX_RETURN_TRIES = 12      # candidate frames tried on each side of an unpaired swap event


def _return_evidence(pos, vis, thr, i, j, a, b, t, side) -> float | None:
    """How much better markers i and j join up across row t when they are exchanged over [a, b) than
    when the exchange goes on past t (side "after") or back before t ("before").

    Each joint across t (a marker's last seen row before t to its first at or after t) costs
    `_link_cost`, in [0, 1].  Returns cost(going on) - cost(ending at t) when the ending costs at most
    0.5 per joint and the gain is at least 0.75, else None.
    """
    T = vis.shape[0]
    ours = (a, b)
    goes_on = (a, T) if side == "after" else (0, b)
    costs = []
    for lo, hi in (ours, goes_on):
        p = pos[:, [i, j]].copy()
        p[lo:hi] = p[lo:hi, ::-1]
        total, n = 0.0, 0
        for c in range(2):
            seen = np.isfinite(p[:, c, 0])
            e = np.flatnonzero(seen[:t])
            f = np.flatnonzero(seen[t:])
            if len(e) == 0 or len(f) == 0:
                continue
            total += _link_cost(pos, p[:, c], seen, int(e[-1]), t + int(f[0]), (i, j), min(thr[i], thr[j]))
            n += 1
        if n == 0:
            return None
        costs.append((total, n))
    gain = costs[1][0] - costs[0][0]
    return gain if costs[0][0] <= 0.5 * costs[0][1] and gain >= 0.75 else None


def _link_cost(pos, x, seen, e, f, pair, thr) -> float:
    """Cost in [0, 1] of one marker track x (T, 3) going from its sample at row e to its next at row f.

    n = f - e.  The better of two tests counts (the smaller ratio, squared and capped at 1):
    kinematic: |x_f - x_e - n (v_e + v_f) / 2| (v_e, v_f the mean steps over up to 3 seen steps next to
        e and f: exact for constant acceleration) against thr * max(1, n / 4) * max(1, n / 12), as noise
        and jerk grow with the gap (true links of 30 simulated hand-held object captures at 0.3 mm
        noise, n = 1..32: 99.9th percentile 0.47-0.72 of that, beyond it in under 0.1%);
    rigid, for n > 2: the other markers (not the pair) whose distance to x stays within thr / 4 (std)
        over up to `_RIGID_WINDOW` seen rows before e and after f are its rigid partners; the 3rd
        smallest change of mean distance from before to after, against thr / 3.  Markers on one rigid
        part keep their distances over any gap, where motion over 20 frames defeats the kinematic test.
    """
    n = f - e
    W = _RIGID_WINDOW
    lo = np.arange(e, max(-1, e - W), -1)
    lo = lo[np.cumprod(seen[lo]).astype(bool)]                     # seen rows e, e-1, ... without a break
    hi = np.arange(f, min(len(x), f + W))
    hi = hi[np.cumprod(seen[hi]).astype(bool)]
    ratio = np.inf
    if n > 2 and len(lo) >= 3 and len(hi) >= 3:
        keep = np.ones(pos.shape[1], bool)
        keep[list(pair)] = False
        d_lo = np.linalg.norm(pos[lo][:, keep] - x[lo, None], axis=2)  # (w, K), NaN where unseen
        d_hi = np.linalg.norm(pos[hi][:, keep] - x[hi, None], axis=2)
        ok = (np.isfinite(d_lo).sum(axis=0) >= 3) & (np.isfinite(d_hi).sum(axis=0) >= 3)
        if ok.sum() >= 3:
            d_lo, d_hi = d_lo[:, ok], d_hi[:, ok]
            rigid = (np.nanstd(d_lo, axis=0) < thr / 4) & (np.nanstd(d_hi, axis=0) < thr / 4)
            if rigid.sum() >= 3:
                change = np.abs(np.nanmean(d_hi[:, rigid], axis=0) - np.nanmean(d_lo[:, rigid], axis=0))
                ratio = np.sort(change)[2] / (thr / 3)
    ve = (x[lo[0]] - x[lo[min(3, len(lo) - 1)]]) / min(3, len(lo) - 1) if len(lo) >= 2 else None
    vf = (x[hi[min(3, len(hi) - 1)]] - x[hi[0]]) / min(3, len(hi) - 1) if len(hi) >= 2 else None
    if ve is None and vf is None:
        v = np.zeros(3)
    else:
        v = ve if vf is None else vf if ve is None else 0.5 * (ve + vf)
    kin = np.linalg.norm(x[f] - x[e] - n * v) / (thr * max(1.0, n / 4) * max(1.0, n / 12))
    return float(min(1.0, min(ratio, kin) ** 2))


_RIGID_WINDOW = 8           # rows each side of a gap over which rigid partners are found


def _spike_segments(pos, vis, before, score, thr, max_len, context) -> list[tuple[int, int, int, float]]:
    """Seen runs cut at jumps; the shortest ones bounded by a jump (both sides first) are spikes.

    A run with a jump on both sides must also stand off the bridge: a spline through the seen frames
    around it (as in gap filling) fits them within the marker's threshold while the run's median
    distance to it exceeds the threshold; two steps in a row (a marker moved and moved back elsewhere)
    are not a spike.  A run with a jump on one side and a gap or an end on the other cannot be bridged
    and goes on length alone, but only a gap of the input (`before`), not one left by an earlier
    spike pass, or a stretch of reconstruction steps would be eaten from the edge inwards.

    pos : (T, M, 3) metres, NaN where unseen ; vis, before : (T, M) bool ; score : (T, M) metres
    thr : (M,) metres ; max_len, context : frames
    returns the spikes of this pass, (marker, first row, rows, size) each, size in metres the larger jump
    bounding the run (for the report).  Runs are found `_PIECE` samples of markers at a time; the class
    taken (shortest, then bounded on both sides) is the smallest over all markers.
    """
    T, M = vis.shape
    found = []   # per piece: marker, first row, length, key, size of its spike candidates
    step = max(1, _PIECE // max(1, T))
    for c in range(0, M, step):
        v = vis[:, c:c + step]
        k = v.shape[1]
        prev = np.vstack([np.zeros((1, k), bool), v[:-1]])
        jump = (np.nan_to_num(score[:, c:c + step], nan=0.0) > thr[c:c + step]) & v & prev
        start = v & (~prev | jump)
        S = start.T.ravel()
        first = np.flatnonzero(S)
        if len(first) == 0:
            continue
        V = v.T.ravel()
        J = jump.T.ravel()
        seg = np.cumsum(S) - 1
        length = np.bincount(seg[V], minlength=len(first))
        last = first + length - 1
        left = J[first]
        nxt = np.minimum(last + 1, T * k - 1)
        right = ((last % T) < T - 1) & J[nxt]
        B = before[:, c:c + step].T.ravel()
        gap_left = ((first % T) == 0) | ~B[np.maximum(first - 1, 0)]
        gap_right = ((last % T) == T - 1) | ~B[nxt]
        spike = (length <= max_len) & ((left & right) | (left & gap_right) | (right & gap_left))
        for i in np.flatnonzero(spike & left & right):  # few: only short runs between two jumps
            m, t0, n = c + first[i] // T, first[i] % T, length[i]
            spike[i] = _stands_off(pos[:, m], vis[:, m], t0, n, thr[m], context)
        if not spike.any():
            continue
        sc = score[:, c:c + step].T.ravel()
        size = np.maximum(np.where(left, sc[first], 0.0), np.where(right, sc[nxt], 0.0))
        key = 2 * length + ~(left & right)
        found.append((c + first[spike] // T, first[spike] % T, length[spike], key[spike], size[spike]))
    if not found:
        return []
    m, t0, n, key, size = (np.concatenate(a) for a in zip(*found))
    take = key == key.min()   # only the most certain class this pass: shortest, then bounded on both sides
    return [(int(a), int(b), int(c), float(d)) for a, b, c, d in zip(m[take], t0[take], n[take], size[take])]


def _stands_off(p, seen, t0, n, thr, context) -> bool:
    """Whether rows t0..t0+n-1 of one marker p (T, 3) lie off a spline bridging the seen frames around them."""
    seen = seen.copy()
    seen[t0:t0 + n] = False
    idx = np.flatnonzero(seen)
    k = np.searchsorted(idx, t0)
    if k == 0 or k == len(idx):
        return True
    left, right = _context(idx, k, t0, n, context)
    knots = np.concatenate([left, right])
    pred, fit = _bridge(knots, p[knots], t0, n, len(left), len(right))
    if fit is None:
        return True
    off = np.median(np.linalg.norm(p[t0:t0 + n] - pred, axis=1))
    return bool(np.max(np.linalg.norm(fit - p[knots], axis=1)) < thr and off > thr)


def _context(idx, k, s, n, context):
    """Up to `context` seen rows each side of the gap s..s+n-1 (idx[k-1] < s <= idx[k]), kept within
    2 * context rows of it (at least the nearest one)."""
    left = idx[max(0, k - context):k]
    right = idx[k:k + context]
    near_l = left >= s - 2 * context
    near_r = right < s + n + 2 * context
    return (left[near_l] if near_l.any() else left[-1:]), (right[near_r] if near_r.any() else right[:1])


def _bridge(knots, y, s, n, n_left, n_right):
    """Spline through rows `knots` (values y (K, 3)) evaluated at s..s+n-1; also its values at the knots
    (None for the exact CubicSpline fallback).

    A least-squares cubic B-spline (scipy make_lsq_spline) with interior knots at the two edges of the
    gap: one cubic piece spans the gap, joined C2 to one piece on each side.  Interpolating the
    neighbours exactly (CubicSpline) carries their noise into the gap with steep slopes: on 0.3 mm
    noise at 120 Hz its error over a 12-frame gap is about 2 mm rms, the least-squares one's 0.4 mm,
    with the same 0.3 mm error on noise-free data at 14 m/s^2 (bench/bench_clean.py).  With fewer
    than 3 seen frames on a side, CubicSpline through those that exist is used.
    """
    from scipy.interpolate import CubicSpline, make_lsq_spline

    x = knots.astype(np.float64)
    t = np.arange(s, s + n)
    if n_left >= 3 and n_right >= 3:
        tk = np.r_[[x[0]] * 4, s - 0.5, s + n - 0.5, [x[-1]] * 4]
        spl = make_lsq_spline(x, y, tk, k=3, axis=0)
        return spl(t), spl(x)
    return CubicSpline(x, y, axis=0)(t), None


def _fill_gaps(pos, vis, gm, gs, gl, context) -> None:
    """Fill the given interior gaps in place with `_bridge` splines through nearby seen frames."""
    marker, idx = None, None
    for m, s, n in zip(gm, gs, gl):  # a loop over gaps (by marker), each a small spline
        if m != marker:              # one marker's seen rows at a time
            marker, idx = m, np.flatnonzero(vis[:, m])
        left, right = _context(idx, np.searchsorted(idx, s), s, n, context)  # interior: both sides exist
        knots = np.concatenate([left, right])
        pos[s:s + n, m] = _bridge(knots, pos[knots, m], s, n, len(left), len(right))[0]
