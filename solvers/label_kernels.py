"""Compiled kernels (numba, cache=True) of labelling's per-frame loop, where each call is on a handful of points and
numpy's per-call overhead would dominate: a one-frame Kabsch, the second principal spread, point distances, and the
hands' carried predictions (each hidden marker moved by its neighbours' weighted rigid motion). Warmed with the
others by articap.solvers.kernels.warm_kernels."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def kabsch(src, dst):
    """dst ≈ src @ R.T + t for (n, 3) src, dst, n >= 3 -> R (3, 3), t (3,)."""
    n = src.shape[0]
    sc = np.zeros(3)
    dc = np.zeros(3)
    for i in range(n):
        sc += src[i]
        dc += dst[i]
    sc /= n
    dc /= n
    H = np.zeros((3, 3))
    for i in range(n):
        for a in range(3):
            for b in range(3):
                H[a, b] += (src[i, a] - sc[a]) * (dst[i, b] - dc[b])
    U, _, Vt = np.linalg.svd(H)
    V = Vt.T.copy()
    if np.linalg.det(V @ U.T) < 0:
        V[:, 2] = -V[:, 2]
    R = V @ U.T
    return R, dc - R @ sc


@njit(cache=True)
def spread(points):
    """Second principal spread (RMS, metres) of (n, 3) points: ~0 when collinear."""
    n = points.shape[0]
    if n < 3:
        return 0.0
    c = np.zeros(3)
    for i in range(n):
        c += points[i]
    c /= n
    C = np.zeros((3, 3))
    for i in range(n):
        for a in range(3):
            for b in range(3):
                C[a, b] += (points[i, a] - c[a]) * (points[i, b] - c[b])
    return np.sqrt(max(_middle_eigenvalue(C / n), 0.0))


@njit(cache=True)
def _middle_eigenvalue(A):
    """The middle eigenvalue of a symmetric (3, 3) matrix, in closed form (the trigonometric solution of its
    characteristic cubic): a LAPACK call costs more than the rest of a small fit."""
    p1 = A[0, 1] ** 2 + A[0, 2] ** 2 + A[1, 2] ** 2
    q = (A[0, 0] + A[1, 1] + A[2, 2]) / 3.0
    p2 = (A[0, 0] - q) ** 2 + (A[1, 1] - q) ** 2 + (A[2, 2] - q) ** 2 + 2.0 * p1
    if p2 <= 0.0:
        return q
    p = np.sqrt(p2 / 6.0)
    b00, b11, b22 = (A[0, 0] - q) / p, (A[1, 1] - q) / p, (A[2, 2] - q) / p
    b01, b02, b12 = A[0, 1] / p, A[0, 2] / p, A[1, 2] / p
    r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02))
    phi = np.arccos(min(max(r, -1.0), 1.0)) / 3.0
    largest = q + 2.0 * p * np.cos(phi)
    smallest = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return 3.0 * q - largest - smallest


@njit(cache=True)
def pairwise(a, b):
    """(n, m) distances between the rows of a (n, 3) and b (m, 3); NaN where either is NaN."""
    out = np.empty((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            dx = a[i, 0] - b[j, 0]
            dy = a[i, 1] - b[j, 1]
            dz = a[i, 2] - b[j, 2]
            out[i, j] = np.sqrt(dx * dx + dy * dy + dz * dz)
    return out


@njit(cache=True)
def _carried(then, now, wrow, m, most, min_spread):
    """Marker m at `then` (M, 3) moved by the weighted rigid motion of its neighbours (weights wrow (M,)) seen both
    then and in `now` (M, 3), NaN unseen -> ((3,) position, whether at least 3 non-collinear neighbours)."""
    M = then.shape[0]
    w = np.zeros(M)
    for j in range(M):
        if np.isfinite(then[j, 0]) and np.isfinite(now[j, 0]) and wrow[j] > 1e-3:
            w[j] = wrow[j]
    order = np.argsort(-w)
    use = order[:most]
    use = use[w[use] > 0]
    n = len(use)
    out = np.full(3, np.nan)
    if n < 3:
        return out, False
    src = np.empty((n, 3))
    dst = np.empty((n, 3))
    ww = np.empty(n)
    for i in range(n):
        src[i] = then[use[i]]
        dst[i] = now[use[i]]
        ww[i] = w[use[i]]
    if spread(src) < min_spread:
        return out, False
    ww /= ww.sum()
    sc = np.zeros(3)
    dc = np.zeros(3)
    for i in range(n):
        sc += ww[i] * src[i]
        dc += ww[i] * dst[i]
    H = np.zeros((3, 3))
    for i in range(n):
        for a in range(3):
            for b in range(3):
                H[a, b] += ww[i] * (src[i, a] - sc[a]) * (dst[i, b] - dc[b])
    U, _, Vt = np.linalg.svd(H)
    V = Vt.T.copy()
    if np.linalg.det(V @ U.T) < 0:
        V[:, 2] = -V[:, 2]
    R = V @ U.T
    return R @ (then[m] - sc) + dc, True


@njit(cache=True)
def hand_predict(lab_pos, f, index, last, W, hand_gate, carry_gate, lost_below):
    """A hand's markers predicted at frame f from the labelled positions lab_pos (T, K, 3) (NaN unlabelled) of its
    markers `index` (M,): constant velocity from f-1 and f-2 (gate hand_gate), else the position at f-1 (1.5 x),
    else (a marker last seen at last[m] >= 0) carried there by its neighbours (carry_gate) -> pred (M, 3) NaN
    none, gate (M,); nothing when fewer than lost_below markers were labelled at f-1."""
    M = len(index)
    pred = np.full((M, 3), np.nan)
    gate = np.zeros(M)
    if f == 0:
        return pred, gate
    p1 = np.empty((M, 3))
    n1 = 0
    for m in range(M):
        p1[m] = lab_pos[f - 1, index[m]]
        if np.isfinite(p1[m, 0]):
            n1 += 1
    if n1 < lost_below:
        return pred, gate
    for m in range(M):
        if np.isfinite(p1[m, 0]):
            if f >= 2 and np.isfinite(lab_pos[f - 2, index[m], 0]):
                pred[m] = 2 * p1[m] - lab_pos[f - 2, index[m]]
                gate[m] = hand_gate
            else:
                pred[m] = p1[m]
                gate[m] = 1.5 * hand_gate
        elif last[m] >= 0:
            then = np.empty((M, 3))
            for j in range(M):
                then[j] = lab_pos[last[m], index[j]]
            p, ok = _carried(then, p1, W[m], m, 6, 2e-3)
            if ok:
                pred[m] = p
                gate[m] = carry_gate
    return pred, gate


@njit(cache=True)
def gated_cost(pred, gate, pts, cand, cont, bonus, big):
    """The gated assignment's cost matrix: predictions pred (M, 3) (NaN rows: none) against points pts[cand],
    distance where within the row's gate (M,) less `bonus` on the column cont (M,) names, `big` elsewhere;
    rows and columns with nothing inside dropped -> (rows (r,), cols into pts (c,), cost (r, c))."""
    M, C = pred.shape[0], cand.shape[0]
    D = np.full((M, C), big)
    row_in = np.zeros(M, np.bool_)
    col_in = np.zeros(C, np.bool_)
    for i in range(M):
        if not np.isfinite(pred[i, 0]):
            continue
        for j in range(C):
            p = pts[cand[j]]
            dx = pred[i, 0] - p[0]
            dy = pred[i, 1] - p[1]
            dz = pred[i, 2] - p[2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if d < gate[i]:
                D[i, j] = d - bonus if cand[j] == cont[i] else d
                row_in[i] = True
                col_in[j] = True
    rows = np.flatnonzero(row_in)
    cols = np.flatnonzero(col_in)
    out = np.empty((len(rows), len(cols)))
    for a in range(len(rows)):
        for b in range(len(cols)):
            out[a, b] = D[rows[a], cols[b]]
    return rows, cand[cols], out


@njit(cache=True)
def runner_up(cost, r, c):
    """For each assigned pair (r[i], c[i]) of a cost matrix: the row's next best cost on another column, and the
    column's best cost from another row (inf when there is none)."""
    n = len(r)
    s_row = np.full(n, np.inf)
    s_col = np.full(n, np.inf)
    for i in range(n):
        for j in range(cost.shape[1]):
            if j != c[i] and cost[r[i], j] < s_row[i]:
                s_row[i] = cost[r[i], j]
        for k in range(cost.shape[0]):
            if k != r[i] and cost[k, c[i]] < s_col[i]:
                s_col[i] = cost[k, c[i]]
    return s_row, s_col


