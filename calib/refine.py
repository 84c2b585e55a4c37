"""Joint refinement of a rotation axis and per-frame angles (Gauss-Newton / Levenberg-Marquardt).

Minimises  sum_t sum_i  || X_t^i - rot(d, p, w_t) X_rest^i ||^2  over the line (p, d) and the angles w_t.

The line has a minimal 4-dof parameterisation around the current estimate (d0, p0):
    d(a, b) = normalise(d0 + a e1 + b e2),   p(c, e) = p0 + c e1 + e e2,
with (e1, e2) an orthonormal basis of the plane normal to d0 and p0 the line's point closest to a
reference centre; after each accepted step the estimate is re-centred (a = b = c = e = 0), so the
problem is never rank deficient (no sliding along the line, no scale of d).

casadi builds, once per process, one residual function for a single observation (one marker in one
frame) with its Jacobian; the data (rest position, observed position, the current line basis) are
its inputs, so nothing is rebuilt per capture and casadi's implicit map evaluates all observations
in one call. The normal equations have an arrow structure (4 shared unknowns + one angle per frame),
solved by the Schur complement on the 4 line unknowns: O(T) per iteration.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@lru_cache(maxsize=1)
def _residual_function():
    """casadi Function (theta 4, w 1, rest 3, obs 3, basis 3x4 [d0 e1 e2 p0]) -> (r 3, J 3x5)."""
    import casadi as ca

    theta = ca.SX.sym("theta", 4)
    w = ca.SX.sym("w")
    xr = ca.SX.sym("rest", 3)
    xo = ca.SX.sym("obs", 3)
    basis = ca.SX.sym("basis", 3, 4)
    d0, e1, e2, p0 = basis[:, 0], basis[:, 1], basis[:, 2], basis[:, 3]
    dd = d0 + theta[0] * e1 + theta[1] * e2
    d = dd / ca.norm_2(dd)
    p = p0 + theta[2] * e1 + theta[3] * e2
    v = xr - p
    # Rodrigues about d through p
    rot = v * ca.cos(w) + ca.cross(d, v) * ca.sin(w) + d * ca.dot(d, v) * (1 - ca.cos(w))
    r = xo - (p + rot)
    J = ca.jacobian(r, ca.vertcat(theta, w))
    return ca.Function("axis_residual", [theta, w, xr, xo, basis], [r, J])


def _basis(d, p, centre):
    d = d / np.linalg.norm(d)
    a = np.eye(3)[np.argmin(np.abs(d))]
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    p0 = p + ((centre - p) @ d) * d
    return np.column_stack([d, e1, e2, p0])


def best_angles(rest, obs, frame, n_frames, d, p):
    """Closed-form least-squares angle per frame for a fixed axis.

    rest, obs : (N, 3) observation pairs (canonical rest, canonical observed), metres
    frame : (N,) int frame index of each observation
    Returns (n_frames,) radians, NaN for frames without observations.
    """
    u = rest - p
    u = u - (u @ d)[:, None] * d
    v = obs - p
    v = v - (v @ d)[:, None] * d
    s = np.bincount(frame, np.cross(u, v) @ d, minlength=n_frames)
    c = np.bincount(frame, (u * v).sum(axis=1), minlength=n_frames)
    has = np.bincount(frame, minlength=n_frames) > 0
    return np.where(has, np.arctan2(s, c), np.nan)


@dataclass(frozen=True)
class Refinement:
    """axis_point (3,), axis_direction (3,) unit, angles (T,) radians (NaN where no observation),
    residual (N,) float metres per observation, iterations int, converged bool."""

    axis_point: np.ndarray
    axis_direction: np.ndarray
    angles: np.ndarray
    residual: np.ndarray
    iterations: int
    converged: bool


def refine_axis(rest, obs, frame, n_frames, axis_point, axis_direction, centre, *, angles=None,
                max_iterations: int = 50, tol: float = 1e-12) -> Refinement:
    """Levenberg-Marquardt on (line, angles) from an initial axis.

    rest, obs : (N, 3) float metres, one row per (frame, moving marker) observation, canonical frame
    frame : (N,) int in [0, n_frames) ; centre : (3,) reference point (the line point is kept closest to it)
    angles : (n_frames,) initial angles or None (closed form for the initial axis)
    """
    rest = np.ascontiguousarray(rest, dtype=np.float64)
    obs = np.ascontiguousarray(obs, dtype=np.float64)
    frame = np.asarray(frame, dtype=np.intp)
    f = _residual_function()
    d = np.asarray(axis_direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    B = _basis(d, np.asarray(axis_point, dtype=np.float64), centre)
    w = best_angles(rest, obs, frame, n_frames, B[:, 0], B[:, 3]) if angles is None else np.array(angles, dtype=np.float64)
    w = np.where(np.isfinite(w), w, 0.0)
    restT, obsT = rest.T.copy(), obs.T.copy()
    N = len(frame)

    def evaluate(B, w, theta=np.zeros(4)):
        r, J = f(theta, w[frame][None, :], restT, obsT, B)
        return np.asarray(r).T, np.asarray(J).reshape(3, N, 5).transpose(1, 0, 2)

    r, J = evaluate(B, w)
    cost = float((r**2).sum())
    lam = 1e-3
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):
        Jt, Jw = J[:, :, :4], J[:, :, 4]
        A = np.bincount(frame, (Jw**2).sum(1), minlength=n_frames)
        Bt = np.stack([np.bincount(frame, (Jt[:, :, k] * Jw).sum(1), minlength=n_frames) for k in range(4)], 1)
        gw = np.bincount(frame, (Jw * r).sum(1), minlength=n_frames)
        C = np.einsum("nik,nil->kl", Jt, Jt)
        gt = np.einsum("nik,ni->k", Jt, r)
        has = A > 0
        while True:
            Ad = np.where(has, A * (1 + lam), 1.0)
            Cd = C + lam * np.diag(np.diag(C))
            S = Cd - np.einsum("tk,tl,t->kl", Bt, Bt, 1.0 / Ad)
            rhs = -(gt - Bt.T @ (gw / Ad))
            dth = np.linalg.solve(S, rhs)
            dw = np.where(has, -(gw + Bt @ dth) / Ad, 0.0)
            r_new, _ = evaluate(B, w + dw, dth)
            new = float((r_new**2).sum())
            if new <= cost:
                break
            lam *= 4.0
            if lam > 1e12:
                return _result(B, w, r, it, True)
        # re-centre the parameterisation at the accepted line
        dd = B[:, 0] + dth[0] * B[:, 1] + dth[1] * B[:, 2]
        p = B[:, 3] + dth[2] * B[:, 1] + dth[3] * B[:, 2]
        B = _basis(dd, p, centre)
        w = w + dw
        rel = (cost - new) / max(cost, 1e-300)
        cost = new
        lam = max(lam / 3.0, 1e-9)
        r, J = evaluate(B, w)
        if rel < tol or np.abs(dth).max() < 1e-13:
            converged = True
            break
    return _result(B, w, r, it, converged)


def _result(B, w, r, it, converged):
    d, p = B[:, 0], B[:, 3]
    return Refinement(axis_point=p.copy(), axis_direction=d.copy(), angles=w, residual=np.linalg.norm(r, axis=1),
                      iterations=it, converged=converged)
