"""Batched weighted rigid fit (Kabsch / Horn): the one least-squares rotation and translation of articap.

Convention (named once, used everywhere): `fit_rigid(source, target)` returns R, t with
`target ≈ source @ R.T + t`, i.e. R maps the source (canonical) frame to the target (world) frame.
Batched over frames with numpy; no per-frame Python loop. Wrong shapes are bugs (ValueError).
"""
from __future__ import annotations

import numpy as np

from articap.geometry.checks import check_shape, checked

#: second principal spread (RMS, metres) below which a frame's markers count as collinear
MIN_SPREAD = 0.003


def finite3(x):
    """(..., 3) -> (...) bool, all three coordinates finite (faster than isfinite().all(-1))."""
    check_shape(np.shape(x), "x", ("...", 3))
    return np.isfinite(x[..., 0] + x[..., 1] + x[..., 2])


def norm3(v):
    """(..., 3) -> (...) Euclidean norm (faster than np.linalg.norm(axis=-1) on many short vectors)."""
    check_shape(np.shape(v), "v", ("...", 3))
    return np.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2 + v[..., 2] ** 2)


def as_frames(source, target, weights, *, broadcast=True):
    """Convert and shape-check; returns source ((M,3) kept when broadcast=False, else (T,M,3)),
    target (T,M,3), w (T,M) with 0 where unusable."""
    target = np.asarray(target, dtype=np.float64)
    if target.ndim != 3 or target.shape[2] != 3:
        raise ValueError(f"Expected `target` to have shape (T, M, 3), got {target.shape}")
    T, M, _ = target.shape
    source = np.asarray(source, dtype=np.float64)
    if source.shape == (M, 3):
        if broadcast:
            source = np.broadcast_to(source, (T, M, 3))
    elif source.shape != (T, M, 3):
        raise ValueError(f"Expected `source` to have shape ({M}, 3) or ({T}, {M}, 3), got {source.shape}")
    finite = finite3(target)
    if source.ndim == 3:
        finite &= finite3(source)
    elif not np.isfinite(source).all():
        raise ValueError("`source` positions must be finite")
    if weights is None:
        w = finite.astype(np.float64)
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (T, M):
            raise ValueError(f"Expected `weights` to have shape ({T}, {M}), got {w.shape}")
        if (w < 0).any() or not np.isfinite(w).all():
            raise ValueError("`weights` must be finite and >= 0")
        w = np.where(finite, w, 0.0)
    return source, target, w


def _moments(source, target, w):
    """Weighted centroids and cross-covariance without (T, M, 3) temporaries where possible.

    -> W (T,), sbar (T,3), qbar (T,3), H (T,3,3) = sum w (s - sbar)(q - qbar)^T, C (T,3,3) source scatter / W,
       Gq (T,) = sum w |q - qbar|^2
    """
    q = np.where(w[..., None] > 0, target, 0.0)
    W = w.sum(axis=1)
    Ws = np.where(W > 0, W, 1.0)
    qbar = np.matmul(w[:, None, :], q)[:, 0] / Ws[:, None]
    if source.ndim == 2:
        sbar = (w @ source) / Ws[:, None]
        Hraw = np.matmul(source.T[None] * w[:, None, :], q)                     # sum w s q^T
        Craw = (w @ (source[:, :, None] * source[:, None, :]).reshape(-1, 9)).reshape(-1, 3, 3)
    else:
        s = np.where(w[..., None] > 0, source, 0.0)
        sbar = np.matmul(w[:, None, :], s)[:, 0] / Ws[:, None]
        sw = (s * w[..., None]).transpose(0, 2, 1)
        Hraw = np.matmul(sw, q)
        Craw = np.matmul(sw, s)
    H = Hraw - W[:, None, None] * sbar[:, :, None] * qbar[:, None, :]
    C = Craw / Ws[:, None, None] - sbar[:, :, None] * sbar[:, None, :]
    Gq = np.einsum("tm,tmi,tmi->t", w, q, q) - W * (qbar**2).sum(axis=1)
    return W, sbar, qbar, H, C, Gq


