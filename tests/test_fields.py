"""Interaction fields against a brute-force numpy nearest-vertex search (every vertex pair, float64)."""
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_contact import grasps

from articap.solvers.contact import HandTrack, PartTrack
from articap.solvers.fields import interaction_fields

CLAMP = 0.10
KEYS = {f"{a}_{b}" for a in ("field", "index") for b in ("r2o", "l2o", "o2r", "o2l")}


def dense(a, b):
    """(len(a), len(b)) float64 distances, every pair."""
    return np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))


def posed_object(parts, f):
    return np.concatenate([parts[p].mesh.vertices @ parts[p].R[f].T + parts[p].t[f] for p in ("base", "moving")])


def assert_field(field, index, D, axis):
    """field/index of one frame against the dense matrix D; the nearest is along `axis` of D."""
    best = D.min(axis)
    # the float32 field is the exact clamped distance rounded to float32 (one float32 step: <= 7.5e-9 m at 0.1 m)
    ref = np.minimum(best, CLAMP)
    assert np.all(np.abs(field.astype(np.float64) - ref) <= 1e-9 + np.spacing(np.float32(ref)))
    assert field.min() >= 0 and field.max() <= np.float32(CLAMP)
    # the index is a true nearest vertex (or one equidistant to it), clamped or not: its distance to 1e-9 m
    at = np.take_along_axis(D, np.expand_dims(index.astype(np.int64), axis), axis).squeeze(axis)
    np.testing.assert_allclose(at, best, rtol=0, atol=1e-9)
    # and on a non-tie the very same vertex
    top2 = np.sort(D, axis=axis).take([0, 1], axis=axis)
    clear = np.diff(top2, axis=axis).squeeze(axis) > 1e-9
    np.testing.assert_array_equal(index[clear], D.argmin(axis)[clear])


def check(out, hands, parts):
    T = len(parts["base"].valid)
    obj_valid = np.logical_and.reduce([np.asarray(parts[p].valid, bool) for p in ("base", "moving")])
    n_checked = n_invalid = 0
    clamped = False
    for side, c in (("left", "l"), ("right", "r")):
        tr = hands.get(side)
        if tr is None:
            assert not any(k.endswith((f"{c}2o", f"o2{c}")) for k in out)
            continue
        for k in (f"field_{c}2o", f"field_o2{c}"):
            assert out[k].dtype == np.float32
        for k in (f"index_{c}2o", f"index_o2{c}"):
            assert out[k].dtype == np.int32
        for f in range(T):
            if not (tr.valid[f] and obj_valid[f]):
                for k in (f"field_{c}2o", f"field_o2{c}"):
                    assert np.isnan(out[k][f]).all()
                for k in (f"index_{c}2o", f"index_o2{c}"):
                    assert (out[k][f] == -1).all()
                n_invalid += 1
                continue
            D = dense(tr.vertices[f], posed_object(parts, f))
            assert_field(out[f"field_{c}2o"][f], out[f"index_{c}2o"][f], D, axis=1)
            assert_field(out[f"field_o2{c}"][f], out[f"index_o2{c}"][f], D, axis=0)
            clamped = clamped or (D.min(0) > CLAMP).any()
            n_checked += 1
    return n_checked, n_invalid, clamped


def articulated(parts, seed):
    """The moving part posed apart from the base (its own rotation and a few cm of offset) each frame."""
    m = parts["moving"]
    T = len(m.valid)
    rng = np.random.default_rng(seed)
    Rm = m.R @ Rotation.from_rotvec(rng.normal(scale=0.3, size=(T, 3))).as_matrix()
    tm = m.t + rng.normal(scale=0.03, size=(T, 3))
    return {**parts, "moving": PartTrack(m.mesh, Rm, tm, m.valid)}


@pytest.mark.slow
def test_fields_match_brute_force_nearest_vertex():
    hands, parts = grasps(6, 11)
    parts = articulated(parts, 3)
    out = interaction_fields(hands, parts)
    assert set(out) == KEYS
    n_checked, n_invalid, clamped = check(out, hands, parts)
    assert n_checked >= 6 and n_invalid >= 1  # invalid hand frames are in the scene
    assert clamped  # clamped vertices keep their true nearest index (checked above)


@pytest.mark.slow
def test_articulated_parts_over_more_frames():
    hands, parts = grasps(7, 5)
    parts = articulated(parts, 1)
    n_checked, n_invalid, _ = check(interaction_fields(hands, parts), hands, parts)
    assert n_checked + n_invalid == 14


def cloud(n, seed, scale=0.05):
    return SimpleNamespace(vertices=np.random.default_rng(seed).normal(scale=scale, size=(n, 3)))


