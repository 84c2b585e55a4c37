"""The batched rigid fit (geometry.kabsch): exact poses, the naive scipy reference, reflections, degenerate frames."""
import numpy as np
import pytest
from conftest import rigid_scene
from scipy.spatial.transform import Rotation

from articap.geometry.kabsch import apply_rigid, fit_rigid, fit_rigid_naive


def test_fit_rigid_recovers_exact_pose_one_and_many(rng):
    src, tgt, R, t = rigid_scene(rng)
    R2, t2 = fit_rigid(src, tgt)
    np.testing.assert_allclose(R2, R, atol=1e-10)
    np.testing.assert_allclose(t2, t, atol=1e-10)  # metres
    # one frame given as (1, M, 3), source per frame (T, M, 3)
    R1, t1 = fit_rigid(src[None], tgt[:1])
    np.testing.assert_allclose(R1[0], R[0], atol=1e-10)
    R3, _ = fit_rigid(np.broadcast_to(src, tgt.shape), tgt)
    np.testing.assert_allclose(R3, R, atol=1e-10)


def test_fit_rigid_matches_naive_scipy_loop_with_weights_and_gaps(rng):
    src, tgt, R, t = rigid_scene(rng, T=300, M=7, noise=0.0005)
    vis = rng.random((300, 7)) > 0.3
    tgt[~vis] = np.nan
    w = rng.uniform(0.2, 2.0, size=(300, 7)) * vis
    Ra, ta = fit_rigid(src, tgt, w)
    Rb, tb = fit_rigid_naive(src, tgt, w)
    ok = np.isfinite(tb[:, 0])
    assert ok.sum() > 200
    np.testing.assert_array_equal(np.isfinite(ta[:, 0]), ok)
    np.testing.assert_allclose(Ra[ok], Rb[ok], atol=1e-9)
    np.testing.assert_allclose(ta[ok], tb[ok], atol=1e-9)  # metres: 1e-6 mm


def test_fit_rigid_returns_a_rotation_not_a_reflection(rng):
    # a mirrored target: the best proper rotation, det +1
    src = rng.normal(scale=0.05, size=(8, 3))
    tgt = (src * np.array([1, 1, -1]))[None]
    R, t = fit_rigid(src, tgt)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(R[0] @ R[0].T, np.eye(3), atol=1e-12)


def test_too_few_or_collinear_markers_give_nan_never_a_guess(rng):
    src, tgt, R, t = rigid_scene(rng, T=3, M=5)
    tgt[0, 2:] = np.nan                       # 2 markers
    line = np.array([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.15, 0, 0.0005], [0.2, 0, 0]])
    tgt[1] = apply_rigid(R[1:2], t[1:2], line)[0]
    src2 = np.broadcast_to(src, tgt.shape).copy()
    src2[1] = line
    R2, t2 = fit_rigid(src2, tgt)
    assert np.isnan(R2[0]).all() and np.isnan(t2[1]).all()
    np.testing.assert_allclose(t2[2], t[2], atol=1e-10)


def test_fit_rigid_bad_shapes_are_bugs_not_user_errors():
    with pytest.raises(ValueError, match="target"):
        fit_rigid(np.zeros((4, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="source"):
        fit_rigid(np.zeros((5, 3)), np.zeros((2, 4, 3)))


def test_quaternion_and_svd_methods_agree_on_coplanar_markers_and_half_turns(rng):
    T, M = 400, 5
    src = rng.uniform(-0.1, 0.1, size=(M, 3))
    src[:, 2] = 0.0                                            # all markers on one face
    rv = Rotation.random(T, random_state=3).as_rotvec()
    rv[:50] *= np.pi / np.linalg.norm(rv[:50], axis=1, keepdims=True)   # exact half turns
    R = Rotation.from_rotvec(rv).as_matrix()
    tgt = apply_rigid(R, rng.normal(size=(T, 3)), src) + rng.normal(scale=0.0003, size=(T, M, 3))
    Rq, tq = fit_rigid(src, tgt)
    Rs, ts = fit_rigid(src, tgt, method="svd")
    np.testing.assert_allclose(Rq, Rs, atol=1e-9)
    np.testing.assert_allclose(tq, ts, atol=1e-10)              # metres
    np.testing.assert_allclose(np.linalg.det(Rq), 1.0, atol=1e-12)


def test_apply_and_undo_refuse_wrong_shapes_naming_the_argument(rng):
    from articap.geometry.kabsch import finite3, norm3, to_canonical

    src, tgt, R, t = rigid_scene(rng, T=5)
    for f in (apply_rigid, to_canonical):
        with pytest.raises(ValueError, match=r"`R`.*\(T, 3, 3\), got \(5, 3\)"):
            f(R[:, 0], t, src)
        with pytest.raises(ValueError, match=r"`t`.*\(5, 3\), got \(4, 3\)"):
            f(R, t[:4], src)
        with pytest.raises(ValueError, match="`points`"):
            f(R, t, src[:, :2])
        with pytest.raises(ValueError, match="`points`"):
            f(R, t, tgt[:4])   # 4 frames of points for 5 poses
    with pytest.raises(ValueError, match="`x`"):
        finite3(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="`v`"):
        norm3(np.zeros(4))
    with pytest.raises(ValueError, match="`weights`"):
        fit_rigid(src, tgt, np.ones((5, 2)))