def _sym3_second_eigenvalue(C):
    """Second largest eigenvalue of symmetric 3x3 matrices (T,3,3), closed form (trigonometric)."""
    a, b, c = C[:, 0, 0], C[:, 1, 1], C[:, 2, 2]
    d, e, f = C[:, 0, 1], C[:, 1, 2], C[:, 0, 2]
    m = (a + b + c) / 3
    p1 = d * d + e * e + f * f
    p2 = (a - m) ** 2 + (b - m) ** 2 + (c - m) ** 2 + 2 * p1
    p = np.sqrt(p2 / 6)
    ps = np.where(p > 0, p, 1.0)
    A, B, Cc = (a - m) / ps, (b - m) / ps, (c - m) / ps
    D, E, F = d / ps, e / ps, f / ps
    detB = A * (B * Cc - E * E) - D * (D * Cc - E * F) + F * (D * E - B * F)
    phi = np.arccos(np.clip(detB / 2, -1, 1)) / 3
    l1 = m + 2 * p * np.cos(phi)
    l3 = m + 2 * p * np.cos(phi + 2 * np.pi / 3)
    return np.where(p > 0, 3 * m - l1 - l3, m)


def _horn_rotation(H, upper):
    """Best proper rotation from the cross-covariance H (T,3,3) (target ≈ R source), Horn's quaternion
    method: the top eigenvalue of the 4x4 Horn matrix by Newton on its characteristic polynomial
    (started above the root, from `upper`, so it converges monotonically; Theobald's QCP), its
    eigenvector from the largest column of adj(N - lambda I). About 10x faster than batched SVD and a
    rotation by construction (no reflection case)."""
    Sxx, Sxy, Sxz = H[:, 0, 0], H[:, 0, 1], H[:, 0, 2]
    Syx, Syy, Syz = H[:, 1, 0], H[:, 1, 1], H[:, 1, 2]
    Szx, Szy, Szz = H[:, 2, 0], H[:, 2, 1], H[:, 2, 2]
    N = [[Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
         [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
         [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
         [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz]]
    c2 = -2.0 * (H * H).sum(axis=(1, 2))
    c1 = -8.0 * (Sxx * (Syy * Szz - Syz * Szy) - Sxy * (Syx * Szz - Syz * Szx) + Sxz * (Syx * Szy - Syy * Szx))
    c0 = _det4(N)
    lam = upper.copy()
    active = np.flatnonzero(upper > 0)
    for _ in range(30):                    # Newton on the frames still moving (double roots converge slowly)
        la = lam[active]
        a2, a1, a0 = c2[active], c1[active], c0[active]
        P = ((la * la + a2) * la + a1) * la + a0
        dP = (4 * la * la + 2 * a2) * la + a1
        step = np.where(dP != 0, P / np.where(dP != 0, dP, 1.0), 0.0)
        lam[active] = la - step
        active = active[np.abs(step) > 1e-14 * np.abs(la)]
        if not len(active):
            break
    A = [[N[i][j] - (lam if i == j else 0.0) for j in range(4)] for i in range(4)]
    adj = np.stack([np.stack(row, axis=-1) for row in _adj4(A)[0]], axis=-2)   # (T, 4, 4)
    norms = (adj * adj).sum(axis=1)                                          # column norms
    col = np.argmax(norms, axis=1)
    qv = np.take_along_axis(adj, col[:, None, None].repeat(4, axis=1), axis=2)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):   # empty frames: NaN, marked invalid below
        qv /= np.linalg.norm(qv, axis=1, keepdims=True)
    w_, x, y, z = qv.T
    R = np.empty((len(H), 3, 3))
    R[:, 0, 0] = w_ * w_ + x * x - y * y - z * z
    R[:, 0, 1] = 2 * (x * y - w_ * z)
    R[:, 0, 2] = 2 * (x * z + w_ * y)
    R[:, 1, 0] = 2 * (x * y + w_ * z)
    R[:, 1, 1] = w_ * w_ - x * x + y * y - z * z
    R[:, 1, 2] = 2 * (y * z - w_ * x)
    R[:, 2, 0] = 2 * (x * z - w_ * y)
    R[:, 2, 1] = 2 * (y * z + w_ * x)
    R[:, 2, 2] = w_ * w_ - x * x - y * y + z * z
    return R


def _det4(a):
    """Determinant of 4x4 matrices given as nested lists of (T,) arrays (2x2-minor expansion)."""
    s = [a[0][i] * a[1][j] - a[1][i] * a[0][j] for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))]
    c = [a[2][i] * a[3][j] - a[3][i] * a[2][j] for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))]
    return s[0] * c[5] - s[1] * c[4] + s[2] * c[3] + s[3] * c[2] - s[4] * c[1] + s[5] * c[0]


