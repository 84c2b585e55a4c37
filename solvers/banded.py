"""Block-banded symmetric positive definite systems over frames, and motion priors that build them.

A sequence estimate with per-frame unknowns (n per frame) and a prior on second differences couples each
frame with its two neighbours on either side: its normal matrix is block-banded with K = 2 off-diagonal
blocks. It is stored as `blocks = [D, O1, O2]`, D (T, n, n) the diagonal blocks and Ok (T - k, n, n) the
blocks H[t, t + k] (the lower ones are their transposes), and solved by a banded Cholesky compiled with
numba (`solve_banded_spd`): O(T n (Kn)^2), no Python loop over frames. LAPACK's (scipy.linalg.solveh_banded)
gives the same numbers but, under a multi-threaded BLAS, spends 50x longer on thread hand-offs than on
the arithmetic of so narrow a band; the kernel releases the GIL, so sequences solve on threads at once.
Large blocks (a hand's 51 unknowns a frame) take a block Cholesky instead, frame by frame through BLAS on
one thread (threadpoolctl), several times faster than the scalar kernel there.

`add_second_differences` adds a motion prior term sum_t |r_t|^2 w_t, r_t a residual of frames
(t, t+1, t+2) with its three Jacobians, in Gauss-Newton form.
"""
from __future__ import annotations

import numpy as np
from numba import njit


def zero_blocks(T: int, n: int, K: int = 2) -> list[np.ndarray]:
    """[D (T, n, n), O1 (T-1, n, n), ..., OK (T-K, n, n)] of zeros."""
    return [np.zeros((max(T - k, 0), n, n)) for k in range(K + 1)]


def lower_band_rows(blocks) -> np.ndarray:
    """blocks -> (T n, u + 1) rows of the lower band: band[i, c] = H[i, i - u + c] (c = u: the diagonal)."""
    D = blocks[0]
    T, n, _ = D.shape
    K = len(blocks) - 1
    u = n * K + n - 1
    band = np.zeros((T * n, u + 1))
    for k, B in enumerate(blocks):
        if not len(B):
            continue
        for a in range(n):            # row a of frame t + k, column b of frame t: H = B[t][b, a]
            for b in range(n if k else a + 1):
                band[n * k + a::n, u - n * k + b - a][: T - k] = B[:, b, a]
    return band


@njit(cache=True, nogil=True, fastmath=True)
def banded_cholesky(band):
    """In place: the lower band rows of an SPD matrix -> those of its Cholesky factor L (H = L L^T).
    A pivot <= 0 (not positive definite) raises."""
    N, w = band.shape
    u = w - 1
    for i in range(N):
        for c in range(max(0, u - i), u + 1):     # L[i, j], j = i - u + c, left to right
            j = i - u + c
            k0 = max(i - u, 0)             # L[i, k] L[j, k] over the columns both rows reach (i >= j)
            a0, b0 = k0 - i + u, k0 - j + u
            s = 0.0
            for q in range(j - k0):
                s += band[i, a0 + q] * band[j, b0 + q]
            s = band[i, c] - s
            if c == u:
                if s <= 0.0:
                    raise ValueError("banded_cholesky: the matrix is not positive definite")
                band[i, u] = np.sqrt(s)
            else:
                band[i, c] = s / band[j, u]
    return band


@njit(cache=True, nogil=True)
def banded_cholesky_solve(L, rhs):
    """L from banded_cholesky, rhs (N, r) -> x (N, r) with L L^T x = rhs."""
    N, w = L.shape
    u = w - 1
    r = rhs.shape[1]
    y = rhs.copy()
    for i in range(N):
        for c in range(max(0, u - i), u):
            j = i - u + c
            for q in range(r):
                y[i, q] -= L[i, c] * y[j, q]
        for q in range(r):
            y[i, q] /= L[i, u]
    for i in range(N - 1, -1, -1):
        for q in range(r):
            y[i, q] /= L[i, u]
        for c in range(max(0, u - i), u):
            j = i - u + c
            for q in range(r):
                y[j, q] -= L[i, c] * y[i, q]
    return y