@pytest.mark.parametrize("n_base, n_moving, n_hand", [(1, 2, 2), (5, 17, 16), (33, 200, 47), (300, 1, 129)])
def test_groups_of_any_size(n_base, n_moving, n_hand):
    """Meshes not a multiple of 16 (short groups and halves repeat a point), down to a single vertex."""
    T = 3
    R = Rotation.random(T, random_state=n_hand).as_matrix()
    t = np.random.default_rng(n_base).normal(scale=0.1, size=(T, 3))
    parts = {p: PartTrack(cloud(n, k), R, t, np.ones(T, bool)) for k, (p, n) in enumerate(
        (("base", n_base), ("moving", n_moving)))}
    hv = np.random.default_rng(n_moving).normal(scale=0.08, size=(T, n_hand, 3)) + t[:, None]
    hands = {"right": HandTrack(hv, np.zeros((0, 3), int), np.ones(T, bool))}
    assert check(interaction_fields(hands, parts), hands, parts)[:2] == (T, 0)


def test_ties_keep_the_lowest_index():
    """Exact ties (a duplicated object vertex, vertices on a grid): the lowest index, as a dense argmin."""
    grid = np.stack(np.meshgrid(*[np.arange(4) / 8] * 3, indexing="ij"), -1).reshape(-1, 3)
    base = np.concatenate([grid[::-1], grid[:5]])          # vertices 64..68 repeat 63..59
    moving = grid + [0.5, 0, 0]
    eye, zero, one = np.eye(3)[None], np.zeros((1, 3)), np.ones(1, bool)
    parts = {"base": PartTrack(SimpleNamespace(vertices=base), eye, zero, one),
             "moving": PartTrack(SimpleNamespace(vertices=moving), eye, zero, one)}
    hv = grid[None] + 1 / 16                                 # cell centres: 8 corners at one distance
    hands = {"left": HandTrack(hv, np.zeros((0, 3), int), one)}
    out = interaction_fields(hands, parts)
    D = dense(hv[0], np.concatenate([base, moving]))
    np.testing.assert_array_equal(out["index_l2o"][0], D.argmin(1))
    np.testing.assert_array_equal(out["index_o2l"][0], D.argmin(0))
    assert (np.sort(D, 1)[:, 1] == D.min(1)).sum() > 20 and (np.sort(D, 0)[1] == D.min(0)).sum() > 20  # ties


def test_hand_far_from_the_object():
    """Everything beyond the clamp, coordinates of metres: still the true nearest."""
    hands, parts = grasps(3, 9)
    far = {s: HandTrack(h.vertices + [3.0, -2.0, 1.5], h.faces, np.ones(3, bool)) for s, h in hands.items()}
    n_checked, _, clamped = check(interaction_fields(far, parts), far, parts)
    assert n_checked == 6 and clamped


def test_invalid_object_frames_and_a_missing_hand():
    hands, parts = grasps(3, 2)
    parts["moving"] = type(parts["moving"])(parts["moving"].mesh, parts["moving"].R, parts["moving"].t,
                                            np.array([1, 0, 1], bool))
    right = hands["right"]
    only_right = {"right": HandTrack(right.vertices, right.faces, np.ones(3, bool)), "left": None}
    out = interaction_fields(only_right, parts)
    assert set(out) == {k for k in KEYS if k.endswith(("r2o", "o2r"))}
    assert np.isnan(out["field_r2o"][1]).all() and (out["index_o2r"][1] == -1).all()
    assert not np.isnan(out["field_o2r"][[0, 2]]).any()
    assert check(out, only_right, parts)[:2] == (2, 1)


def test_one_part_and_no_hand():
    hands, parts = grasps(2, 6)
    base = {"base": parts["base"], "moving": None}
    out = interaction_fields(hands, base)
    for side, c in (("left", "l"), ("right", "r")):
        for f in np.nonzero(hands[side].valid)[0]:
            D = dense(hands[side].vertices[f], parts["base"].mesh.vertices @ parts["base"].R[f].T + parts["base"].t[f])
            assert_field(out[f"field_{c}2o"][f], out[f"index_{c}2o"][f], D, axis=1)
            assert_field(out[f"field_o2{c}"][f], out[f"index_o2{c}"][f], D, axis=0)
    assert interaction_fields({}, parts) == {}


def test_no_valid_frame():
    hands, parts = grasps(2, 4)
    left = hands["left"]
    out = interaction_fields({"left": HandTrack(left.vertices, left.faces, np.zeros(2, bool))}, parts)
    assert np.isnan(out["field_l2o"]).all() and (out["index_o2l"] == -1).all()
    assert out["field_o2l"].shape == (2, sum(len(parts[p].mesh.vertices) for p in ("base", "moving")))