@njit(cache=True)
def nearest2(pred, pts, cand):
    """For each row of pred (M, 3): the nearest of the points pts[cand] (its index into cand), its distance and
    the second nearest's distance (inf when there is none)."""
    M = pred.shape[0]
    j = np.zeros(M, np.int64)
    d1 = np.full(M, np.inf)
    d2 = np.full(M, np.inf)
    for i in range(M):
        for c in range(len(cand)):
            p = pts[cand[c]]
            dx = pred[i, 0] - p[0]
            dy = pred[i, 1] - p[1]
            dz = pred[i, 2] - p[2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if d < d1[i]:
                d2[i] = d1[i]
                d1[i] = d
                j[i] = c
            elif d < d2[i]:
                d2[i] = d
    return j, d1, d2


@njit(cache=True)
def fit_dropping(rest, pts, rows, cols, fit_gate, min_spread):
    """Kabsch of rest[rows] onto pts[cols], dropping the worst marker while any is off by more than fit_gate (a
    fit of 3 or 4 markers also needs their second spread above min_spread) -> (R, t, kept (n,) bool, ok)."""
    keep = np.ones(len(rows), np.bool_)
    n = len(rows)
    R = np.eye(3)
    t = np.zeros(3)
    while n >= 3:
        src = np.empty((n, 3))
        dst = np.empty((n, 3))
        at = np.empty(n, np.int64)
        k = 0
        for i in range(len(rows)):
            if keep[i]:
                src[k] = rest[rows[i]]
                dst[k] = pts[cols[i]]
                at[k] = i
                k += 1
        if n <= 4 and spread(src) <= min_spread:
            break
        R, t = kabsch(src, dst)
        worst, wd = -1, -1.0
        for i in range(n):
            r = R @ src[i] + t - dst[i]
            d = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
            if d > wd:
                wd, worst = d, i
        if wd <= fit_gate:
            return R, t, keep, True
        keep[at[worst]] = False
        n -= 1
    return R, t, keep, False


@njit(cache=True)
def clear_nearest(pred, pts, cand, index, allpred, fit_gate, gate, margin, codes):
    """Each marker's nearest point among pts[cand] to its posed position pred (M, 3), kept when clear: within
    fit_gate, no second point within `margin` as near, and no other marker's prediction (allpred (K, 3), NaN none;
    this part's markers are allpred[index]) as near the point -> (cols (M,) the point or -1, why (M,) int8: 0, or
    codes = (bad fit: within `gate` only, none near, ambiguous, nearer another marker))."""
    M, K = pred.shape[0], allpred.shape[0]
    cols = np.full(M, -1, np.int64)
    why = np.zeros(M, np.int8)
    j, d1, d2 = nearest2(pred, pts, cand)
    for m in range(M):
        if not d1[m] < fit_gate:
            why[m] = codes[0] if d1[m] < gate else codes[1]
            continue
        if d2[m] - d1[m] < margin:
            why[m] = codes[2]
            continue
        p = pts[cand[j[m]]]
        other = False
        for k in range(K):
            if k == index[m] or not np.isfinite(allpred[k, 0]):
                continue
            dx = allpred[k, 0] - p[0]
            dy = allpred[k, 1] - p[1]
            dz = allpred[k, 2] - p[2]
            if np.sqrt(dx * dx + dy * dy + dz * dz) < d1[m] + margin:
                other = True
                break
        if other:
            why[m] = codes[3]
            continue
        cols[m] = cand[j[m]]
    return cols, why


@njit(cache=True)
def accept_codes(pts, cols, ks, d, s_row, s_col, margin, allpred, others, ambiguous, nearer):
    """Which gated assignments (marker ks[i] on point pts[cols[i]] at cost d[i], runner-up costs s_row[i], s_col[i])
    are clear -> (n,) int8: 0 kept, `ambiguous` when a runner-up is within `margin`, `nearer` when (`others`)
    another marker's prediction (allpred (K, 3), NaN none) is within max(d[i], 0) + margin of the point."""
    n, K = len(cols), allpred.shape[0]
    out = np.zeros(n, np.int8)
    for i in range(n):
        if s_row[i] - d[i] < margin or s_col[i] - d[i] < margin:
            out[i] = ambiguous
            continue
        if not others:
            continue
        p = pts[cols[i]]
        reach = max(d[i], 0.0) + margin
        for k in range(K):
            if k == ks[i] or not np.isfinite(allpred[k, 0]):
                continue
            dx = allpred[k, 0] - p[0]
            dy = allpred[k, 1] - p[1]
            dz = allpred[k, 2] - p[2]
            if np.sqrt(dx * dx + dy * dy + dz * dz) < reach:
                out[i] = nearer
                break
    return out
