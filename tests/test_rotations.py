import numpy as np
from scipy.spatial.transform import Rotation

from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotate_about_axis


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
