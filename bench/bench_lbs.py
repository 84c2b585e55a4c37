"""Analytic marker Jacobian (articap.solvers.lbs.forward_with_jacobian) against central finite differences of
the same forward pass, on the open hand: 200 frames x 20 marker vertices, d points / d [pose, trans].

Prints the time of each and the ratio; exits 1 if the two Jacobians disagree (relative 1e-5)."""
import sys
import time

import numpy as np

from articap.solvers.lbs import forward_with_jacobian
from articap.solvers.open_hand import open_hand


def finite_difference(model, pose, trans, ids, h=1e-6):
    x = np.concatenate([pose, trans], axis=1)
    cols = []
    for i in range(x.shape[1]):
        e = np.zeros(x.shape[1])
        e[i] = h
        plus, _ = forward_with_jacobian(model, (x + e)[:, :48], None, (x + e)[:, 48:], ids)
        minus, _ = forward_with_jacobian(model, (x - e)[:, :48], None, (x - e)[:, 48:], ids)
        cols.append((plus - minus) / (2 * h))
    return np.stack(cols, axis=-1)


def main() -> int:
    rng = np.random.default_rng(0)
    model = open_hand("right", flat_hand_mean=False)
    T = 200
    pose = rng.normal(scale=0.3, size=(T, 48))
    trans = rng.normal(scale=0.1, size=(T, 3))
    ids = np.linspace(0, model.n_vertices - 1, 20).astype(int)
    t0 = time.perf_counter()
    _, jac = forward_with_jacobian(model, pose, None, trans, ids)
    t_analytic = time.perf_counter() - t0
    t0 = time.perf_counter()
    num = finite_difference(model, pose, trans, ids)
    t_fd = time.perf_counter() - t0
    err = np.abs(jac - num).max() / np.abs(num).max()
    print(f"analytic Jacobian   {t_analytic * 1e3:8.1f} ms  ({T} frames x {len(ids)} markers x 51 columns)")
    print(f"finite differences  {t_fd * 1e3:8.1f} ms  (102 forward passes)")
    print(f"speed-up            {t_fd / t_analytic:8.1f} x ; max relative difference {err:.1e}")
    return 0 if err < 1e-5 else 1


if __name__ == "__main__":
    sys.exit(main())
