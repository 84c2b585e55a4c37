import numpy as np
import pytest

from articap.geometry.rotations import axis_angle_to_matrix, rotate_about_axis
from articap.solvers.articulation import combine_angles, marker_angles, masked_median, solve_articulation, unwrap_valid

P = np.array([0.01, 0.07, 0.08])
D = np.array([-1.0, 0.0, 0.0])


def _rest(rng, K=5):
    return P + rng.uniform(-0.1, 0.1, size=(K, 3)) + np.array([0, -0.12, 0])


def test_marker_angles_are_right_handed_about_d_and_exact(rng):
    rest = _rest(rng)
    w = np.linspace(-3.0, 3.0, 13)
    can = rotate_about_axis(rest, P, D, w)
    ang = marker_angles(can, rest, P, D)
    np.testing.assert_allclose(ang, np.broadcast_to(w[:, None], ang.shape), atol=1e-12)
    # the same motion seen with the opposite direction is the opposite angle
    np.testing.assert_allclose(marker_angles(can, rest, P, -D), -ang, atol=1e-12)


def test_marker_on_the_axis_gives_no_angle(rng):
    rest = np.vstack([_rest(rng, 3), P + 0.05 * D])
    can = rotate_about_axis(rest, P, D, np.array([0.5]))
    ang = marker_angles(can, rest, P, D)
    assert np.isnan(ang[0, 3]) and np.isfinite(ang[0, :3]).all()


def test_masked_median_matches_nanmedian(rng):
    x = rng.normal(size=(500, 7))
    x[rng.random(x.shape) < 0.4] = np.nan
    x[3] = np.nan
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        ref = np.nanmedian(x, axis=1)
    np.testing.assert_allclose(masked_median(x), ref, equal_nan=True)


def test_combine_does_not_split_a_frame_near_pi():
    a = np.array([[np.pi - 0.01, -np.pi + 0.01, np.pi - 0.02, np.nan]])
    out = combine_angles(a)
    assert abs(abs(out[0]) - (np.pi - 0.01)) < 1e-9


def test_angles_past_pi_unwrap_across_gaps_and_start_on_the_open_branch():
    w = np.radians(np.linspace(100, 250, 200))          # opens past pi
    raw = np.angle(np.exp(1j * w))
    valid = np.ones(200, bool)
    valid[50:60] = False                                 # a gap shorter than half a turn of motion
    out = unwrap_valid(raw, valid)
    np.testing.assert_allclose(out[valid], w[valid], atol=1e-12)
    assert np.isnan(out[55])
    # a sequence that starts already open past pi stays on the positive branch
    late = unwrap_valid(np.angle(np.exp(1j * np.radians(np.linspace(200, 190, 20)))))
    np.testing.assert_allclose(np.degrees(late), np.linspace(200, 190, 20), atol=1e-9)


def test_solve_articulation_from_world_markers_with_noise_and_gaps(rng):
    T, K = 400, 5
    rest = _rest(rng, K)
    w = np.radians(np.linspace(0, 200, T))
    R = axis_angle_to_matrix(rng.normal(scale=0.5, size=(T, 3)))
    t = rng.normal(size=(T, 3))
    can = rotate_about_axis(rest, P, D, w)
    world = np.einsum("tij,tkj->tki", R, can) + t[:, None] + rng.normal(scale=0.0003, size=(T, K, 3))
    vis = rng.random((T, K)) > 0.05
    vis[100:110] = False                                  # nothing moving seen
    arti, valid, per = solve_articulation(world, vis, R, t, rest, P, D)
    assert not valid[100:110].any() and np.isnan(arti[100:110]).all()
    assert valid.sum() >= T - 10 - 2
    err = np.degrees(np.abs(arti[valid] - w[valid]))
    assert err.mean() < 0.2 and err.max() < 1.0           # degrees
    assert per.shape == (T, K)


def test_a_zero_axis_direction_is_a_value_error():
    with pytest.raises(ValueError, match="axis direction must be a finite non-zero vector"):
        marker_angles(np.zeros((2, 1, 3)), np.ones((1, 3)), P, np.zeros(3))


def test_solve_articulation_rejects_bad_shapes(rng):
    with pytest.raises(ValueError, match=r"Expected `rest` of shape \(4, 3\), got \(5, 3\)"):
        solve_articulation(np.zeros((3, 4, 3)), None, np.broadcast_to(np.eye(3), (3, 3, 3)), np.zeros((3, 3)),
                           np.zeros((5, 3)), P, D)
