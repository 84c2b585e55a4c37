"""ARCTIC exports at another frame rate: object rows (T, 7) and mano dicts resampled, rotations by slerp.

Pure functions of arrays. Sample k of the output is at time k / new_rate from the capture's row 0 (rows
are 1 / rate apart), up to the last row; between rows i and i + 1, translations, articulation and
fitting errors are interpolated linearly and rotations (axis-angle, each joint apart) by slerp: the
rotation of constant angular velocity from one row to the next. A sample next to an invalid (NaN) row is
NaN: never a value invented across a gap. ARCTIC released its sequences at 30 Hz (`--rate 30`).
"""
from __future__ import annotations

import numpy as np

from articap.errors import ArticapError


def sample_rows(n_frames: int, rate: float, new_rate: float) -> np.ndarray:
    """(K,) float positions in rows (0 .. n_frames - 1) of the samples at new_rate."""
    if not (np.isfinite(rate) and rate > 0 and np.isfinite(new_rate) and new_rate > 0):
        raise ArticapError(f"frame rates must be > 0 Hz, got {rate:g} -> {new_rate:g}")
    if n_frames < 1:
        return np.zeros(0)
    k = int(np.floor((n_frames - 1) * new_rate / rate + 1e-9)) + 1   # + 1e-9: the last row is hit exactly
    return np.arange(k) * (rate / new_rate)


def _bracket(u: np.ndarray, n: int):
    i0 = np.minimum(np.floor(u + 1e-9).astype(np.intp), n - 1)
    a = np.clip(u - i0, 0.0, 1.0)
    a[a < 1e-9] = 0.0
    return i0, np.minimum(i0 + 1, n - 1), a


def _lerp(x: np.ndarray, i0, i1, a) -> np.ndarray:
    """x (T, ...) linearly at the samples; NaN beside a NaN row (0 * NaN is NaN: a gap stays a gap)."""
    w = a.reshape(-1, *([1] * (x.ndim - 1)))
    return np.where(w == 0, x[i0], (1 - w) * x[i0] + w * x[i1])   # on a row: that row, whatever its neighbour


def _slerp(rotvec: np.ndarray, i0, i1, a) -> np.ndarray:
    """rotvec (T, J, 3) axis-angle by slerp at the samples -> (K, J, 3); NaN where a bracketing row is NaN."""
    from scipy.spatial.transform import Rotation

    T, J, _ = rotvec.shape
    ok = np.isfinite(rotvec).all(axis=2)
    safe = np.where(ok[..., None], rotvec, 0.0)
    r0 = Rotation.from_rotvec(safe[i0].reshape(-1, 3))
    r1 = Rotation.from_rotvec(safe[i1].reshape(-1, 3))
    step = (r0.inv() * r1).as_rotvec()          # the shorter way from row i0 to row i1
    out = (r0 * Rotation.from_rotvec(np.repeat(a, J)[:, None] * step)).as_rotvec().reshape(len(a), J, 3)
    good = ok[i0] & (ok[i1] | (a == 0)[:, None])
    return np.where(good[..., None], out, np.nan)


def resample_object_rows(rows, rate: float, new_rate: float) -> np.ndarray:
    """ARCTIC object rows (T, 7) [articulation rad, axis-angle (3), translation (3) mm] at new_rate.

    rows : (T, 7) float, NaN rows for invalid frames -> (K, 7) of rows' dtype (float32 for ARCTIC's files).
    """
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.shape[1] != 7:
        raise ArticapError(f"expected ARCTIC object rows of shape (T, 7), got {rows.shape}")
    x = rows.astype(np.float64)
    i0, i1, a = _bracket(sample_rows(len(x), rate, new_rate), len(x))
    out = np.empty((len(a), 7))
    out[:, [0, 4, 5, 6]] = _lerp(x[:, [0, 4, 5, 6]], i0, i1, a)
    out[:, 1:4] = _slerp(x[:, None, 1:4], i0, i1, a)[:, 0]
    out[~np.isfinite(out).all(axis=1)] = np.nan   # one invalid part makes the row invalid
    return out.astype(rows.dtype)


def resample_mano(mano: dict, rate: float, new_rate: float) -> dict:
    """A .mano.npy dict {side: {"rot" (T, 3), "pose" (T, 45 or 48), "trans" (T, 3), "shape", "fitting_err" (T,)}}
    at new_rate: rot and each joint of pose by slerp, trans and fitting_err linearly, shape as it is;
    dtypes kept. Keys other than these are per-frame arrays interpolated linearly when their length is T,
    else kept."""
    return {side: _resample_hand(entry, rate, new_rate, side) for side, entry in mano.items()}


def _resample_hand(entry: dict, rate: float, new_rate: float, side: str) -> dict:
    T = len(np.asarray(entry["rot"]))
    i0, i1, a = _bracket(sample_rows(T, rate, new_rate), T)
    out = {}
    for key, value in entry.items():
        v = np.asarray(value)
        if key in ("rot", "pose"):
            if v.ndim != 2 or v.shape[1] % 3:
                raise ArticapError(f"mano {side} {key}: expected (T, 3k) axis-angle, got {v.shape}")
            r = _slerp(v.astype(np.float64).reshape(T, -1, 3), i0, i1, a)
            out[key] = r.reshape(len(a), -1).astype(v.dtype)
        elif key != "shape" and v.ndim >= 1 and len(v) == T:
            out[key] = _lerp(v.astype(np.float64), i0, i1, a).astype(v.dtype)
        else:
            out[key] = v
    return out