def _adj4(a):
    """Adjugate and determinant of 4x4 matrices given as nested lists of (T,) arrays (2x2-minor expansion)."""
    s0 = a[0][0] * a[1][1] - a[1][0] * a[0][1]
    s1 = a[0][0] * a[1][2] - a[1][0] * a[0][2]
    s2 = a[0][0] * a[1][3] - a[1][0] * a[0][3]
    s3 = a[0][1] * a[1][2] - a[1][1] * a[0][2]
    s4 = a[0][1] * a[1][3] - a[1][1] * a[0][3]
    s5 = a[0][2] * a[1][3] - a[1][2] * a[0][3]
    c5 = a[2][2] * a[3][3] - a[3][2] * a[2][3]
    c4 = a[2][1] * a[3][3] - a[3][1] * a[2][3]
    c3 = a[2][1] * a[3][2] - a[3][1] * a[2][2]
    c2 = a[2][0] * a[3][3] - a[3][0] * a[2][3]
    c1 = a[2][0] * a[3][2] - a[3][0] * a[2][2]
    c0 = a[2][0] * a[3][1] - a[3][0] * a[2][1]
    det = s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0
    b = [[a[1][1] * c5 - a[1][2] * c4 + a[1][3] * c3, -a[0][1] * c5 + a[0][2] * c4 - a[0][3] * c3,
          a[3][1] * s5 - a[3][2] * s4 + a[3][3] * s3, -a[2][1] * s5 + a[2][2] * s4 - a[2][3] * s3],
         [-a[1][0] * c5 + a[1][2] * c2 - a[1][3] * c1, a[0][0] * c5 - a[0][2] * c2 + a[0][3] * c1,
          -a[3][0] * s5 + a[3][2] * s2 - a[3][3] * s1, a[2][0] * s5 - a[2][2] * s2 + a[2][3] * s1],
         [a[1][0] * c4 - a[1][1] * c2 + a[1][3] * c0, -a[0][0] * c4 + a[0][1] * c2 - a[0][3] * c0,
          a[3][0] * s4 - a[3][1] * s2 + a[3][3] * s0, -a[2][0] * s4 + a[2][1] * s2 - a[2][3] * s0],
         [-a[1][0] * c3 + a[1][1] * c1 - a[1][2] * c0, a[0][0] * c3 - a[0][1] * c1 + a[0][2] * c0,
          -a[3][0] * s3 + a[3][1] * s1 - a[3][2] * s0, a[2][0] * s3 - a[2][1] * s1 + a[2][2] * s0]]
    return b, det


