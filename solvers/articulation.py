"""Articulation angle of a one-axis object from its moving-part markers, by projection.

The moving markers are brought into the canonical frame by the base pose, projected on the plane
normal to the axis (point p, unit direction d), and each gives a signed angle (right-handed about d)
against its rest position; the frame's angle is the median over visible markers, then the sequence
is unwrapped over time, never folded into (-pi, pi]: real sequences open past pi.
"""
from __future__ import annotations

import numpy as np

from articap.geometry.kabsch import to_canonical

#: markers closer than this to the axis (metres) carry no angle information and are ignored
MIN_RADIUS = 0.005


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not (np.isfinite(n) and n > 0):
        raise ValueError(f"axis direction must be a finite non-zero vector, got {v.tolist()}")
    return v / n


def marker_angles(canonical, rest, axis_point, axis_direction, *, min_radius: float = MIN_RADIUS):
    """Signed angle of each marker about the axis, from its rest position.

    canonical : (T, K, 3) float, moving markers in the canonical frame, metres, NaN where unseen
    rest : (K, 3) float, rest (articulation 0) positions, metres
    Returns (T, K) float radians in (-pi, pi], NaN where unseen or where the marker is within
    `min_radius` of the axis (at rest or in the frame).
    """
    p = np.asarray(axis_point, dtype=np.float64)
    d = _unit(axis_direction)
    u = np.asarray(rest, dtype=np.float64) - p
    u = u - (u @ d)[:, None] * d                     # (K, 3) in the plane normal to d
    du = np.cross(d, u)
    v = np.asarray(canonical, dtype=np.float64) - p  # (T, K, 3); its axial part drops out of both products:
    sin = (v * du).sum(axis=-1)                      # d.(u x v) = v.(d x u)
    cos = (v * u).sum(axis=-1)                       # u is normal to d
    ang = np.arctan2(sin, cos)
    r_v2 = (v * v).sum(axis=-1) - (v @ d) ** 2       # squared distance to the axis
    far = ((u * u).sum(axis=-1) >= min_radius**2) & (r_v2 >= min_radius**2)
    return np.where(far & np.isfinite(ang), ang, np.nan)


def masked_median(x, axis=-1):
    """Median along `axis` ignoring NaN, batched without a per-row loop; NaN where a row is empty.

    Faster than np.nanmedian for many short rows (sort once, pick by count).
    """
    x = np.moveaxis(np.asarray(x, dtype=np.float64), axis, -1)
    s = np.sort(x, axis=-1)                          # NaN sort to the end
    n = np.isfinite(x).sum(axis=-1)
    lo = np.clip((n - 1) // 2, 0, None)[..., None]
    hi = np.clip(n // 2, 0, x.shape[-1] - 1)[..., None]
    med = 0.5 * (np.take_along_axis(s, lo, -1) + np.take_along_axis(s, hi, -1))[..., 0]
    return np.where(n > 0, med, np.nan)


def combine_angles(angles):
    """(T, K) per-marker angles (NaN where unseen) -> (T,) median angle in (-pi, pi], NaN if none.

    Angles are first taken on the branch around their circular mean so a frame near +-pi is not
    split between the two ends of the interval.
    """
    a = np.asarray(angles, dtype=np.float64)
    ok = np.isfinite(a)
    ref = np.arctan2(np.where(ok, np.sin(a), 0.0).sum(-1), np.where(ok, np.cos(a), 0.0).sum(-1))
    rel = np.angle(np.exp(1j * (a - ref[:, None])))  # in (-pi, pi] around the mean
    med = masked_median(rel) + ref
    return np.angle(np.exp(1j * med))


def unwrap_valid(angle, valid=None, *, window_low: float = -0.5 * np.pi):
    """Unwrap (T,) angles over the frames where they are valid (gaps bridged), NaN elsewhere.

    The whole sequence is then shifted by a multiple of 2 pi so that its median lies in
    [window_low, window_low + 2 pi): opening is positive and ARCTIC's angles (mostly in [0, pi],
    some past pi) stay on their own branch even when the sequence starts open.
    """
    angle = np.asarray(angle, dtype=np.float64)
    valid = np.isfinite(angle) if valid is None else (np.asarray(valid, bool) & np.isfinite(angle))
    out = np.full(angle.shape, np.nan)
    if not valid.any():
        return out
    u = np.unwrap(angle[valid])
    med = np.median(u)
    u -= 2 * np.pi * np.floor((med - window_low) / (2 * np.pi))
    out[valid] = u
    return out


def solve_articulation(positions, visible, R, t, rest, axis_point, axis_direction, *,
                       min_radius: float = MIN_RADIUS):
    """Articulation per frame from the moving markers.

    positions : (T, K, 3) float, moving markers in the world, metres, NaN where unseen
    visible : (T, K) bool or None
    R, t : (T, 3, 3), (T, 3) base pose (canonical -> world), NaN in invalid frames
    rest : (K, 3) float, rest positions in the canonical frame, metres
    Returns arti (T,) float radians, unwrapped, NaN where invalid; valid (T,) bool (a finite base
    pose and at least one usable moving marker); per_marker (T, K) float radians (NaN where unused).
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"Expected moving `positions` of shape (T, K, 3), got {positions.shape}")
    T, K, _ = positions.shape
    rest = np.asarray(rest, dtype=np.float64)
    if rest.shape != (K, 3):
        raise ValueError(f"Expected `rest` of shape ({K}, 3), got {rest.shape}")
    if visible is not None:
        positions = np.where(np.asarray(visible, bool)[..., None], positions, np.nan)
    canon = to_canonical(R, t, positions)
    per = marker_angles(canon, rest, axis_point, axis_direction, min_radius=min_radius)
    raw = combine_angles(per)
    valid = np.isfinite(raw)
    arti = unwrap_valid(raw, valid)
    # per-marker angles on the branch of the frame's angle, for residual reports
    per = arti[:, None] + np.angle(np.exp(1j * (per - raw[:, None])))
    return arti, valid, per
