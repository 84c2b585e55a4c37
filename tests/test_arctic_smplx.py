"""ARCTIC's <sequence>.smplx.npy from body.npz (articap.capture.formats.arctic): the layout ARCTIC's loader
reads (keys, per-frame shapes, float32, a pickled dict), a round trip, and one-line refusals. SMPL-X is
licensed and not in the test environment, so the arrays are synthetic SMPL-X-shaped body.npz arrays (55
joints), not a fitted SMPL-X body."""
import numpy as np
import pytest

from articap.capture.formats.arctic import SMPLX_NPY_POSES, read_smplx, smplx_dict, write_smplx
from articap.errors import ArticapError, CaptureFormatError

ARCTIC_SHAPES = {"transl": 3, "global_orient": 3, "body_pose": 63, "jaw_pose": 3, "leye_pose": 3, "reye_pose": 3,
                 "left_hand_pose": 45, "right_hand_pose": 45}


def _body(T=7, seed=0):
    rng = np.random.default_rng(seed)
    pose = rng.normal(scale=0.3, size=(T, 165))
    pose[3] = np.nan                                 # an invalid frame
    return {"body_pose": pose, "body_trans": rng.normal(size=(T, 3)), "body_shape": rng.normal(size=10),
            "body_fitting_err": rng.uniform(0.001, 0.003, T), "body_model": np.array("smplx:SMPLX_NEUTRAL.npz")}


def test_layout_is_arctics(tmp_path):
    body = _body()
    p = write_smplx(tmp_path / "s01_box_use_01.smplx.npy", body)
    d = np.load(p, allow_pickle=True).item()         # as ARCTIC's construct_loader reads it
    assert set(ARCTIC_SHAPES) <= set(d) and set(d) - set(ARCTIC_SHAPES) == {"betas", "fitting_err"}
    for k, n in ARCTIC_SHAPES.items():
        assert d[k].shape == (7, n) and d[k].dtype == np.float32, k
    assert d["betas"].shape == (10,) and d["betas"].dtype == np.float32
    # SMPL-X order: joint 20 (left wrist) is body_pose's joint 19, joint 25 (left_index1) the left hand's first
    assert np.array_equal(d["body_pose"][:, 57:60], body["body_pose"][:, 60:63].astype(np.float32), equal_nan=True)
    assert np.array_equal(d["left_hand_pose"][:, :3], body["body_pose"][:, 75:78].astype(np.float32), equal_nan=True)
    assert np.array_equal(d["right_hand_pose"][:, -3:], body["body_pose"][:, -3:].astype(np.float32), equal_nan=True)
    assert np.isnan(d["body_pose"][3]).all() and np.isfinite(d["body_pose"][[0, 1, 2, 4, 5, 6]]).all()
    assert np.allclose(d["fitting_err"], body["body_fitting_err"] * 1e3)   # millimetres, as mano.npy


def test_round_trip(tmp_path):
    body = _body(T=12, seed=3)
    back = read_smplx(write_smplx(tmp_path / "x.smplx.npy", body))
    ok = np.isfinite(body["body_pose"]).all(1)
    assert np.abs(back["body_pose_full"][ok] - body["body_pose"][ok]).max() < 1e-6   # float32
    assert np.abs(back["transl"] - body["body_trans"]).max() < 1e-6
    assert np.allclose(back["betas"], body["body_shape"], atol=1e-6)
    assert sum(n for _, n in SMPLX_NPY_POSES.values()) == 55


def test_refusals_name_the_file(tmp_path):
    open_body = dict(_body(), body_pose=np.zeros((7, 162)), body_model=np.array("open-body"))
    with pytest.raises(ArticapError, match=r"^seq/body.npz: an SMPL-X body has body_pose \(7, 165\)"):
        smplx_dict(open_body, "seq/body.npz")
    bad = tmp_path / "bad.smplx.npy"
    np.save(bad, np.array({"transl": np.zeros((3, 3))}, dtype=object), allow_pickle=True)
    with pytest.raises(CaptureFormatError, match="bad.smplx.npy: not ARCTIC's SMPL-X parameters"):
        read_smplx(bad)
    d = smplx_dict(_body())
    d["body_pose"] = d["body_pose"][:, :60]
    np.save(bad, np.array(d, dtype=object), allow_pickle=True)
    with pytest.raises(CaptureFormatError, match=r"bad.smplx.npy: body_pose has shape \(7, 60\)"):
        read_smplx(bad)