def to_upper_banded(blocks) -> np.ndarray:
    """blocks -> the (u + 1, T n) upper banded storage scipy.linalg.solveh_banded reads (ab[u + i - j, j] =
    H[i, j]): the reference the tests hold the kernel to."""
    D = blocks[0]
    T, n, _ = D.shape
    K = len(blocks) - 1
    u = n * K + n - 1
    ab = np.zeros((u + 1, T * n))
    for k, B in enumerate(blocks):
        if not len(B):
            continue
        for a in range(n):
            for b in range(n):
                off = n * k + b - a          # column - row of this entry
                if off < 0:
                    continue
                ab[u - off, n * k + b::n][: T - k] = B[:, a, b]
    return ab


#: block size from which the block Cholesky (dense n x n blocks through BLAS, a loop over frames) beats the
#: compiled scalar one: the BLAS products of 51 x 51 blocks (a hand) run several times faster than the kernel's
#: dot products, while for 7 x 7 blocks (an object) the call overhead per frame dominates
BLOCK_FROM = 16


def _block_cholesky_solve(blocks, rhs):
    """solve_banded_spd for two blocks each side by block Cholesky: L_tt, L_{t+1,t}, L_{t+2,t} frame by frame
    (LAPACK potrf, BLAS trsm), then the two triangular sweeps."""
    from scipy.linalg.blas import dtrsm
    from scipy.linalg.lapack import dpotrf
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):   # blocks this small: threads only hand off
        return _block_cholesky_loop(blocks, rhs, dtrsm, dpotrf)


def _block_cholesky_loop(blocks, rhs, dtrsm, dpotrf):
    from scipy.linalg.blas import dsyrk

    D, O1, O2 = blocks
    T, n, _ = D.shape
    Ld = np.empty_like(D)
    L1, L2 = np.empty_like(O1), np.empty_like(O2)     # every block is written below
    both = np.zeros((n, 2 * n), order="F")
    for t in range(T):             # frames, in order: the factorisation is a recursion
        if t >= 2:                 # S = D - L1 L1^T - L2 L2^T as one rank-2n update (lower triangle)
            both[:, :n], both[:, n:] = L1[t - 1], L2[t - 2]
            S = dsyrk(-1.0, both, beta=1.0, c=np.asfortranarray(D[t]), lower=1)
        elif t == 1:
            S = dsyrk(-1.0, np.asfortranarray(L1[0]), beta=1.0, c=np.asfortranarray(D[1]), lower=1)
        else:
            S = np.asfortranarray(D[0])
        c, info = dpotrf(S, lower=1, clean=1, overwrite_a=1)
        if info:
            raise ValueError("block Cholesky: the matrix is not positive definite")
        Ld[t] = c
        if t + 1 < T:
            A = O1[t].T - L2[t - 1] @ L1[t - 1].T if t >= 1 else O1[t].T.copy()
            L1[t] = dtrsm(1.0, c, A, side=1, lower=1, trans_a=1)       # A c^-T
        if t + 2 < T:
            L2[t] = dtrsm(1.0, c, O2[t].T.copy(), side=1, lower=1, trans_a=1)
    y = rhs.reshape(T, n, -1).copy()
    for t in range(T):
        b = y[t]
        if t >= 1:
            b = b - L1[t - 1] @ y[t - 1]
        if t >= 2:
            b = b - L2[t - 2] @ y[t - 2]
        y[t] = dtrsm(1.0, Ld[t], b, lower=1)
    for t in range(T - 1, -1, -1):
        b = y[t]
        if t + 1 < T:
            b = b - L1[t].T @ y[t + 1]
        if t + 2 < T:
            b = b - L2[t].T @ y[t + 2]
        y[t] = dtrsm(1.0, Ld[t], b, lower=1, trans_a=1)
    return y.reshape(rhs.shape)


def solve_banded_spd(blocks, rhs) -> np.ndarray:
    """Solve H x = rhs for block-banded SPD H. rhs (T, n) or (T, n, r) -> x of the same shape."""
    rhs = np.asarray(rhs, dtype=np.float64)
    T, n = rhs.shape[:2]
    if n >= BLOCK_FROM and len(blocks) == 3 and T >= 3:
        return _block_cholesky_solve(blocks, rhs)
    L = banded_cholesky(lower_band_rows(blocks))
    return banded_cholesky_solve(L, np.ascontiguousarray(rhs.reshape(T * n, -1))).reshape(rhs.shape)


