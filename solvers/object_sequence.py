"""Sequence estimate of an object: base pose (6 DoF) and articulation (1 DoF) of every frame at once.

A per-frame solve (articap.solvers.object_solve) sees one frame's markers; here the unknowns of all frames
are estimated jointly from the markers themselves, under a motion prior on accelerations:

    cost = sum_t sum_m rho(|R_t q_m(w_t) + t_t - x_tm| / sigma) + sum_t |a_t|^2 / q

with q_m(w) a marker's canonical position (the moving ones turned by w about the calibrated axis) and a_t
the second differences over frames t-1, t, t+1 of the rotation (relative rotation vectors, on the manifold),
of the object's centre (so a turn about the centre is not a translation acceleration) and of the
articulation. rho is Huber's (the outlier rule of the per-frame solve first drops samples farther than
outlier_mm). The minimum is found by Gauss-Newton from the per-frame solution: the normal matrix is
block-banded (7 unknowns per frame, 2 neighbours each side), solved in O(T) by a banded Cholesky
(articap.solvers.banded). No Python loop runs over frames.

The weights come from the data: sigma is the markers' noise from the per-frame residuals (degrees of freedom
counted), and the process noise q of each of the three groups is first measured by the method of moments on
the per-frame solution (variance of its second differences minus what its own noise puts there), then one
common factor on it is chosen by cross-validation: markers samples held out (every 10th, on a fixed
pattern) are predicted by the estimate made without them, over a log grid of factors.

Frames: a frame the per-frame solve solves (>= 3 base markers, a moving marker) stays `valid`. A run of
frames it cannot solve (a frame with two base markers, only moving markers, none at all), between valid
frames and at most `bridge_s` long, is bridged by the estimate: `bridged` (not valid), with an uncertainty
(the RMS over the object's markers of their positions' standard deviation under the estimate's posterior,
from a window of its normal matrix). Longer runs, and runs at the ends, stay invalid (NaN), as per frame.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from articap.errors import ArticapError
from articap.geometry.kabsch import finite3
from articap.geometry.rotations import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    skew,
    so3_right_jacobian_inv,
)

from .banded import (  # noqa: F401  (bridge_frames: this module's API, shared with the hands)
    add_second_differences,
    bridge_frames,
    overlapping_pieces,
    runs_of,
    solve_banded_spd,
    spread_windows,
    zero_blocks,
)
from .object_solve import ObjectSolution, solve_object

#: Huber threshold of a marker residual, in units of the marker noise
HUBER_K = 3.0
#: cross-validation grid of the process-noise factor (log-spaced)
CV_FACTORS = np.geomspace(0.1, 10.0, 5)
#: the cross-validation's frames in a long sequence: windows of CV_WINDOW frames over CV_SHARE of it, at most
#: CV_WINDOWS; the final solve in overlapping pieces (the memory of one piece)
CV_SHARE, CV_WINDOW, CV_WINDOWS = 0.25, 1200, 4
SEQUENCE_PIECE, SEQUENCE_OVERLAP = 8192, 240


@dataclass(frozen=True)
class SequenceConfig:
    """Settings of the sequence estimate.

    bridge_s : longest run of unsolvable frames bridged, seconds (longer runs stay invalid)
    iterations : Gauss-Newton iterations of the final solve (and of each cross-validation solve, cv_iterations)
    process : None (from the data), or a fixed (rot rad/s^2, centre m/s^2, arti rad/s^2) acceleration std
    factor : None (cross-validation), or a fixed factor on the moment estimate of the process noise
    """

    bridge_s: float = 0.25
    iterations: int = 4
    cv_iterations: int = 2
    process: tuple | None = None
    factor: float | None = None
    cv_holdout: int = 10


@dataclass(frozen=True)
class ObjectModel:
    """The marker model of an object: q_m(w) = alpha_m + cos(w) beta_m + sin(w) gamma_m (canonical, metres;
    beta = gamma = 0 on the base), and the centre c whose motion the prior reads."""
    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    centre: np.ndarray
    articulated: bool

    def points(self, w):
        """(T,) radians -> q (T, M, 3) and dq/dw (T, M, 3)."""
        c, s = np.cos(w)[:, None, None], np.sin(w)[:, None, None]
        return self.alpha + c * self.beta + s * self.gamma, c * self.gamma - s * self.beta


def object_model(obj, calib) -> ObjectModel:
    """The ObjectModel of obj's markers, in obj.marker_labels order (calib None for a rigid object)."""
    X = np.asarray(obj.marker_positions, dtype=np.float64).copy()
    m = obj.part_mask("moving")
    alpha, beta, gamma = X.copy(), np.zeros_like(X), np.zeros_like(X)
    articulated = not obj.is_rigid and bool(m.any())
    if articulated:
        if calib is None:
            raise ArticapError(f"object {obj.name} has a moving part: the sequence estimate needs its axis calibration")
        rest = X[m]
        for k, lab in enumerate(obj.labels_of("moving")):
            if lab in getattr(calib, "moving_rest", {}):
                rest[k] = calib.moving_rest[lab]
        p = np.asarray(calib.axis_point, dtype=np.float64)
        d = np.asarray(calib.axis_direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        v = rest - p
        along = (v @ d)[:, None] * d
        alpha[m], beta[m], gamma[m] = p + along, v - along, np.cross(d, v)
        X[m] = rest
    return ObjectModel(alpha=alpha, beta=beta, gamma=gamma, centre=X.mean(axis=0), articulated=articulated)


# -- the cost's pieces ----------------------------------------------------------------------------------

def _residuals(model, R, t, w, x):
    """e (T, M, 3) = R q(w) + t - x, and R q, R dq/dw (T, M, 3)."""
    q, dq = model.points(w)
    Rq = np.matmul(q, R.transpose(0, 2, 1))
    return Rq + t[:, None] - x, Rq, np.matmul(dq, R.transpose(0, 2, 1))


def _normal(e, Rq, Rdq, u):
    """Normal equations H (T, 7, 7), g (T, 7) of sum_m u |e|^2 under the update R <- exp(dr) R, t <- t + dt,
    w <- w + dw: a marker's Jacobian is [-[R q]x, I, R dq/dw]. e, Rq, Rdq (T, M, 3) ; u (T, M) weights."""
    T = len(e)
    uRq = u[..., None] * Rq
    ue = u[..., None] * e
    H = np.empty((T, 7, 7))
    S = uRq.sum(axis=1)
    rr = (uRq * Rq).sum(axis=(1, 2))
    H[:, :3, :3] = rr[:, None, None] * np.eye(3) - np.matmul(uRq.transpose(0, 2, 1), Rq)
    H[:, :3, 3:6] = skew(S)
    H[:, 3:6, 3:6] = u.sum(axis=1)[:, None, None] * np.eye(3)
    H[:, :3, 6] = np.cross(uRq, Rdq).sum(axis=1)
    H[:, 3:6, 6] = (u[..., None] * Rdq).sum(axis=1)
    H[:, 6, 6] = (u[..., None] * Rdq * Rdq).sum(axis=(1, 2))
    H[:, 3:6, :3] = H[:, :3, 3:6].transpose(0, 2, 1)
    H[:, 6, :6] = H[:, :6, 6]
    g = np.empty((T, 7))
    g[:, :3] = np.cross(Rq, ue).sum(axis=1)
    g[:, 3:6] = ue.sum(axis=1)
    g[:, 6] = (Rdq * ue).sum(axis=(1, 2))
    return H, g


def _left_jacobian_inv(phi):
    return so3_right_jacobian_inv(-phi)


def _prior_terms(model, R, t, w, weights, blocks, grad):
    """Add the motion prior (weights (T-2, 3): 1/variance of the rotation, centre and articulation second
    differences per triple, 0 where a triple is not estimated) to blocks/grad; -> its cost."""
    T = len(t)
    if T < 3:
        return 0.0
    Q = np.matmul(R[1:], R[:-1].transpose(0, 2, 1))           # R_{t+1} R_t^T
    phi = matrix_to_axis_angle(Q)                               # spatial angular step
    A = _left_jacobian_inv(phi)                                 # d phi / d dr_{t+1}
    B = -np.matmul(A, Q)                                        # d phi / d dr_t
    r = phi[1:] - phi[:-1]
    cost = add_second_differences(blocks, grad, r, (-B[:-1], B[1:] - A[:-1], A[1:]), np.arange(3), weights[:, 0])
    # the centre c_t = R_t c + t_t: d c_t = -[R_t c]x dr + dt
    Rc = R @ model.centre
    ct = Rc + t
    Jc = np.concatenate([-skew(Rc), np.broadcast_to(np.eye(3), (T, 3, 3))], axis=2)   # (T, 3, 6)
    r = ct[:-2] - 2 * ct[1:-1] + ct[2:]
    cost += add_second_differences(blocks, grad, r, (Jc[:-2], -2 * Jc[1:-1], Jc[2:]), np.arange(6), weights[:, 1])
    if model.articulated:
        r = (w[:-2] - 2 * w[1:-1] + w[2:])[:, None]
        one = np.ones((T - 2, 1, 1))
        cost += add_second_differences(blocks, grad, r, (one, -2 * one, one), np.array([6]), weights[:, 2])
    return cost


def _robust_weights(e, used, sigma, k):
    """Huber IRLS weights (T, M) of the residuals e (T, M, 3) over the used samples, 1/sigma^2 scaled."""
    n = np.sqrt((e * e).sum(axis=2))
    return np.where(used, np.minimum(1.0, k * sigma / np.maximum(n, 1e-300)), 0.0) / sigma**2


def _huber_cost(e, used, sigma, k):
    n = np.sqrt((e * e).sum(axis=2)) / sigma
    rho = n * n if np.isinf(k) else np.where(n <= k, n * n, 2 * k * n - k * k)
    return float(np.where(used, rho, 0.0).sum())


def refine_sequence(model, R, t, w, x, used, sigma, weights, active, *, iterations: int = 4,
                    huber: float = HUBER_K):
    """Damped Gauss-Newton of the whole sequence's cost (module docstring) from R (T, 3, 3), t (T, 3),
    w (T,) -> new R, t, w.

    model : ObjectModel ; x (T, M, 3) metres (any value where unused) ; used (T, M) bool ; sigma : metres
    weights (T-2, 3) : 1 / variance of the rotation, centre and articulation second differences of each
    frame triple (0: no prior there) ; active (T,) bool : the frames estimated (the others are held)
    huber : Huber threshold in units of sigma (inf: least squares)
    """
    free = np.array([True] * 6 + [model.articulated])
    lam = 1e-6
    cost = None
    e, Rq, Rdq = _residuals(model, R, t, w, x)
    for _ in range(iterations):
        u = _robust_weights(e, used, sigma, huber)
        H, g = _normal(e, Rq, Rdq, u)
        blocks = zero_blocks(len(t), 7)
        blocks[0] += H
        grad = g.copy()
        pc = _prior_terms(model, R, t, w, weights, blocks, grad)
        if cost is None:
            cost = _huber_cost(e, used, sigma, huber) + pc
        D = blocks[0]
        diag = np.einsum("tii->ti", D)
        scale = np.maximum(diag.mean(axis=1), 1e-12)
        fixed = ~active[:, None] | ~free[None, :]
        # fixed unknowns: an identity row; damping keeps an unseen direction of a frame finite
        D += (lam * np.maximum(diag, 1e-9 * scale[:, None]))[:, :, None] * np.eye(7)
        for k in range(1, 3):
            B = blocks[k]
            B[fixed[:-k]] = 0.0
            B.transpose(0, 2, 1)[fixed[k:]] = 0.0
        D[fixed] = 0.0
        D.transpose(0, 2, 1)[fixed] = 0.0
        D[:, np.arange(7), np.arange(7)] += np.where(fixed, 1.0, 0.0)
        grad[fixed] = 0.0
        step = -solve_banded_spd(blocks, grad)
        R1 = np.matmul(axis_angle_to_matrix(step[:, :3]), R)
        t1, w1 = t + step[:, 3:6], w + step[:, 6]
        e1, Rq1, Rdq1 = _residuals(model, R1, t1, w1, x)
        c1 = _huber_cost(e1, used, sigma, huber) + _prior_cost(model, R1, t1, w1, weights)
        if c1 <= cost:
            R, t, w, cost, e, Rq, Rdq = R1, t1, w1, c1, e1, Rq1, Rdq1
            lam = max(lam / 10, 1e-9)
        else:
            lam *= 100
    return R, t, w


def sequence_residuals(model, params, x, used, sigma, weights) -> np.ndarray:
    """The whole least-squares cost as one residual vector, written the obvious way (the reference the tests
    and the bench hold refine_sequence to). params (T, 7) [rotation vector, t, w]; the rest as
    refine_sequence. Its squared norm is the cost refine_sequence minimises with huber=inf."""
    R, t, w = axis_angle_to_matrix(params[:, :3]), params[:, 3:6], params[:, 6]
    if not model.articulated:
        w = np.zeros_like(w)
    e, _, _ = _residuals(model, R, t, w, x)
    out = [(e[used] / sigma).ravel()]
    if len(t) >= 3:
        phi = matrix_to_axis_angle(np.matmul(R[1:], R[:-1].transpose(0, 2, 1)))
        c = R @ model.centre + t
        sw = np.sqrt(weights)
        out += [(sw[:, :1] * (phi[1:] - phi[:-1])).ravel(), (sw[:, 1:2] * (c[:-2] - 2 * c[1:-1] + c[2:])).ravel()]
        if model.articulated:
            out.append(sw[:, 2] * (w[:-2] - 2 * w[1:-1] + w[2:]))
    return np.concatenate(out)


def _prior_cost(model, R, t, w, weights):
    if len(t) < 3:
        return 0.0
    phi = matrix_to_axis_angle(np.matmul(R[1:], R[:-1].transpose(0, 2, 1)))
    r = phi[1:] - phi[:-1]
    c = R @ model.centre + t
    rc = c[:-2] - 2 * c[1:-1] + c[2:]
    rw = w[:-2] - 2 * w[1:-1] + w[2:]
    out = (weights[:, 0] * (r * r).sum(axis=1) + weights[:, 1] * (rc * rc).sum(axis=1)).sum()
    if model.articulated:
        out += (weights[:, 2] * rw * rw).sum()
    return float(out)


# -- frames: which are estimated, which bridged ------------------------------------------------------

def _initial(sol, active):
    """Per-frame R, t, arti with the bridged frames interpolated (slerp, linear) from the valid ones."""
    from scipy.spatial.transform import Rotation, Slerp

    idx = np.flatnonzero(sol.valid)
    R, t, w = sol.R.copy(), sol.trans.copy(), sol.arti.copy()
    fill = np.flatnonzero(active & ~sol.valid)
    if len(fill) and len(idx) >= 2:
        R[fill] = Slerp(idx, Rotation.from_matrix(sol.R[idx]))(fill).as_matrix()
        for k in range(3):
            t[fill, k] = np.interp(fill, idx, sol.trans[idx, k])
        w[fill] = np.interp(fill, idx, sol.arti[idx])
    off = ~active
    R[off], t[off], w[off] = np.eye(3), 0.0, 0.0
    w = np.where(np.isfinite(w), w, 0.0)
    return R, t, w


# -- the weights from the data ---------------------------------------------------------------------------

def marker_noise(sol, unknowns: int) -> float:
    """Per-coordinate marker noise sigma (metres) from the per-frame residuals of the used samples, with the
    7 (6 for a rigid object) unknowns of each valid frame counted off the degrees of freedom."""
    r = np.where(sol.used, sol.marker_residual, 0.0)
    n_obs = 3 * int(sol.used.sum())
    dof = n_obs - unknowns * int(sol.valid.sum())
    if dof <= 0:
        return 3e-4
    return float(np.sqrt((r * r).sum() / dof))


def _per_frame_noise(model, sol, sigma):
    """Mean variance of the per-frame estimate's rotation, centre and articulation (from each valid frame's
    own normal matrix, sigma^2 H^-1), the noise the moment estimate takes off."""
    v = np.flatnonzero(sol.valid)
    v = v[:: max(1, len(v) // 20000)]              # a mean: 20 000 frames say as much as all
    e, Rq, Rdq = _residuals(model, sol.R[v], sol.trans[v], np.nan_to_num(sol.arti[v]), 0.0)
    H, _ = _normal(e, Rq, Rdq, sol.used[v].astype(float))
    if not model.articulated:
        H = H[:, :6, :6]
    H = H + 1e-12 * np.eye(H.shape[1])
    C = np.linalg.inv(H) * sigma**2
    Rc = sol.R[v] @ model.centre
    Jc = np.concatenate([-skew(Rc), np.broadcast_to(np.eye(3), (len(Rc), 3, 3))], axis=2)
    Cc = np.einsum("tab,tbc,tdc->tad", Jc, C[:, :6, :6], Jc)
    out = [np.trace(C[:, :3, :3], axis1=1, axis2=2).mean() / 3, np.trace(Cc, axis1=1, axis2=2).mean() / 3,
           C[:, 6, 6].mean() if model.articulated else 0.0]
    return np.array(out)


def moment_process_noise(model, sol, sigma):
    """Variance of the true second differences (per coordinate, per frame^2) of rotation, centre and
    articulation: that of the per-frame estimate's second differences minus 6 times its own noise variance
    (white noise's second difference), on consecutive valid frames; at least 2 % of the raw variance."""
    v = sol.valid
    ok = v[:-2] & v[1:-1] & v[2:]
    pf = _per_frame_noise(model, sol, sigma)
    R, t, w = sol.R, sol.trans, sol.arti
    with np.errstate(invalid="ignore"):
        phi = matrix_to_axis_angle(np.matmul(R[1:], R[:-1].transpose(0, 2, 1)))
        a_rot = (phi[1:] - phi[:-1])[ok]
        c = np.einsum("tij,j->ti", R, model.centre) + t
        a_c = (c[:-2] - 2 * c[1:-1] + c[2:])[ok]
        a_w = (w[:-2] - 2 * w[1:-1] + w[2:])[ok]
    out = []
    for a, noise in ((a_rot, pf[0]), (a_c, pf[1]), (a_w.reshape(-1, 1), pf[2])):
        if not len(a):
            out.append(np.nan)
            continue
        var = float((a * a).mean())
        out.append(max(var - 6 * noise, 0.02 * var, 1e-18))
    return np.array(out)


# -- the estimate ----------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SequenceReport:
    """What the estimate chose: sigma_mm (marker noise), process (3,) acceleration std of rotation (rad/s^2),
    centre (m/s^2) and articulation (rad/s^2), factor (the cross-validated factor on the moment estimate's
    variance), cv (factor -> held-out RMS error, mm), bridged (frames), invalid (frames)."""
    sigma_mm: float
    process: np.ndarray
    factor: float
    cv: dict
    bridged: int
    invalid: int

    def summary(self) -> dict:
        return {"sequence_sigma_mm": self.sigma_mm, "sequence_factor": self.factor,
                "sequence_process": [float(x) for x in self.process], "bridged": self.bridged}


def solve_object_sequence(obj, positions, calib=None, *, rate: float, outlier_mm: float = 3.0,
                          config: SequenceConfig = SequenceConfig(), per_frame: ObjectSolution | None = None):
    """The sequence estimate of an object's base pose and articulation -> (ObjectSolution, SequenceReport).

    obj, positions, calib, outlier_mm : as articap.solvers.object_solve.solve_object (positions (T, M, 3)
        metres in obj.marker_labels order, NaN where unseen) ; rate : Hz
    per_frame : the per-frame solution of the same markers (computed when None): the start, the inlier
        rule's first answer, the noise estimate and which frames are valid
    The solution carries bridged (T,) bool and uncertainty_mm (T,) (NaN outside bridged frames).
    """
    if not rate > 0:
        raise ArticapError(f"object {obj.name}: the sequence estimate needs the capture's rate, got {rate}")
    positions = np.asarray(positions, dtype=np.float64)
    sol = solve_object(obj, positions, calib=calib, outlier_mm=outlier_mm) if per_frame is None else per_frame
    model = object_model(obj, calib)
    T, M = sol.used.shape
    n_free = 7 if model.articulated else 6
    bridged = bridge_frames(sol.valid, int(np.floor(config.bridge_s * rate + 1e-9)))
    active = sol.valid | bridged
    if sol.valid.sum() < 3:
        return sol, SequenceReport(sigma_mm=float("nan"), process=np.full(3, np.nan), factor=float("nan"),
                                   cv={}, bridged=0, invalid=int(T - sol.valid.sum()))
    seen = finite3(positions)
    x = np.where(seen[..., None], positions, 0.0)
    sigma = max(marker_noise(sol, n_free), 2e-5)
    base_var = moment_process_noise(model, sol, sigma)
    if config.process is not None:
        base_var = (np.asarray(config.process, dtype=np.float64) / rate**2) ** 2
    base_var = np.where(np.isfinite(base_var), base_var, 1.0)
    triple = active[:-2] & active[1:-1] & active[2:]
    R0, t0, w0 = _initial(sol, active)
    # the first inliers: the per-frame rule's on valid frames, every seen sample on bridged ones
    used = np.where(sol.valid[:, None], sol.used, seen & bridged[:, None])

    def weights(factor):
        return triple[:, None] / (factor * base_var)[None, :]

    cv = {}
    factor = config.factor
    if factor is None and config.process is None:
        # held-out samples on a fixed pattern (a stage is a pure function: no random state)
        sub = np.flatnonzero(spread_windows(T, CV_SHARE, CV_WINDOW, CV_WINDOWS))
        act = active[sub]
        joined = np.diff(sub) == 1                    # no prior across the joins of two windows
        tri = act[:-2] & act[1:-1] & act[2:] & joined[:-1] & joined[1:]
        hold = (sub[:, None] * 7 + np.arange(M)[None, :] * 3) % config.cv_holdout == 0
        hold &= used[sub] & sol.valid[sub, None]
        train = used[sub] & ~hold
        xs = x[sub]
        Rk, tk, wk = R0[sub], t0[sub], w0[sub]
        for f in CV_FACTORS[::-1]:                    # strong to weak prior: each solve starts from the last
            Rk, tk, wk = refine_sequence(model, Rk, tk, wk, xs, train, sigma, tri[:, None] / (f * base_var)[None, :],
                                         act, iterations=config.cv_iterations)
            q, _ = model.points(wk)
            pred = np.einsum("tij,tmj->tmi", Rk, q) + tk[:, None]
            d = np.linalg.norm(pred - xs, axis=2)[hold]
            d = d[d < outlier_mm / 1000.0]
            cv[float(f)] = float(1000 * np.sqrt((d * d).mean()))
        factor = min(cv, key=cv.get)
    elif factor is None:
        factor = 1.0
    W = weights(factor)
    R, t, w = _refine_pieces(model, R0, t0, w0, x, used, sigma, W, active, config.iterations)
    # inliers judged against the estimate (a sample the per-frame rule dropped may come back), then again
    thr = outlier_mm / 1000.0
    q, _ = model.points(w)
    res = np.linalg.norm(np.einsum("tij,tmj->tmi", R, q) + t[:, None] - x, axis=2)
    new_used = seen & (res <= thr) & active[:, None]
    if (new_used != used).any():
        used = new_used
        R, t, w = _refine_pieces(model, R, t, w, x, used, sigma, W, active, 2)
        q, _ = model.points(w)
        res = np.linalg.norm(np.einsum("tij,tmj->tmi", R, q) + t[:, None] - x, axis=2)
    unc = _bridge_uncertainty(model, R, t, w, used, sigma, W, active, bridged)
    out = _solution(obj, sol, R, t, w, active, bridged, res, seen, used, unc, model.articulated)
    report = SequenceReport(sigma_mm=1000 * sigma, process=np.sqrt(factor * base_var) * rate**2, factor=float(factor),
                            cv=cv, bridged=int(bridged.sum()), invalid=int((~active).sum()))
    return out, report


def _refine_pieces(model, R, t, w, x, used, sigma, W, active, iterations):
    """refine_sequence over overlapping pieces of a long sequence (articap.solvers.banded.overlapping_pieces)."""
    R2, t2, w2 = R.copy(), t.copy(), w.copy()
    for lo, hi, a, b in overlapping_pieces(len(t), SEQUENCE_PIECE, SEQUENCE_OVERLAP):
        sl = slice(lo, hi)
        Rp, tp, wp = refine_sequence(model, R[sl], t[sl], w[sl], x[sl], used[sl], sigma, W[lo:max(hi - 2, lo)],
                                     active[sl], iterations=iterations)
        k = slice(a - lo, b - lo)
        R2[a:b], t2[a:b], w2[a:b] = Rp[k], tp[k], wp[k]
    return R2, t2, w2


def _solution(obj, sol, R, t, w, active, bridged, res, seen, used, unc, articulated):
    nan = np.nan
    R = np.where(active[:, None, None], R, nan)
    t = np.where(active[:, None], t, nan)
    arti = np.where(active, w if articulated else 0.0, nan)
    resid = np.where(seen & active[:, None], res, nan)
    used = used & active[:, None]
    n = used.sum(axis=1)
    r2 = np.where(used, res, 0.0) ** 2
    rms = np.where(active & (n > 0), 1000 * np.sqrt(r2.sum(axis=1) / np.maximum(n, 1)), nan)
    return replace(sol, arti=arti, rot=matrix_to_axis_angle(R), R=R, trans=t, valid=sol.valid.copy(),
                   base_valid=sol.base_valid | bridged, residual_mm=rms, marker_residual=resid, used=used,
                   rejected=seen & ~used & active[:, None], bridged=bridged, uncertainty_mm=unc,
                   per_frame=np.column_stack([sol.arti, sol.rot, sol.trans]))


def _bridge_uncertainty(model, R, t, w, used, sigma, W, active, bridged, pad: int = 30):
    """(T,) RMS over the object's markers of the standard deviation of their positions (mm) in bridged frames
    (NaN elsewhere): the posterior covariance of each bridged run from its normal matrix over the run and
    `pad` frames either side (conditioned on the frames beyond: a slight underestimate, the padding frames
    being well observed), by the same banded solve on the run's unit vectors."""
    T = len(t)
    out = np.full(T, np.nan)
    if not bridged.any():
        return out
    n = 7 if model.articulated else 6
    for a, b in zip(*runs_of(bridged)):           # a loop over gaps
        lo, hi = max(a - pad, 0), min(b + pad, T)
        sl = slice(lo, hi)
        L = hi - lo
        e, Rq, Rdq = _residuals(model, R[sl], t[sl], w[sl], 0.0)
        H, _ = _normal(e, Rq, Rdq, used[sl].astype(float) / sigma**2)
        blocks = zero_blocks(L, 7)
        blocks[0] += H
        act = active[sl]
        Wk = W[lo:lo + max(L - 2, 0)] * (act[:-2] & act[1:-1] & act[2:])[:, None]
        _prior_terms(model, R[sl], t[sl], w[sl], Wk, blocks, np.zeros((L, 7)))
        if not model.articulated:
            blocks[0][:, 6, :] = blocks[0][:, :, 6] = 0.0
            blocks[0][:, 6, 6] = 1.0
            for B in blocks[1:]:
                B[:, 6, :] = B[:, :, 6] = 0.0
        diag = np.einsum("tii->ti", blocks[0])
        blocks[0] += (1e-9 * diag.mean() + 1e-12 * diag)[:, :, None] * np.eye(7)
        k = b - a
        rhs = np.zeros((L, 7, 7 * k))
        f = np.arange(k)
        for c in range(7):
            rhs[a - lo + f, c, 7 * f + c] = 1.0
        C = solve_banded_spd(blocks, rhs)                    # (L, 7, 7k): the columns of the run
        Cf = C[a - lo:b - lo].reshape(k, 7, k, 7)[f, :, f, :][:, :n, :n]   # each run frame's own (n, n) block
        e, Rq, Rdq = _residuals(model, R[a:b], t[a:b], w[a:b], 0.0)
        J = np.concatenate([-skew(Rq), np.broadcast_to(np.eye(3), Rq.shape + (3,)), Rdq[..., None]], axis=3)[..., :n]
        var = np.einsum("kmab,kbc,kmac->km", J, Cf, J)
        out[a:b] = 1000 * np.sqrt(var.mean(axis=1))
    return out
