"""Plane, circle and line fits (geometry.fits): exact and noisy arcs, the angle wrap, lines."""
import numpy as np

from articap.geometry.fits import fit_circle_2d, fit_circle_3d, fit_line, line_distance_at
from articap.geometry.rotations import rotate_about_axis


def test_circle_fit_on_a_short_noisy_arc_recovers_centre_and_radius(rng):
    a = np.radians(np.linspace(0, 25, 300))
    c, r = np.array([0.3, -0.2]), 0.08
    xy = c + r * np.c_[np.cos(a), np.sin(a)] + rng.normal(scale=0.0003, size=(300, 2))
    cc, rr = fit_circle_2d(xy)
    assert np.linalg.norm(cc - c) < 0.002 and abs(rr - r) < 0.002   # 2 mm on a 25 degree arc


def test_circle_3d_exact_centre_normal_and_arc(rng):
    p, d = np.array([0.02, 0.05, 0.1]), np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    x0 = p + np.array([0.0, 0.03, 0.12])
    pts = rotate_about_axis(x0[None], p, d, np.radians(np.linspace(0, 120, 50)))[:, 0]
    c = fit_circle_3d(pts)
    assert abs(abs(c.normal @ d) - 1) < 1e-12
    np.testing.assert_allclose(np.cross(c.centre - p, d), 0, atol=1e-12)
    assert c.rms < 1e-12 and abs(np.degrees(c.arc) - 120) < 1e-6


def test_circle_arc_across_the_angle_wrap_with_a_wide_empty_gap():
    # two clusters of angles with 3.5 rad empty between them and the +-pi seam inside the arc
    a = np.concatenate([np.linspace(-3.1, -2.0, 20), np.linspace(1.5, 3.1, 20)])
    pts = np.c_[0.1 * np.cos(a), 0.1 * np.sin(a), np.zeros_like(a)] + [0.01, 0.02, 0.03]
    c = fit_circle_3d(pts)
    assert abs(c.arc - (2 * np.pi - 3.5)) < 1e-9          # was negative: unwrap broke the sorted order


def test_line_fit_through_points_on_a_line(rng):
    d = np.array([0.0, 0.6, 0.8])
    pts = np.array([0.1, 0.0, 0.0]) + np.linspace(-0.1, 0.1, 6)[:, None] * d
    c, dd, spread = fit_line(pts)
    assert abs(abs(dd @ d) - 1) < 1e-12 and spread > 0.05
    assert line_distance_at(c, dd, np.array([0.1, 0.0, 0.0]), d, np.zeros(3)) < 1e-12


def test_wrong_shapes_are_refused_naming_the_argument():
    import pytest

    from articap.geometry.fits import closest_point_on_line, fit_plane

    pts = np.random.default_rng(0).normal(size=(10, 3))
    with pytest.raises(ValueError, match=r"`points`.*\(N, 3\), got \(10, 2\)"):
        fit_plane(pts[:, :2])
    with pytest.raises(ValueError, match="`xy`"):
        fit_circle_2d(pts)
    with pytest.raises(ValueError, match="`points`"):
        fit_circle_3d(pts.T)
    with pytest.raises(ValueError, match="`points`"):
        fit_line(pts[:, :2])
    with pytest.raises(ValueError, match=r"`weights`.*\(10,\), got \(9,\)"):
        fit_line(pts, np.ones(9))
    with pytest.raises(ValueError, match="`direction`"):
        closest_point_on_line(np.zeros(3), np.ones(2), np.zeros(3))
    with pytest.raises(ValueError, match="`reference`"):
        closest_point_on_line(np.zeros(3), np.ones(3), np.zeros((2, 3)))
    for k, name in enumerate(("point_a", "dir_a", "point_b", "dir_b", "reference")):
        args = [np.ones(3)] * 5
        args[k] = np.ones(4)
        with pytest.raises(ValueError, match=f"`{name}`"):
            line_distance_at(*args)
