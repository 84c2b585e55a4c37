"""Compiled kernels (numba, cache=True) of the marker solver's hot loop: the data term's Gauss-Newton normal
equations J^T W J and J^T W r assembled over the Jacobian's non-zero blocks only.

A marker depends only on the joints on its chain to the root (the joints with skinning weight on it and
their ancestors); every other 3 x 3 block of its Jacobian row is structurally zero. `Sparsity` lists, per
marker, its weighted joints and its chain once per rig (Kinematics.sparsity); `data_normal` then builds each
marker's chain blocks d x_m / d delta_j = -[s_j - m_j o_j]x Rg_j (articap.solvers.kinematics.jacobian's
formula, points without pose correctives) and adds their products into H and g. Same numbers as the dense
product over every block up to the order of the floating-point sums.

Compiled on first use (a few seconds on one core) and then loaded from numba's cache;
articap.solvers.kernels.warm_kernels warms it with the others.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True, eq=False)
class Sparsity:
    """Per-marker structure of a rig's Jacobian (M markers, J joints).

    w_idx (M, K) int, w_val (M, K) float, w_n (M,) int : the joints with skinning weight on each marker
        and those weights (padded)
    c_idx (M, L) int, c_n (M,) int : each marker's chain: the joints any of whose subtree carries its weight
        (every joint its Jacobian row depends on), ascending
    c_sum (M, L) float : the marker's weight on each chain joint's subtree (m_j)
    c_sub (M, L, K) float : 1 where weighted joint w_idx[m, i] is in the subtree of chain joint c_idx[m, a]
    """

    w_idx: np.ndarray
    w_val: np.ndarray
    w_n: np.ndarray
    c_idx: np.ndarray
    c_n: np.ndarray
    c_sum: np.ndarray
    c_sub: np.ndarray


def sparsity(W: np.ndarray, subtree: np.ndarray) -> Sparsity:
    """The structure of a rig: W (M, J) skinning weights, subtree (J, J) (kinematics.subtree_matrix)."""
    M, J = W.shape
    msum = W @ subtree.T                                   # (M, J): weight on each joint's subtree
    w_sets = [np.flatnonzero(W[m] != 0) for m in range(M)]
    c_sets = [np.flatnonzero((W[m][None, :] * subtree != 0).any(1)) for m in range(M)]
    K = max([len(s) for s in w_sets] + [1])
    L = max([len(s) for s in c_sets] + [1])
    w_idx = np.zeros((M, K), np.int64)
    w_val = np.zeros((M, K))
    c_idx = np.zeros((M, L), np.int64)
    c_sum = np.zeros((M, L))
    c_sub = np.zeros((M, L, K))
    for m in range(M):
        w, c = w_sets[m], c_sets[m]
        w_idx[m, :len(w)] = w
        w_val[m, :len(w)] = W[m, w]
        c_idx[m, :len(c)] = c
        c_sum[m, :len(c)] = msum[m, c]
        c_sub[m, :len(c), :len(w)] = subtree[np.ix_(c, w)]
    return Sparsity(w_idx, w_val, np.array([len(s) for s in w_sets], np.int64), c_idx,
                    np.array([len(s) for s in c_sets], np.int64), c_sum, c_sub)


@njit(cache=True, nogil=True)
def _data_normal(Rg, o, xk, wm, r, w_idx, w_val, w_n, c_idx, c_n, c_sum, c_sub, H, g):
    B, J = Rg.shape[0], Rg.shape[1]
    M = wm.shape[1]
    L = c_idx.shape[1]
    T0 = 3 * J
    Jb = np.empty((L, 3, 3))
    for b in range(B):
        for m in range(M):
            w = wm[b, m]
            if w == 0.0:
                continue
            n = c_n[m]
            for a in range(n):
                j = c_idx[m, a]
                l0 = -c_sum[m, a] * o[b, j, 0]
                l1 = -c_sum[m, a] * o[b, j, 1]
                l2 = -c_sum[m, a] * o[b, j, 2]
                for i in range(w_n[m]):
                    if c_sub[m, a, i] != 0.0:
                        k = w_idx[m, i]
                        wv = w_val[m, i]
                        l0 += wv * xk[b, k, m, 0]
                        l1 += wv * xk[b, k, m, 1]
                        l2 += wv * xk[b, k, m, 2]
                for d in range(3):   # column d: Rg_j[:, d] x lever
                    ax, ay, az = Rg[b, j, 0, d], Rg[b, j, 1, d], Rg[b, j, 2, d]
                    Jb[a, 0, d] = ay * l2 - az * l1
                    Jb[a, 1, d] = az * l0 - ax * l2
                    Jb[a, 2, d] = ax * l1 - ay * l0
            r0, r1, r2 = r[b, m, 0], r[b, m, 1], r[b, m, 2]
            for a in range(n):
                ja = 3 * c_idx[m, a]
                for p in range(3):
                    u0, u1, u2 = w * Jb[a, 0, p], w * Jb[a, 1, p], w * Jb[a, 2, p]
                    g[b, ja + p] += u0 * r0 + u1 * r1 + u2 * r2
                    for c in range(n):
                        jc = 3 * c_idx[m, c]
                        for q in range(3):
                            H[b, ja + p, jc + q] += u0 * Jb[c, 0, q] + u1 * Jb[c, 1, q] + u2 * Jb[c, 2, q]
                    # translation columns (d x / d t = I) and their mirror rows
                    H[b, ja + p, T0] += u0
                    H[b, ja + p, T0 + 1] += u1
                    H[b, ja + p, T0 + 2] += u2
                    H[b, T0, ja + p] += u0
                    H[b, T0 + 1, ja + p] += u1
                    H[b, T0 + 2, ja + p] += u2
            H[b, T0, T0] += w
            H[b, T0 + 1, T0 + 1] += w
            H[b, T0 + 2, T0 + 2] += w
            g[b, T0] += w * r0
            g[b, T0 + 1] += w * r1
            g[b, T0 + 2] += w * r2


def data_normal(sp: Sparsity, Rg: np.ndarray, o: np.ndarray, xk: np.ndarray, wm: np.ndarray, r: np.ndarray):
    """The data term's normal equations over the non-zero Jacobian blocks.

    Rg (B, J, 3, 3), o (B, J, 3) : the chain (kinematics.chain); xk (B, J, M, 3) : per-bone points
    (kinematics.skin_points); wm (B, M) : per-marker weights (0 unseen); r (B, M, 3) metres, residuals
    returns H (B, n, n), g (B, n), n = 3 J + 3: sum_m J_m^T wm J_m and sum_m J_m^T wm r_m
    """
    B, J = Rg.shape[:2]
    n = 3 * J + 3
    H = np.zeros((B, n, n))
    g = np.zeros((B, n))
    _data_normal(np.ascontiguousarray(Rg), np.ascontiguousarray(o), np.ascontiguousarray(xk),
                 np.ascontiguousarray(wm, dtype=np.float64), np.ascontiguousarray(r), sp.w_idx, sp.w_val, sp.w_n,
                 sp.c_idx, sp.c_n, sp.c_sum, sp.c_sub, H, g)
    return H, g


@njit(cache=True, nogil=True)
def _skin_rigid(Rg, o, p, J_rest, w_idx, w_val, w_n, x, xk):
    B, J = Rg.shape[0], Rg.shape[1]
    M = p.shape[0]
    for b in range(B):
        for k in range(J):
            for m in range(M):
                d0 = p[m, 0] - J_rest[k, 0]
                d1 = p[m, 1] - J_rest[k, 1]
                d2 = p[m, 2] - J_rest[k, 2]
                for c in range(3):
                    xk[b, k, m, c] = Rg[b, k, c, 0] * d0 + Rg[b, k, c, 1] * d1 + Rg[b, k, c, 2] * d2 + o[b, k, c]
        for m in range(M):
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for i in range(w_n[m]):
                k = w_idx[m, i]
                wv = w_val[m, i]
                s0 += wv * xk[b, k, m, 0]
                s1 += wv * xk[b, k, m, 1]
                s2 += wv * xk[b, k, m, 2]
            x[b, m, 0] = s0
            x[b, m, 1] = s1
            x[b, m, 2] = s2


def skin_rigid(sp: Sparsity, Rg: np.ndarray, o: np.ndarray, p: np.ndarray, J_rest: np.ndarray):
    """Skinned points of rest points p (M, 3) without pose correctives: x (B, M, 3) over each point's weighted
    joints and the per-bone points xk (B, J, M, 3) = Rg_k (p_m - J_k) + o_k (kinematics.skin_points)."""
    B, J = Rg.shape[:2]
    M = p.shape[0]
    x = np.empty((B, M, 3))
    xk = np.empty((B, J, M, 3))
    _skin_rigid(np.ascontiguousarray(Rg), np.ascontiguousarray(o), np.ascontiguousarray(p, dtype=np.float64),
                np.ascontiguousarray(J_rest, dtype=np.float64), sp.w_idx, sp.w_val, sp.w_n, x, xk)
    return x, xk


@njit(cache=True, nogil=True)
def _damped_solve(H, g, lam, order, out):
    B, n = H.shape[0], H.shape[1]
    A = np.empty((n, n))
    y = np.empty(n)
    ok = np.ones(B, np.bool_)
    for b in range(B):
        for i in range(n):   # A = (H + diag(lam d + 1e-12)) in the elimination order (leaves first, no fill)
            for j in range(n):
                A[i, j] = H[b, order[i], order[j]]
            A[i, i] += lam[b] * H[b, order[i], order[i]] + 1e-12
        for k in range(n):   # Cholesky, lower triangle, skipping the tree's zero blocks
            piv = A[k, k]
            if not piv > 0.0:
                ok[b] = False
                break
            piv = np.sqrt(piv)
            A[k, k] = piv
            for i in range(k + 1, n):
                A[i, k] /= piv
            for j in range(k + 1, n):
                ljk = A[j, k]
                if ljk != 0.0:
                    for i in range(j, n):
                        A[i, j] -= A[i, k] * ljk
        if not ok[b]:
            continue
        for i in range(n):   # L y = g, L^T z = y
            s = g[b, order[i]]
            for k in range(i):
                s -= A[i, k] * y[k]
            y[i] = s / A[i, i]
        for i in range(n - 1, -1, -1):
            s = y[i]
            for k in range(i + 1, n):
                s -= A[k, i] * y[k]
            y[i] = s / A[i, i]
        for i in range(n):
            out[b, order[i]] = -y[i]
    return ok


def damped_solve(H: np.ndarray, g: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """-(H + diag(lam diag(H) + 1e-12))^-1 g per frame, H (B, n, n) symmetric positive semi-definite, g (B, n),
    n = 3 J + 3, by a Cholesky factorisation in the order leaves first (joints J-1 .. 0, translation last): a
    tree's normal matrix (blocks only between a joint and its ancestors) then fills in nothing. A frame whose
    factorisation breaks down is solved by LU."""
    B, n = g.shape
    J = (n - 3) // 3
    order = np.concatenate([(3 * np.arange(J - 1, -1, -1)[:, None] + np.arange(3)).ravel(), np.arange(3 * J, n)])
    out = np.zeros((B, n))
    ok = _damped_solve(np.ascontiguousarray(H), np.ascontiguousarray(g), np.ascontiguousarray(lam, dtype=np.float64),
                       order.astype(np.int64), out)
    if not ok.all():
        bad = ~ok
        d = np.einsum("bii->bi", H[bad])
        Hd = H[bad] + (lam[bad, None] * d + 1e-12)[:, :, None] * np.eye(n)
        out[bad] = -np.linalg.solve(Hd, g[bad][..., None])[..., 0]
    return out


# -- the rest of a compiled rig's LM iteration: the chain, the SO(3) logarithm and its inverse right Jacobian, the
# step's exponential; the same formulas as kinematics.chain and articap.geometry.rotations, without numpy's
# per-call cost on the few frames the labellers solve at a time

@njit(cache=True, nogil=True)
def _chain(parents, J_rest, R, t, Rg, o):
    B, J = R.shape[0], R.shape[1]
    for b in range(B):
        for a in range(3):
            o[b, 0, a] = J_rest[0, a] + t[b, a]
            for c in range(3):
                Rg[b, 0, a, c] = R[b, 0, a, c]
        for j in range(1, J):
            p = parents[j]
            for a in range(3):
                for c in range(3):
                    Rg[b, j, a, c] = Rg[b, p, a, 0] * R[b, j, 0, c] + Rg[b, p, a, 1] * R[b, j, 1, c] + \
                        Rg[b, p, a, 2] * R[b, j, 2, c]
            for a in range(3):
                o[b, j, a] = o[b, p, a] + Rg[b, p, a, 0] * (J_rest[j, 0] - J_rest[p, 0]) + \
                    Rg[b, p, a, 1] * (J_rest[j, 1] - J_rest[p, 1]) + Rg[b, p, a, 2] * (J_rest[j, 2] - J_rest[p, 2])


def chain_rigid(parents: np.ndarray, J_rest: np.ndarray, R: np.ndarray, t: np.ndarray):
    """kinematics.chain for rest joints J_rest (J, 3) and a root translation t (B, 3) -> Rg (B, J, 3, 3), o (B, J, 3)."""
    B, J = R.shape[:2]
    Rg = np.empty((B, J, 3, 3))
    o = np.empty((B, J, 3))
    _chain(np.asarray(parents, np.int64), np.ascontiguousarray(J_rest, dtype=np.float64), np.ascontiguousarray(R),
           np.ascontiguousarray(t, dtype=np.float64), Rg, o)
    return Rg, o


@njit(cache=True, nogil=True)
def _log_so3(R, out):
    """rotations.matrix_to_axis_angle over (N, 3, 3) -> False when an angle is beyond 3 rad (scipy's case there)."""
    fine = True
    for i in range(R.shape[0]):
        v0 = R[i, 2, 1] - R[i, 1, 2]
        v1 = R[i, 0, 2] - R[i, 2, 0]
        v2 = R[i, 1, 0] - R[i, 0, 1]
        ca = (R[i, 0, 0] + R[i, 1, 1] + R[i, 2, 2] - 1.0) / 2.0
        angle = np.arccos(min(max(ca, -1.0), 1.0))
        if angle > 3.0:
            fine = False
        s = 0.5 + angle * angle / 12.0 if angle < 1e-4 else angle / (2.0 * np.sin(angle))
        out[i, 0] = v0 * s
        out[i, 1] = v1 * s
        out[i, 2] = v2 * s
    return fine


def log_so3_rigid(R: np.ndarray) -> np.ndarray:
    """rotations.log_so3 of (..., 3, 3) rotations -> (..., 3) axis-angle (the numpy one near pi)."""
    flat = np.ascontiguousarray(R).reshape(-1, 3, 3)
    out = np.empty((len(flat), 3))
    if not _log_so3(flat, out):
        from articap.geometry.rotations import log_so3

        return log_so3(R)
    return out.reshape(R.shape[:-1])


@njit(cache=True, nogil=True)
def _skew_sq(p, K, K2):
    K[:] = 0.0
    K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -p[2], p[1], p[2], -p[0], -p[1], p[0]
    for a in range(3):
        for c in range(3):
            K2[a, c] = K[a, 0] * K[0, c] + K[a, 1] * K[1, c] + K[a, 2] * K[2, c]


@njit(cache=True, nogil=True)
def _right_jacobian_inv(phi, out):
    K = np.empty((3, 3))
    K2 = np.empty((3, 3))
    for i in range(phi.shape[0]):
        p = phi[i]
        th = np.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
        if th < 1e-4:
            c = 1.0 / 12.0 + th * th / 720.0
        else:
            c = 1.0 / th ** 2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
        _skew_sq(p, K, K2)
        for a in range(3):
            for b in range(3):
                out[i, a, b] = (1.0 if a == b else 0.0) + 0.5 * K[a, b] + c * K2[a, b]


def right_jacobian_inv_rigid(phi: np.ndarray) -> np.ndarray:
    """rotations.so3_right_jacobian_inv of (..., 3) radians -> (..., 3, 3)."""
    flat = np.ascontiguousarray(phi, dtype=np.float64).reshape(-1, 3)
    out = np.empty((len(flat), 3, 3))
    _right_jacobian_inv(flat, out)
    return out.reshape(phi.shape + (3,))


@njit(cache=True, nogil=True)
def _apply_step(R, t, delta, Rn, tn):
    B, J = R.shape[0], R.shape[1]
    K = np.empty((3, 3))
    K2 = np.empty((3, 3))
    E = np.empty((3, 3))
    P = np.empty((3, 3))
    Q = np.empty((3, 3))
    for b in range(B):
        for j in range(J):
            v = delta[b, 3 * j:3 * j + 3]
            th = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            if th < 1e-8:
                ka, kb = 1.0 - th * th / 6.0, 0.5 - th * th / 24.0
            else:
                ka, kb = np.sin(th) / th, (1.0 - np.cos(th)) / th ** 2
            _skew_sq(v, K, K2)
            for a in range(3):
                for c in range(3):
                    E[a, c] = (1.0 if a == c else 0.0) + ka * K[a, c] + kb * K2[a, c]
            for a in range(3):   # P = R_j exp(delta_j), then one polar Newton step 1.5 P - 0.5 P P^T P
                for c in range(3):
                    P[a, c] = R[b, j, a, 0] * E[0, c] + R[b, j, a, 1] * E[1, c] + R[b, j, a, 2] * E[2, c]
            for a in range(3):
                for c in range(3):
                    Q[a, c] = P[a, 0] * P[c, 0] + P[a, 1] * P[c, 1] + P[a, 2] * P[c, 2]
            for a in range(3):
                for c in range(3):
                    Rn[b, j, a, c] = 1.5 * P[a, c] - 0.5 * (Q[a, 0] * P[0, c] + Q[a, 1] * P[1, c] + Q[a, 2] * P[2, c])
        for a in range(3):
            tn[b, a] = t[b, a] + delta[b, 3 * J + a]


def apply_step_rigid(R: np.ndarray, t: np.ndarray, delta: np.ndarray):
    """marker_solve.apply_step: R (B, J, 3, 3) <- R exp([delta_j]x) made orthonormal, t (B, 3) <- t + delta_t."""
    Rn = np.empty(R.shape)
    tn = np.empty(t.shape)
    _apply_step(np.ascontiguousarray(R), np.ascontiguousarray(t, dtype=np.float64),
                np.ascontiguousarray(delta, dtype=np.float64), Rn, tn)
    return Rn, tn


@njit(cache=True, nogil=True)
def _prior_normal(Jp, P, phi, w2, H, g):
    B, Jm = phi.shape[0], phi.shape[1]
    PJ = np.empty((3, 3))
    for b in range(B):
        for j in range(Jm):
            for a in range(3):
                for c in range(3):
                    PJ[a, c] = P[j, a, 0] * Jp[b, j, 0, c] + P[j, a, 1] * Jp[b, j, 1, c] + P[j, a, 2] * Jp[b, j, 2, c]
            at = 3 * (j + 1)
            for a in range(3):
                for c in range(3):
                    H[b, at + a, at + c] += w2 * (Jp[b, j, 0, a] * PJ[0, c] + Jp[b, j, 1, a] * PJ[1, c] +
                                                  Jp[b, j, 2, a] * PJ[2, c])
                g[b, at + a] += w2 * (PJ[0, a] * phi[b, j, 0] + PJ[1, a] * phi[b, j, 1] + PJ[2, a] * phi[b, j, 2])


def prior_normal(H: np.ndarray, g: np.ndarray, Jp: np.ndarray, P: np.ndarray, phi: np.ndarray, w2: float) -> None:
    """Adds the pose prior's Gauss-Newton terms into H (B, n, n) and g (B, n) in place (marker_solve's formula):
    joint j >= 1's block += w2 Jp_j^T P_j Jp_j, g_j += w2 (P_j Jp_j)^T phi_j; Jp (B, J-1, 3, 3) the inverse right
    Jacobians at the joints' rotations, P (J-1, 3, 3) the prior precisions, phi (B, J-1, 3) the prior residuals."""
    _prior_normal(np.ascontiguousarray(Jp), np.ascontiguousarray(P, dtype=np.float64),
                  np.ascontiguousarray(phi, dtype=np.float64), float(w2), H, g)
