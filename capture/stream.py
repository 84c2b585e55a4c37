"""MarkerStream: labelled 3D marker trajectories, frames first, metres, NaN where unseen."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from articap.errors import MarkerDataError

DUPLICATE_MARK = "~"  # a file's second RANK is read as RANK~2


def unique_labels(labels: Iterable[str]) -> tuple[list[str], dict[str, str]]:
    """A file's labels made unique, stable for the file: the first of equal labels keeps its name, the
    later ones become X~2, X~3, ... (skipping names the file already uses). -> (labels, {new name: original})."""
    labels = list(labels)
    taken = set(labels)
    count: dict[str, int] = {}
    out, renamed = [], {}
    for lab in labels:
        k = count.get(lab, 0) + 1
        name = lab
        if k > 1:
            while f"{lab}{DUPLICATE_MARK}{k}" in taken:
                k += 1
            name = f"{lab}{DUPLICATE_MARK}{k}"
            taken.add(name)
            renamed[name] = lab
        count[lab] = k
        out.append(name)
    return out, renamed


def label_twins(column: int, labels) -> list[int]:
    """Columns of `labels` that carry the same file label as `column` (X and the X~2, X~3.. of
    `unique_labels`), `column` included."""
    base = labels[column]
    mark = base + DUPLICATE_MARK
    return [j for j, s in enumerate(labels)
            if j == column or (s.startswith(mark) and s[len(mark):].isdigit())]


@dataclass(frozen=True, eq=False)
class MarkerStream:
    """Marker positions over time.

    positions : (T, M, 3) float64, metres, NaN where neither seen nor filled
    visible   : (T, M) bool, True where the capture holds the marker (measured, or interpolated by the
                file's writer: see filled)
    labels    : (M,) unique non-empty str (a file's repeated label X is read as X, X~2, ...: `unique_labels`)
    rate      : float, Hz
    first_frame : int, frame number of row 0 in the source file; 1 (C3D's and Vicon's first frame) for a
                stream that does not come from a file, so the files written from it number from 1
    residual  : (T, M) float64 metres or None; NaN where not visible
    filled    : (T, M) bool, True where the position was interpolated, not measured: a gap filled by
                cleaning (visible False), or a sample the file's writer marked interpolated (C3D residual 0,
                visible True)
    meta      : dict, e.g. source file, writer, units found

    Arrays of the wrong shape, or visible samples without a finite position, are the caller's bug:
    ValueError. Label and rate values come from files and settings: MarkerDataError (a user error).
    Readers check their files first, so a corrupt file is a CaptureFormatError naming it.
    """

    positions: np.ndarray
    visible: np.ndarray | None = None
    labels: tuple[str, ...] = ()
    rate: float = 120.0
    first_frame: int = 1
    residual: np.ndarray | None = None
    filled: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        where = self.meta.get("source", "marker stream")
        pos = np.asarray(self.positions, dtype=np.float64)
        if pos.ndim != 3 or pos.shape[2] != 3:
            raise ValueError(f"{where}: expected positions of shape (T, M, 3), got {pos.shape}")
        T, M, _ = pos.shape
        labels = tuple(str(s) for s in self.labels) if len(self.labels) else tuple(f"M{i:03d}" for i in range(M))
        if len(labels) != M:
            raise ValueError(f"{where}: {len(labels)} labels for {M} markers")
        for lab in labels:
            if not lab.strip():
                raise MarkerDataError(f"{where}: empty marker label")
        if len(set(labels)) != M:
            dup = sorted({s for s in labels if labels.count(s) > 1})
            raise MarkerDataError(f"{where}: duplicate marker labels {dup}")
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise MarkerDataError(f"{where}: frame rate must be > 0, got {self.rate}")
        fin = np.isfinite(pos)
        finite = fin[..., 0] & fin[..., 1] & fin[..., 2]  # 3x faster than .all(axis=2) on big captures
        vis = finite if self.visible is None else np.asarray(self.visible, dtype=bool)
        if vis.shape != (T, M):
            raise ValueError(f"{where}: expected visible of shape {(T, M)}, got {vis.shape}")
        filled = np.zeros((T, M), bool) if self.filled is None else np.asarray(self.filled, dtype=bool)
        if filled.shape != (T, M):
            raise ValueError(f"{where}: expected filled of shape {(T, M)}, got {filled.shape}")
        present = vis | filled
        if not np.array_equal(finite, present):  # readers give NaN exactly where absent: one pass decides
            bad = vis & ~finite
            if bad.any():
                t, m = np.argwhere(bad)[0]
                raise ValueError(f"{where}: marker {labels[m]} is visible at frame {t} but its position is not finite")
            stray = finite & ~present
            if stray.any():  # a position nobody vouches for is missing, never data
                pos = pos.copy()
                pos[stray] = np.nan
        res = self.residual
        if res is not None:
            res = np.asarray(res, dtype=np.float64)
            if res.shape != (T, M):
                raise ValueError(f"{where}: expected residual of shape {(T, M)}, got {res.shape}")
        set_ = object.__setattr__
        set_(self, "positions", pos)
        set_(self, "visible", vis)
        set_(self, "labels", labels)
        set_(self, "rate", float(self.rate))
        set_(self, "first_frame", int(self.first_frame))
        set_(self, "residual", res)
        set_(self, "filled", filled)
        set_(self, "meta", dict(self.meta))

    # -- shape -----------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def n_markers(self) -> int:
        return self.positions.shape[1]

    @property
    def times(self) -> np.ndarray:
        """(T,) float seconds from the first frame of the file (frame `first_frame` at first_frame/rate)."""
        return (self.first_frame + np.arange(self.n_frames)) / self.rate

    @property
    def present(self) -> np.ndarray:
        """(T, M) bool: seen or filled, i.e. where positions are finite."""
        return self.visible | self.filled

    # -- selection -------------------------------------------------------------
    def index(self, labels: Iterable[str]) -> np.ndarray:
        """Column indices of `labels`; a missing label is an error naming it."""
        labels = list(labels)
        where = {s: i for i, s in enumerate(self.labels)}
        missing = [s for s in labels if s not in where]
        if missing:
            raise MarkerDataError(f"{self.meta.get('source', 'marker stream')}: missing markers {missing}")
        return np.array([where[s] for s in labels], dtype=np.intp)

    def select(self, labels: Iterable[str]) -> "MarkerStream":
        """A new stream with only `labels`, in that order (views when the columns are contiguous)."""
        idx = self.index(labels)
        if len(idx) and np.all(np.diff(idx) == 1):
            cols = slice(int(idx[0]), int(idx[-1]) + 1)
        else:
            cols = idx
        return self.replace(
            positions=self.positions[:, cols],
            visible=self.visible[:, cols],
            labels=tuple(self.labels[i] for i in idx),
            residual=None if self.residual is None else self.residual[:, cols],
            filled=self.filled[:, cols],
        )

    def select_entity(self, layout, entity: str) -> "MarkerStream":
        """The markers of one layout entity (e.g. 'object:box', 'hand:right'), in layout order and named
        as in the layout; a missing marker is a LayoutError naming it (see articap.capture.layout.Layout.select)."""
        return layout.select(self, entity)

    def frames(self, start: int = 0, stop: int | None = None) -> "MarkerStream":
        """Rows start:stop (0-based row indices), first_frame moved accordingly."""
        sl = slice(start, stop)
        return self.replace(
            positions=self.positions[sl],
            visible=self.visible[sl],
            residual=None if self.residual is None else self.residual[sl],
            filled=self.filled[sl],
            first_frame=self.first_frame + (range(self.n_frames)[sl].start if self.n_frames else 0),
        )

    def replace(self, **changes) -> "MarkerStream":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def __repr__(self) -> str:
        return (f"MarkerStream({self.n_frames} frames x {self.n_markers} markers at {self.rate:g} Hz, "
                f"{self.visible.mean() if self.visible.size else 0:.1%} visible)")
