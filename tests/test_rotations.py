import numpy as np
from scipy.spatial.transform import Rotation

from articap.geometry.rotations import (
    axis_angle_to_matrix,
    log_so3,
    matrix_to_axis_angle,
    rotate_about_axis,
    so3_right_jacobian,
    so3_right_jacobian_inv,
)


def test_axis_angle_matches_scipy_one_and_many(rng):
    v = rng.normal(size=(50, 3))
    v[0] = 0.0
    v[1] = 1e-10
    np.testing.assert_allclose(axis_angle_to_matrix(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(axis_angle_to_matrix(v[5]), Rotation.from_rotvec(v[5]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(axis_angle_to_matrix(matrix_to_axis_angle(axis_angle_to_matrix(v))),
                               axis_angle_to_matrix(v), atol=1e-10)


def test_rotate_about_axis_keeps_axis_points_and_distances(rng):
    p, d = np.array([0.1, 0.0, 0.2]), np.array([0.0, 0.0, 2.0])
    pts = rng.normal(size=(6, 3))
    out = rotate_about_axis(pts, p, d, np.linspace(0, 3, 7))
    assert out.shape == (7, 6, 3)
    np.testing.assert_allclose(rotate_about_axis(p + d, p, d, 1.3), p + d, atol=1e-12)
    r = lambda x: np.linalg.norm((x - p)[..., :2], axis=-1)
    np.testing.assert_allclose(r(out), np.broadcast_to(r(pts), (7, 6)), atol=1e-12)
    np.testing.assert_allclose(rotate_about_axis(np.array([[1.1, 0.0, 0.2]]), p, d, np.pi / 2), [[0.1, 1.0, 0.2]], atol=1e-12)


def test_matrix_to_axis_angle_matches_scipy_near_zero_and_near_pi_and_keeps_nan():
    r = Rotation.random(2000, random_state=4).as_rotvec()
    r[:10] *= 1e-7
    r[10:20] *= np.pi * 0.99999 / np.linalg.norm(r[10:20], axis=1, keepdims=True)
    R = Rotation.from_rotvec(r).as_matrix()
    R[5] = np.nan
    out = matrix_to_axis_angle(R)
    assert np.isnan(out[5]).all()
    ok = np.isfinite(out).all(axis=1)
    np.testing.assert_allclose(out[ok], r[ok], atol=1e-12)


def test_log_so3_inverts_rodrigues_including_near_pi(rng):
    v = rng.normal(size=(200, 3))
    v *= (rng.uniform(0, np.pi - 1e-6, 200) / np.linalg.norm(v, axis=1))[:, None]
    v[:3] = [[0, 0, 0], [1e-9, 0, 0], [0, np.pi - 1e-5, 0]]
    np.testing.assert_allclose(log_so3(axis_angle_to_matrix(v)), v, atol=1e-7)


def test_right_jacobians_match_finite_differences_and_invert_each_other(rng):
    """exp(phi + d) = exp(phi) exp(J_r d) and log(exp(phi) exp(delta)) = phi + J_r^-1 delta, to first
    order, on both branches (series below 1e-4 rad)."""
    phi = rng.normal(size=(6, 3))
    phi *= (rng.uniform(0.1, 2.5, 6) / np.linalg.norm(phi, axis=1))[:, None]  # below pi: log does not wrap
    phi[0] = 0.0
    phi[1] = [3e-5, -2e-5, 1e-5]
    phi[2] *= 2.8 / np.linalg.norm(phi[2])
    Jr, Jri = so3_right_jacobian(phi), so3_right_jacobian_inv(phi)
    np.testing.assert_allclose(Jr @ Jri, np.broadcast_to(np.eye(3), (6, 3, 3)), atol=1e-12)
    h = 1e-6
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        # right increment of exp(phi +- h e_a): log(exp(phi)^T exp(phi + h e_a)) / h -> J_r e_a
        num = (log_so3(np.swapaxes(axis_angle_to_matrix(phi), -1, -2) @ axis_angle_to_matrix(phi + e))
               - log_so3(np.swapaxes(axis_angle_to_matrix(phi), -1, -2) @ axis_angle_to_matrix(phi - e))) / (2 * h)
        np.testing.assert_allclose(Jr[..., a], num, atol=1e-8)
        num_inv = (log_so3(axis_angle_to_matrix(phi) @ axis_angle_to_matrix(e))
                   - log_so3(axis_angle_to_matrix(phi) @ axis_angle_to_matrix(-e))) / (2 * h)
        np.testing.assert_allclose(Jri[..., a], num_inv, atol=1e-8)



def test_wrong_shapes_are_refused_naming_the_argument():
    import pytest

    from articap.geometry.rotations import skew

    with pytest.raises(ValueError, match=r"`rotvec`.*\(\.\.\., 3\), got \(4,\)"):
        axis_angle_to_matrix(np.zeros(4))
    with pytest.raises(ValueError, match="`R`"):
        matrix_to_axis_angle(np.eye(4))
    with pytest.raises(ValueError, match="`R`"):
        log_so3(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="`v`"):
        skew(np.zeros((5, 2)))
    for f in (so3_right_jacobian, so3_right_jacobian_inv):
        with pytest.raises(ValueError, match="`phi`"):
            f(np.zeros((5, 4)))
    p, d = np.zeros(3), np.array([0.0, 0, 1])
    with pytest.raises(ValueError, match="`axis_point`"):
        rotate_about_axis(np.zeros((4, 3)), np.zeros(2), d, 0.5)
    with pytest.raises(ValueError, match="`axis_direction`"):
        rotate_about_axis(np.zeros((4, 3)), p, np.ones(4), 0.5)
    with pytest.raises(ValueError, match="`angle`"):
        rotate_about_axis(np.zeros((4, 3)), p, d, np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"`points`.*\(N, 3\) or \(7, N, 3\), got \(6, 4, 3\)"):
        rotate_about_axis(np.zeros((6, 4, 3)), p, d, np.zeros(7))   # 6 frames of points, 7 angles
    with pytest.raises(ValueError, match="`points`"):
        rotate_about_axis(np.zeros((4, 2)), p, d, 0.5)
