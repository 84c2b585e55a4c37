import numpy as np
import pytest

from articap.errors import LayoutError
from articap.solvers.hand_layout import HAND_MARKER_OFFSET, default_hand_layout, layout_markers, marker_rest_points
from articap.solvers.lbs import forward, forward_points, forward_with_jacobian, vertex_normals
from articap.solvers.open_hand import open_hand

DIGITS = {"THM": (13, 14, 15), "IDX": (1, 2, 3), "MID": (4, 5, 6), "RNG": (10, 11, 12), "PNK": (7, 8, 9)}


@pytest.mark.parametrize("side, prefix", [("right", "R_"), ("left", "L_")])
def test_default_layout_puts_23_markers_on_the_back_of_the_hand_and_the_thumb_edge(side, prefix):
    model = open_hand(side)
    layout = default_hand_layout(model)
    assert len(layout) == 23 and all(label.startswith(prefix) for label in layout)
    assert {m["side"] for m in layout.values()} == {side}
    ids = np.array([m["vertex"] for m in layout.values()])
    assert len(set(ids.tolist())) == 23
    assert all(m["offset"] == pytest.approx(0.002) for m in layout.values())  # 1.5 mm radius + 0.5 mm base
    n = vertex_normals(model.v_template, model.faces)
    v = model.v_template
    J = model.J_regressor @ v
    thumb_up = np.array([0, 0.5, np.sqrt(3) / 2])
    for label, m in layout.items():
        site = label[2:]
        if site.startswith("THM") and site.endswith("R"):  # thumb radial edge: off the nail line, away from the index
            nail = layout[label[:-1]]["vertex"]
            assert n[m["vertex"]] @ thumb_up < 0.3, label
            assert n[m["vertex"]] @ (J[13] - J[1]) > 0, label
            assert np.linalg.norm(v[m["vertex"]] - v[nail]) > 0.008, label  # far enough to see the twist
        else:
            facing = n[m["vertex"]] @ (thumb_up if site.startswith("THM") else [0, 1, 0])
            assert facing > 0.5, label  # on the back of the hand / finger (thumb: nail side)
        if site[:3] in DIGITS:  # on its own segment: skinned to that bone
            bone = DIGITS[site[:3]][int(site[3]) - 1]
            assert model.weights[m["vertex"], bone] > 0.9, label
        else:
            assert model.weights[m["vertex"], 0] > 0.9, label
    # the same sites on both hands: the left layout is the mirror of the right
    if side == "left":
        right = default_hand_layout(open_hand("right"))
        assert [m["vertex"] for m in right.values()] == ids.tolist()


def test_layout_markers_returns_offset_rest_positions():
    model = open_hand("right")
    layout = default_hand_layout(model)
    ids, offsets, rest = layout_markers(model, layout)
    assert ids.shape == (23,) and offsets.shape == (23,) and rest.shape == (23, 3)
    n = vertex_normals(model.v_template, model.faces)
    np.testing.assert_allclose(rest, model.v_template[ids] + HAND_MARKER_OFFSET * n[ids], atol=1e-15)
    gap = np.linalg.norm(rest - model.v_template[ids], axis=1)
    np.testing.assert_allclose(gap, 0.002, atol=1e-12)  # 2 mm off the skin, in metres
    # markers skinned with their vertex's weights follow the posed surface at the same 2 mm
    rng = np.random.default_rng(3)
    pose = rng.normal(scale=0.3, size=(4, 48))
    pts = forward_points(model, pose, None, None, rest, model.weights[ids])
    verts, _ = forward_with_jacobian(model, pose, None, None, ids)
    dist = np.linalg.norm(pts - verts, axis=-1)
    np.testing.assert_allclose(dist, 0.002, atol=3e-4)  # within 0.3 mm of the rest offset after posing
    # with a shape, rest points move with the shaped surface
    beta = np.zeros(10)
    beta[0] = 2.0
    shaped = marker_rest_points(model, ids, offsets, beta)
    np.testing.assert_allclose(np.linalg.norm(shaped - forward(model, np.zeros(48), beta).vertices[ids], axis=1),
                               0.002, atol=1e-12)


def test_bad_marker_vertex_ids_name_the_label():
    model = open_hand("right")
    with pytest.raises(LayoutError, match="marker R_IDX9: vertex id 806 is outside the model open"):
        layout_markers(model, {"R_IDX9": {"vertex": 806, "offset": 0.002}})
    with pytest.raises(LayoutError, match="marker R_X: vertex id -1 is outside"):
        layout_markers(model, {"R_X": {"vertex": -1}})
    with pytest.raises(LayoutError, match="marker R_Y: vertex id '12' is not an integer"):
        layout_markers(model, {"R_Y": {"vertex": "12"}})
    with pytest.raises(LayoutError, match="marker L_PLM1: belongs to the left hand, the model is the right hand"):
        layout_markers(model, {"L_PLM1": {"vertex": 3, "side": "left"}})
    with pytest.raises(LayoutError, match="marker R_Z: needs a 'vertex' id"):
        layout_markers(model, {"R_Z": {"offset": 0.002}})


def test_offsets_outside_0_to_5_cm_are_refused_naming_the_label():
    model = open_hand("right")
    with pytest.raises(LayoutError, match=r"marker R_MM: offset 2.0 m is outside 0..0.05 m"):
        layout_markers(model, {"R_MM": {"vertex": 3, "offset": 2.0}})  # millimetres typed as metres
    with pytest.raises(LayoutError, match="marker R_N: offset -0.002 m is outside"):
        layout_markers(model, {"R_N": {"vertex": 3, "offset": -0.002}})
    with pytest.raises(LayoutError, match="marker R_S: offset '2' is not a finite number"):
        layout_markers(model, {"R_S": {"vertex": 3, "offset": "2"}})
