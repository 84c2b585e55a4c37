"""ARCTIC exports resampled (articap.capture.formats.arctic): slerp against analytic motions, in degrees."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from articap.capture.formats.arctic import resample_mano, resample_object_rows, sample_rows
from articap.errors import ArticapError


def _angle_deg(a, b):
    return np.degrees((Rotation.from_rotvec(a).inv() * Rotation.from_rotvec(b)).magnitude())


def test_sample_rows_spans_the_capture_at_the_new_rate():
    assert np.allclose(sample_rows(600, 120.0, 30.0), np.arange(150) * 4)
    assert np.allclose(sample_rows(601, 120.0, 30.0)[-1], 600)           # the last row is hit exactly
    assert len(sample_rows(5, 100.0, 30.0)) == 2                         # 0 and 3.33 rows
    with pytest.raises(ArticapError, match="frame rates must be > 0"):
        sample_rows(10, 120.0, 0.0)


def test_a_constant_angular_velocity_turn_is_resampled_exactly():
    """Rotation about a fixed tilted axis at 90 deg/s, sampled at 120 Hz, resampled to 50 Hz (off the rows)."""
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    t = np.arange(240) / 120.0
    rows = np.zeros((240, 7), np.float32)
    rows[:, 0] = 0.3 * t
    rows[:, 1:4] = (Rotation.from_rotvec(np.radians(90) * t[:, None] * axis)
                    * Rotation.from_rotvec([0.2, -0.1, 0.4])).as_rotvec()
    rows[:, 4:] = 1000 * np.c_[t, 2 * t, -t]                             # mm
    low = resample_object_rows(rows, 120.0, 50.0)
    tk = np.arange(len(low)) / 50.0
    truth = (Rotation.from_rotvec(np.radians(90) * tk[:, None] * axis) * Rotation.from_rotvec([0.2, -0.1, 0.4])).as_rotvec()
    err = _angle_deg(low[:, 1:4].astype(float), truth)
    assert low.dtype == np.float32 and len(low) == 100
    assert err.max() < 1e-3                                              # float32 rows: measured ~1e-5 deg
    assert np.allclose(low[:, 0], 0.3 * tk, atol=1e-6) and np.allclose(low[:, 4], 1000 * tk, atol=1e-3)


def test_rotations_agree_with_scipy_slerp_on_a_random_motion(rng):
    key = Rotation.random(50, random_state=4)
    rot = Slerp(np.arange(50), key)(np.linspace(0, 49, 400))            # a smooth random path, 400 rows
    rows = np.zeros((400, 7))
    rows[:, 1:4] = rot.as_rotvec()
    low = resample_object_rows(rows, 120.0, 30.0)
    u = np.arange(len(low)) * 4.0
    ref = Slerp(np.arange(400), rot)(u).as_rotvec()
    assert _angle_deg(low[:, 1:4], ref).max() < 1e-9


def test_a_sample_beside_an_invalid_row_is_nan_and_one_on_a_valid_row_is_kept():
    rows = np.tile(np.arange(7, dtype=np.float64), (12, 1))
    rows[5] = np.nan
    out = resample_object_rows(rows, 120.0, 40.0)                       # rows 0, 3, 6, 9
    assert np.isfinite(out).all()                                       # on rows: row 5 is never needed
    out = resample_object_rows(rows, 120.0, 80.0)                       # rows 0, 1.5, 3, 4.5, 6, ...
    assert np.isnan(out[3]).all() and np.isfinite(out[[0, 1, 2, 4]]).all()   # 4.5 needs row 5


def test_mano_dict_pose_by_joint_slerp_shape_kept():
    T = 120
    t = np.arange(T) / 120.0
    axes = Rotation.random(16, random_state=9).as_rotvec()
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angle = np.radians(60) * t                                          # every joint turns 60 deg/s about its axis
    aa = angle[:, None, None] * axes[None]                              # (T, 16, 3)
    entry = {"rot": aa[:, 0].astype(np.float32), "pose": aa[:, 1:].reshape(T, 45).astype(np.float32),
             "trans": np.c_[t, t, t].astype(np.float32), "shape": np.arange(10, dtype=np.float32),
             "fitting_err": np.full(T, 2.5)}
    out = resample_mano({"right": entry}, 120.0, 30.0)["right"]
    tk = np.arange(30) / 30.0
    want = np.radians(60) * tk[:, None, None] * axes[None]
    got = np.concatenate([out["rot"][:, None], out["pose"].reshape(-1, 15, 3)], axis=1).astype(float)
    err = _angle_deg(got.reshape(-1, 3), want.reshape(-1, 3))
    assert out["pose"].shape == (30, 45) and out["pose"].dtype == np.float32 and err.max() < 1e-3
    assert np.array_equal(out["shape"], entry["shape"]) and np.allclose(out["fitting_err"], 2.5)
