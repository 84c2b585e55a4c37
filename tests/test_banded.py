import numpy as np
import pytest
from scipy.linalg import solveh_banded

from articap.solvers.banded import (
    add_second_differences,
    banded_matvec,
    dense,
    solve_banded_spd,
    to_upper_banded,
    zero_blocks,
)


def _random_blocks(rng, T, n):
    """A random SPD block-banded matrix (two blocks each side) as blocks, and dense."""
    H = np.zeros((T * n, T * n))
    for t in range(T):
        lo = max(0, t - 2)
        A = rng.normal(size=(3 * n, (t - lo + 1) * n))
        H[lo * n:(t + 1) * n, lo * n:(t + 1) * n] += A.T @ A
    H += 0.1 * np.eye(T * n)
    blocks = zero_blocks(T, n)
    for k in range(3):
        for t in range(T - k):
            blocks[k][t] = H[t * n:(t + 1) * n, (t + k) * n:(t + k + 1) * n]
    return blocks, H


@pytest.mark.parametrize("T,n", [(1, 7), (2, 3), (40, 7), (12, 20)])   # 20: the block Cholesky
def test_banded_cholesky_solves_like_numpy_and_lapack(rng, T, n):
    blocks, H = _random_blocks(rng, T, n)
    np.testing.assert_array_equal(dense(blocks), H)
    b = rng.normal(size=(T, n))
    x = solve_banded_spd(blocks, b)
    np.testing.assert_allclose(x.ravel(), np.linalg.solve(H, b.ravel()), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(x.ravel(), solveh_banded(to_upper_banded(blocks), b.ravel()), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(banded_matvec(blocks, x), b, atol=1e-9)
    many = rng.normal(size=(T, n, 4))                  # several right-hand sides at once
    np.testing.assert_allclose(solve_banded_spd(blocks, many).reshape(T * n, 4), np.linalg.solve(H, many.reshape(T * n, 4)),
                               rtol=1e-9, atol=1e-12)


def test_a_matrix_that_is_not_positive_definite_is_refused(rng):
    blocks, _ = _random_blocks(rng, 5, 2)
    blocks[0][2] = -np.eye(2)
    with pytest.raises(ValueError, match="positive definite"):
        solve_banded_spd(blocks, np.ones((5, 2)))


def test_overlapping_pieces_keep_every_frame_once():
    from articap.solvers.banded import overlapping_pieces

    assert overlapping_pieces(50, 100, 10) == [(0, 50, 0, 50)]
    pieces = overlapping_pieces(1000, 300, 40)
    kept = np.concatenate([np.arange(a, b) for _, _, a, b in pieces])
    np.testing.assert_array_equal(kept, np.arange(1000))
    for lo, hi, a, b in pieces:
        assert hi - lo <= 300 and lo <= a and b <= hi
        assert (a == 0 or a - lo == 40) and (b == 1000 or hi - b == 40)


def test_second_differences_term_is_the_gauss_newton_form_of_its_cost(rng):
    T, n = 9, 4
    r = rng.normal(size=(T - 2, 2))
    J = [rng.normal(size=(T - 2, 2, 2)) for _ in range(3)]
    w = rng.uniform(0.5, 2.0, T - 2)
    cols = np.array([1, 3])
    blocks, grad = zero_blocks(T, n), np.zeros((T, n))
    cost = add_second_differences(blocks, grad, r, J, cols, w)
    # the same term with a dense Jacobian
    Jd = np.zeros(((T - 2) * 2, T * n))
    for k in range(T - 2):
        for i in range(3):
            Jd[2 * k:2 * k + 2, (k + i) * n + cols] = J[i][k]
    Wd = np.repeat(w, 2)
    np.testing.assert_allclose(dense(blocks), Jd.T @ (Wd[:, None] * Jd), atol=1e-12)
    np.testing.assert_allclose(grad.ravel(), Jd.T @ (Wd * r.ravel()), atol=1e-12)
    assert cost == pytest.approx(float((Wd * r.ravel() ** 2).sum()))
