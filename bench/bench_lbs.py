"""Analytic marker Jacobian (articap.solvers.kinematics.jacobian, the one the fitter uses) against central
finite differences of the same forward pass, on the open hand: 200 frames x 20 marker vertices,
d points / d [local rotation increments, trans] (R_j <- R_j exp([delta_j]x)).

Prints the time of each and the ratio; exits 1 if the two Jacobians disagree (relative 1e-5).

Then the open body (articap.solvers.open_body, 13 380 vertices, 54 joints): frames/s of lbs.forward over
every vertex and of lbs.forward_points for 50 markers, each as a ratio to the open hand's lbs.forward
(778 vertices, 16 joints) timed in the same process, and to 120 Hz real time."""
import sys
import time

import numpy as np

from articap.geometry.rotations import axis_angle_to_matrix
from articap.solvers.kinematics import chain, jacobian, positions, skin_points, vertex_kinematics
from articap.solvers.lbs import forward, forward_points
from articap.solvers.marker_solve import apply_step
from articap.solvers.open_body import open_body
from articap.solvers.open_hand import open_hand


def analytic(kin, R, t):
    """Points and their Jacobian, as one LM iteration of the fitter computes them."""
    Rg, o = chain(kin.parents, kin.J_rest, R, t)
    x, xk, _ = skin_points(kin, R, Rg, o)
    return x, jacobian(kin, R, Rg, o, xk)


def finite_difference(kin, R, t, h=1e-6):
    n = 3 * R.shape[1] + 3
    cols = []
    for i in range(n):
        d = np.zeros((len(R), n))
        d[:, i] = h
        cols.append((positions(kin, *apply_step(R, t, d)) - positions(kin, *apply_step(R, t, -d))) / (2 * h))
    return np.stack(cols, axis=-1)


def main() -> int:
    rng = np.random.default_rng(0)
    model = open_hand("right", flat_hand_mean=False)
    T = 200
    pose = rng.normal(scale=0.3, size=(T, 48))
    trans = rng.normal(scale=0.1, size=(T, 3))
    ids = np.linspace(0, model.n_vertices - 1, 20).astype(int)
    kin = vertex_kinematics(model, ids)
    R = axis_angle_to_matrix((pose + model.pose_mean).reshape(T, 16, 3))
    # best of 3 each, interleaved: single shots of 20 ms on a shared machine are mostly its noise
    t_analytic = t_fd = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        _, jac = analytic(kin, R, trans)
        t_analytic = min(t_analytic, time.perf_counter() - t0)
        t0 = time.perf_counter()
        num = finite_difference(kin, R, trans)
        t_fd = min(t_fd, time.perf_counter() - t0)
    err = np.abs(jac - num).max() / np.abs(num).max()
    print(f"analytic Jacobian   {t_analytic * 1e3:8.1f} ms  ({T} frames x {len(ids)} markers x 51 columns)")
    print(f"finite differences  {t_fd * 1e3:8.1f} ms  (102 forward passes)")
    print(f"speed-up            {t_fd / t_analytic:8.1f} x ; max relative difference {err:.1e}")
    bench_body(rng)
    return 0 if err < 1e-5 else 1


def _fps(f, frames: int) -> float:
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return frames / best


def bench_body(rng) -> None:
    t0 = time.perf_counter()
    body = open_body()
    load = time.perf_counter() - t0
    hand = open_hand("right")
    T = 100
    pose = rng.normal(scale=0.2, size=(T, 3 * body.n_joints))
    hand_pose = rng.normal(scale=0.2, size=(T, 48))
    ids = np.linspace(0, body.n_vertices - 1, 50).astype(int)
    pts, w = body.v_template[ids], body.weights[ids]
    base = _fps(lambda: forward(hand, hand_pose), T)
    verts = _fps(lambda: forward(body, pose), T)
    marks = _fps(lambda: forward_points(body, pose, None, None, pts, w), T)
    print(f"open body load      {load:8.2f} s   (first call in this process; cached after)")
    print(f"open hand forward   {base:8.0f} frames/s (778 vertices; the baseline)")
    print(f"open body forward   {verts:8.0f} frames/s ({body.n_vertices} vertices): {verts / base:.3f} x the hand, "
          f"{verts / 120:.1f} x real time at 120 Hz")
    print(f"open body 50 points {marks:8.0f} frames/s (forward_points): {marks / base:.2f} x the hand, "
          f"{marks / 120:.0f} x real time at 120 Hz")


if __name__ == "__main__":
    sys.exit(main())
