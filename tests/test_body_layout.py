"""Body marker layouts (articap.solvers.body_layout): SMPL-X tables and their carry-over to the open body."""
import numpy as np
import pytest

from articap.capture.layout import layout_from_dict
from articap.errors import LayoutError
from articap.solvers import body_layout as bl
from articap.solvers.lbs import shaped_rest
from articap.solvers.open_body import open_body

PIG = ("LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAK LSHO LUPA LELB LFRM LWRA LWRB LFIN RSHO RUPA RELB RFRM RWRA "
       "RWRB RFIN LASI RASI LPSI RPSI LTHI LKNE LTIB LANK LHEE LTOE RTHI RKNE RTIB RANK RHEE RTOE").split()


def test_smplx_layouts_load_as_moshpp_layouts():
    assert sorted(bl.SMPLX_PLUGIN_GAIT) == sorted(PIG) and len(bl.SMPLX_GRAB) == 67
    for name, table in bl.SMPLX_LAYOUTS.items():
        assert all(0 <= v < 10475 for v in table.values())  # SMPL-X has 10 475 vertices
        layout = layout_from_dict(bl.smplx_layout(name), source=name)
        assert set(layout.labels_for("body")) == set(table)
    with pytest.raises(LayoutError, match="known SMPL-X layouts"):
        bl.smplx_layout("cmu")


def test_carry_layout_recovers_the_vertices_of_a_transformed_reshaped_copy():
    """A synthetic pair: the open body against a copy reshaped, scaled, turned into SMPL-X's Y-up frame,
    shifted and renumbered; the carried layout lands on the vertices the markers started from."""
    body = open_body()
    rng = np.random.default_rng(3)
    v, _ = shaped_rest(body, np.r_[0.8, -0.5, 0.3, np.zeros(7)])
    perm = rng.permutation(body.n_vertices)
    src = (v[0][perm] @ bl._Y_UP_TO_Z_UP) * 0.92 + [0.3, 1.1, -0.2]  # Z up -> Y up (the inverse rotation)
    src += rng.normal(scale=0.001, size=src.shape)
    inverse = np.argsort(perm)
    picked = rng.choice(body.n_vertices, 40, replace=False)
    markers = {f"M{i}": int(inverse[p]) for i, p in enumerate(picked)}
    carried, dist = bl.carry_layout(markers, src, body, source_up="y")
    got = np.array([carried[f"M{i}"]["vertex"] for i in range(40)])
    miss = np.linalg.norm(body.v_template[got] - body.v_template[picked], axis=1)
    assert np.median(miss) < 0.005 and miss.max() < 0.02  # metres: the shapes differ by ~1 sd
    assert max(dist.values()) < 0.02
    with pytest.raises(LayoutError, match="marker X: vertex id"):
        bl.carry_layout({"X": len(src)}, src, body)


def test_fit_similarity_recovers_scale_rotation_translation():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    b = 1.7 * a @ R.T + [1, 2, 3]
    s, R2, t = bl.fit_similarity(a, b)
    np.testing.assert_allclose([s, *t], [1.7, 1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(R2, R, atol=1e-12)
