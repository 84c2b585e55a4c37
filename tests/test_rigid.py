import numpy as np
from conftest import rigid_scene
from scipy.spatial.transform import Rotation

from articap.geometry.kabsch import fit_rigid, to_canonical
from articap.solvers.rigid import fill_from_rigid, solve_rigid


def test_outlier_marker_is_dropped_for_that_frame_and_reported(rng):
    src, tgt, R, t = rigid_scene(rng, T=100, M=5, noise=0.0003)
    tgt[10, 2] += [0.02, 0, 0]     # a 2 cm swap-like error
    tgt[40, 0] += [0, 0.006, 0]    # 6 mm
    sol = solve_rigid(src, tgt)
    assert sol.rejected[10, 2] and sol.rejected[40, 0]
    assert sol.rejected.sum() == 2
    ang = Rotation.from_matrix(sol.R[[10, 40]] @ R[[10, 40]].transpose(0, 2, 1)).magnitude()
    assert np.degrees(ang).max() < 0.5
    np.testing.assert_allclose(sol.t[[10, 40]], t[[10, 40]], atol=0.0007)  # 0.7 mm
    assert np.nanmax(sol.rms_mm) < 1.0
    assert sol.residual[10, 2] > 0.015   # still reported against the solved body


def test_four_markers_one_bad_keeps_frame_valid_three_markers_cannot_reject(rng):
    src, tgt, R, t = rigid_scene(rng, T=2, M=4, noise=0.0002)
    tgt[0, 1] += [0.0, 0.0, 0.015]
    sol = solve_rigid(src, tgt)
    assert sol.rejected[0, 1] and sol.valid.all()
    src3, tgt3 = src[:3], tgt[:, :3]
    sol3 = solve_rigid(src3, tgt3)
    assert not sol3.rejected.any()


def test_gap_fill_puts_missing_markers_on_the_solved_body(rng):
    src, tgt, R, t = rigid_scene(rng, T=50, M=6)
    truth = tgt.copy()
    tgt[5:9, 1] = np.nan
    Rf, tf = fit_rigid(src, tgt)
    filled, mask = fill_from_rigid(src, tgt, Rf, tf)
    assert mask.sum() == 4 and mask[5:9, 1].all()
    np.testing.assert_allclose(filled, truth, atol=1e-10)
    np.testing.assert_allclose(to_canonical(Rf, tf, filled), np.broadcast_to(src, filled.shape), atol=1e-10)