def banded_matvec(blocks, x) -> np.ndarray:
    """H x for block-banded H (blocks as above) and x (T, n): the cost's quadratic model, and tests."""
    out = np.einsum("tab,tb->ta", blocks[0], x)
    for k, B in enumerate(blocks[1:], start=1):
        if len(B):
            out[:-k] += np.einsum("tab,tb->ta", B, x[k:])
            out[k:] += np.einsum("tba,tb->ta", B, x[:-k])
    return out


def dense(blocks) -> np.ndarray:
    """The full (T n, T n) matrix (tests, small windows)."""
    D = blocks[0]
    T, n, _ = D.shape
    H = np.zeros((T * n, T * n))
    for k, B in enumerate(blocks):
        for t in range(len(B)):
            H[t * n:(t + 1) * n, (t + k) * n:(t + k + 1) * n] = B[t]
            if k:
                H[(t + k) * n:(t + k + 1) * n, t * n:(t + 1) * n] = B[t].T
    return H


def spread_windows(T: int, share: float, window: int, most: int) -> np.ndarray:
    """(T,) bool: windows of `window` frames spread evenly over T frames to cover `share` of them, at most
    `most` windows (all frames of a short sequence): where a long sequence's weights are cross-validated."""
    n = min(max(int(np.ceil(share * T / window)), 1), most)
    if T <= window / share:
        return np.ones(T, bool)
    out = np.zeros(T, bool)
    for s in np.linspace(0, T - window, n).astype(int):     # a loop over windows
        out[s:s + window] = True
    return out


def overlapping_pieces(T: int, size: int, overlap: int) -> list[tuple[int, int, int, int]]:
    """Cut T frames into pieces of at most `size` frames solved on their own: (lo, hi, a, b), a piece solving
    frames lo:hi and keeping a:b, `overlap` frames inside each join on either side. A prior on second
    differences couples frames over a few tens of frames, so with an overlap well beyond that the kept frames
    are those of the whole solve to within its tolerance, while the memory stays that of one piece."""
    if T <= size:
        return [(0, T, 0, T)]
    step = size - 2 * overlap
    out = []
    for a in range(0, T, step):
        b = min(a + step, T)
        lo, hi = max(a - overlap, 0), min(b + overlap, T)
        out.append((lo, hi, a, b))
    return out


def add_second_differences(blocks, grad, r, J, cols, weight) -> float:
    """Add the term sum_k w_k |r_k|^2 over frame triples (k, k+1, k+2) in Gauss-Newton form.

    blocks : as above, updated in place ; grad : (T, n) gradient (J^T W r), updated in place
    r : (T-2, g) residuals ; J : sequence of three (T-2, g, c) Jacobians with respect to the unknowns
    `cols` (c,) of frames k, k+1, k+2 ; weight : (T-2,) or scalar (1 / variance; 0 drops a triple)
    Returns the term's value sum w |r|^2.
    """
    cols = np.asarray(cols)
    N = len(r)
    if N <= 0:
        return 0.0
    w = np.broadcast_to(np.asarray(weight, dtype=np.float64), (N,))
    WJ = [Ji * w[:, None, None] for Ji in J]
    ci, cj = cols[:, None], cols[None, :]
    for i in range(3):
        grad[i:i + N, cols] += np.einsum("kgc,kg->kc", WJ[i], r)
        for j in range(i, 3):
            Bk = blocks[j - i][i:i + N]
            Bk[:, ci, cj] += np.einsum("kga,kgb->kab", WJ[i], J[j])
    return float((w * (r * r).sum(axis=1)).sum())


def runs_of(mask):
    """(start, stop) of the runs of True in a (T,) bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def bridge_frames(valid, max_frames: int) -> np.ndarray:
    """(T,) bool: the frames of the runs of invalid frames at most max_frames long with a valid frame on
    each side (a run at either end is extrapolation, not bridged)."""
    valid = np.asarray(valid, bool)
    out = np.zeros(len(valid), bool)
    for a, b in zip(*runs_of(~valid)):          # a loop over gaps, not frames
        if a > 0 and b < len(valid) and b - a <= max_frames:
            out[a:b] = True
    return out