def fit_rigid(source, target, weights=None, *, min_spread: float = MIN_SPREAD, method: str = "quaternion"):
    """Weighted least-squares rigid transform per frame: the best proper rotation (never a reflection).

    source : (M, 3) or (T, M, 3) float, metres (e.g. canonical marker positions)
    target : (T, M, 3) float, metres, NaN where unseen
    weights : (T, M) float >= 0 or bool visibility, or None (all ones); NaN positions get weight 0
    min_spread : float, metres; a frame whose weighted source markers spread less than this along
        their second principal direction (the second singular value of the centred markers: collinear,
        or fewer than 3 markers) is invalid
    method : "quaternion" (Horn / QCP, closed form, fast) or "svd" (Kabsch with the det correction);
        both give the same optimum, tests compare them
    Returns R (T, 3, 3), t (T, 3) with target ≈ source @ R.T + t; NaN in invalid frames, never a guess.
    """
    source, target, w = as_frames(source, target, weights, broadcast=False)
    n = (w > 0).sum(axis=1)
    W, sbar, qbar, H, C, Gq = _moments(source, target, w)
    if method == "svd":
        U, S, Vt = np.linalg.svd(H)
        # sign of det(V U^T): flip the weakest direction rather than return a reflection
        det = np.linalg.det(U) * np.linalg.det(Vt)
        Vt[:, 2, :] *= np.where(det < 0, -1.0, 1.0)[:, None]
        R = np.matmul(Vt.transpose(0, 2, 1), U.transpose(0, 2, 1))
    elif method == "quaternion":
        Gs = W * np.trace(C, axis1=1, axis2=2)
        # lambda_max <= (Gs + Gq) / 2 (Cauchy-Schwarz) and <= sqrt(3) |H|_F; start just above
        upper = np.minimum(0.5 * (Gs + Gq), np.sqrt(3 * (H * H).sum(axis=(1, 2)))) * (1 + 1e-9) + 1e-300
        R = _horn_rotation(H, upper)
    else:
        raise ValueError(f"method must be 'quaternion' or 'svd', got {method!r}")
    t = qbar - np.einsum("tij,tj->ti", R, sbar)
    ok = (n >= 3) & (_sym3_second_eigenvalue(C) >= min_spread**2)
    R[~ok] = np.nan
    t[~ok] = np.nan
    return R, t


def fit_rigid_naive(source, target, weights=None, *, min_spread: float = MIN_SPREAD):
    """Per-frame reference for `fit_rigid` with scipy's Rotation.align_vectors (slow, obvious)."""
    from scipy.spatial.transform import Rotation

    source, target, w = as_frames(source, target, weights)
    T = target.shape[0]
    R = np.full((T, 3, 3), np.nan)
    t = np.full((T, 3), np.nan)
    for f in range(T):
        m = w[f] > 0
        if m.sum() < 3:
            continue
        ws = w[f, m]
        sb = (ws[:, None] * source[f, m]).sum(0) / ws.sum()
        qb = (ws[:, None] * target[f, m]).sum(0) / ws.sum()
        sc = source[f, m] - sb
        ev = np.linalg.eigvalsh((ws[:, None] * sc).T @ sc / ws.sum())
        if ev[1] < min_spread**2:
            continue
        rot, _ = Rotation.align_vectors(target[f, m] - qb, sc, weights=ws)  # a ≈ rot(b)
        R[f] = rot.as_matrix()
        t[f] = qb - R[f] @ sb
    return R, t


def apply_rigid(R, t, points):
    """R (T, 3, 3), t (T, 3); points (M, 3) or (T, M, 3) canonical -> (T, M, 3) world: points @ R.T + t."""
    R, t, points = _rigid_args(R, t, points)
    # matmul, not einsum: 3-6x faster on a chunk of frames x thousands of vertices
    return points @ np.swapaxes(R, -1, -2) + t[:, None]


def to_canonical(R, t, points):
    """R (T, 3, 3), t (T, 3); points (T, M, 3) (or (M, 3), the same in every frame) world -> (T, M, 3)
    canonical: R^T (x - t)."""
    R, t, points = _rigid_args(R, t, points)
    return np.matmul(points - t[:, None], R)


def _rigid_args(R, t, points):
    R = checked(R, "R", ("T", 3, 3), dtype=None)
    t = checked(t, "t", (len(R), 3), dtype=None)
    return R, t, checked(points, "points", ("M", 3), (len(R), "M", 3))
