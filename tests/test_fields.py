"""Interaction fields against a dense nearest-vertex search."""
import numpy as np
from scipy.spatial.distance import cdist
from test_contact import grasps

from articap.solvers.contact import HandTrack
from articap.solvers.fields import interaction_fields


def test_fields_match_dense_nearest_vertex():
    hands, parts = grasps(5, 11)
    out = interaction_fields(hands, parts)
    assert set(out) == {f"{a}_{b}" for a in ("field", "index") for b in ("r2o", "l2o", "o2r", "o2l")}
    clamped = False
    for side, c in (("left", "l"), ("right", "r")):
        tr = hands[side]
        for f in range(5):
            if not tr.valid[f]:
                assert np.isnan(out[f"field_{c}2o"][f]).all() and (out[f"index_o2{c}"][f] == -1).all()
                continue
            obj = np.concatenate([parts[p].mesh.vertices @ parts[p].R[f].T + parts[p].t[f] for p in ("base", "moving")])
            D = cdist(tr.vertices[f], obj)
            np.testing.assert_allclose(out[f"field_{c}2o"][f], np.minimum(D.min(1), 0.1), atol=1e-7)
            np.testing.assert_allclose(out[f"field_o2{c}"][f], np.minimum(D.min(0), 0.1), atol=1e-7)
            np.testing.assert_allclose(D[np.arange(len(D)), out[f"index_{c}2o"][f]], D.min(1), atol=1e-12)
            np.testing.assert_allclose(D[out[f"index_o2{c}"][f], np.arange(D.shape[1])], D.min(0), atol=1e-12)
            clamped = clamped or (D.min(0) > 0.1).any()
    assert clamped  # clamped vertices keep their true nearest index (checked above)
    assert out["field_r2o"].dtype == np.float32 and out["index_r2o"].dtype == np.int32


def test_invalid_object_frames_and_a_missing_hand():
    hands, parts = grasps(3, 2)
    parts["moving"] = type(parts["moving"])(parts["moving"].mesh, parts["moving"].R, parts["moving"].t,
                                            np.array([1, 0, 1], bool))
    right = hands["right"]
    out = interaction_fields({"right": HandTrack(right.vertices, right.faces, np.ones(3, bool))}, parts)
    assert "field_l2o" not in out
    assert np.isnan(out["field_r2o"][1]).all() and (out["index_o2r"][1] == -1).all()
    assert not np.isnan(out["field_o2r"][[0, 2]]).any()
