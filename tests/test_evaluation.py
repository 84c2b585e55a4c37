"""Errors against ground truth (articap.solvers.evaluation), on constructed truths whose errors are known
in closed form: millimetres and degrees, not just "small"."""
from types import SimpleNamespace

import numpy as np
import trimesh

from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from articap.solvers.evaluation import mpjpe, object_errors, rest_shape_error
from articap.solvers.hand_models import load_hand_model
from articap.solvers.objects import ArticulatedObject

MM = 1e-3
DEG = np.pi / 180


def _box(articulated=True):
    """A 20 x 10 x 5 cm base and a lid hinged along +x through (0, 0.05, 0.03)."""
    base = trimesh.creation.box(extents=(0.2, 0.1, 0.05))
    meshes = {"base": base}
    labels, parts, pos = ["b1", "b2", "b3"], ["base"] * 3, [[0.1, 0.05, 0.0], [-0.1, 0.05, 0.0], [0.0, -0.05, 0.02]]
    if articulated:
        lid = trimesh.creation.box(extents=(0.2, 0.1, 0.01))
        lid.apply_translation((0, 0, 0.03))
        meshes["moving"] = lid
        labels += ["m1", "m2", "m3"]
        parts += ["moving"] * 3
        pos += [[0.1, 0.05, 0.035], [-0.1, 0.0, 0.035], [0.0, -0.05, 0.035]]
    return ArticulatedObject(name="box", meshes=meshes, marker_labels=tuple(labels), marker_parts=tuple(parts),
                             marker_positions=np.array(pos), mesh_files={p: f"{p}.obj" for p in meshes})


AXIS_POINT, AXIS_DIRECTION = np.array([0.0, 0.05, 0.03]), np.array([1.0, 0.0, 0.0])


def _truth(T=6, seed=0):
    rng = np.random.default_rng(seed)
    return {"arti": np.linspace(0.0, 1.0, T), "rot": rng.normal(scale=0.5, size=(T, 3)),
            "trans": rng.normal(scale=0.3, size=(T, 3)), "axis_point": AXIS_POINT, "axis_direction": AXIS_DIRECTION}


def _solution(truth, *, d_trans=(0.0, 0.0, 0.0), d_rot=None, d_arti=0.0, valid=None):
    """A solution = truth with a known base translation offset, a rotation applied in the object frame
    (R = R_true @ d_rot) and an articulation offset."""
    R = axis_angle_to_matrix(truth["rot"])
    if d_rot is not None:
        R = R @ d_rot
    T = len(truth["arti"])
    valid = np.ones(T, bool) if valid is None else valid
    return SimpleNamespace(R=R, rot=matrix_to_axis_angle(R), trans=truth["trans"] + np.asarray(d_trans),
                           arti=truth["arti"] + d_arti, valid=valid)


def _calib(point=AXIS_POINT, direction=AXIS_DIRECTION):
    d = np.asarray(direction, float)
    return SimpleNamespace(axis_point=np.asarray(point, float), axis_direction=d / np.linalg.norm(d))


def test_exact_solution_has_zero_error_everywhere():
    obj, truth = _box(), _truth()
    e = object_errors(obj, _solution(truth), _calib(), truth)
    assert e["frames"] == e["valid"] == 6
    for k in ("rot_mean_deg", "trans_mean_mm", "vertex_mean_mm", "vertex_max_mm", "axis_direction_deg",
              "axis_distance_mm", "arti_mae_deg"):
        assert abs(e[k]) < 1e-6, (k, e[k])


def test_a_translation_offset_moves_every_vertex_by_it():
    obj, truth = _box(), _truth()
    e = object_errors(obj, _solution(truth, d_trans=(0.003, 0.004, 0.0)), _calib(), truth)
    assert abs(e["trans_mean_mm"] - 5.0) < 1e-9
    assert abs(e["vertex_mean_mm"] - 5.0) < 1e-9 and abs(e["vertex_max_mm"] - 5.0) < 1e-9
    assert e["rot_mean_deg"] < 1e-6 and e["arti_mae_deg"] < 1e-9


def test_a_rotation_error_is_its_angle_and_moves_vertices_by_the_chord():
    obj, truth = _box(articulated=False), _truth()
    angle = 2.0 * DEG
    e = object_errors(obj, _solution(truth, d_rot=axis_angle_to_matrix(np.array([0.0, 0.0, angle]))), None, truth)
    assert abs(e["rot_mean_deg"] - 2.0) < 1e-9
    v = np.asarray(obj.meshes["base"].vertices)
    chord = 2 * np.linalg.norm(v[:, :2], axis=1) * np.sin(angle / 2)   # rotation about z through the origin
    assert abs(e["vertex_mean_mm"] - chord.mean() / MM) < 1e-9 and abs(e["vertex_max_mm"] - chord.max() / MM) < 1e-9
    assert "axis_direction_deg" not in e and "arti_mae_deg" not in e       # a rigid object has no axis


def test_an_articulation_error_moves_only_the_moving_part():
    obj, truth = _box(), _truth()
    e = object_errors(obj, _solution(truth, d_arti=1.0 * DEG), _calib(), truth)
    assert abs(e["arti_mae_deg"] - 1.0) < 1e-9 and e["rot_mean_deg"] < 1e-6 and e["trans_mean_mm"] < 1e-9
    v = np.asarray(obj.meshes["moving"].vertices) - AXIS_POINT
    chord = 2 * np.linalg.norm(v[:, 1:], axis=1) * np.sin(0.5 * DEG)      # distance from the x axis
    n_base = len(obj.meshes["base"].vertices)
    expect = chord.sum() / (n_base + len(chord))                         # base vertices are exact
    assert abs(e["vertex_mean_mm"] - expect / MM) < 1e-9
    assert abs(e["vertex_max_mm"] - chord.max() / MM) < 1e-9


def test_axis_errors_are_the_angle_between_the_axes_and_their_distance_at_the_object_centre():
    obj, truth = _box(), _truth()
    tilted = _calib(direction=[np.cos(0.5 * DEG), np.sin(0.5 * DEG), 0.0])
    e = object_errors(obj, _solution(truth), tilted, truth)
    assert abs(e["axis_direction_deg"] - 0.5) < 1e-9
    shifted = _calib(point=AXIS_POINT + [0.0, 0.0, 0.002])                # 2 mm off, parallel
    e = object_errors(obj, _solution(truth), shifted, truth)
    assert abs(e["axis_distance_mm"] - 2.0) < 1e-9 and e["axis_direction_deg"] < 1e-6


def test_invalid_frames_do_not_count():
    obj, truth = _box(), _truth()
    sol = _solution(truth, d_trans=(0.001, 0.0, 0.0), valid=np.array([True, True, False, True, False, True]))
    sol.trans[2] += 10.0                                                 # garbage where invalid
    sol.arti[4] = np.nan
    e = object_errors(obj, sol, _calib(), truth)
    assert e["valid"] == 4 and e["frames"] == 6
    assert abs(e["trans_mean_mm"] - 1.0) < 1e-9 and abs(e["vertex_max_mm"] - 1.0) < 1e-9


def test_mpjpe_is_root_relative_over_every_joint_and_the_valid_frames(rng):
    truth = rng.normal(scale=0.05, size=(4, 21, 3))
    moved = truth + [0.1, -0.2, 0.3]  # a translated hand has no root-relative error
    assert mpjpe(moved, truth)[0] < 1e-12
    moved[:, 20] += [0.0, 0.0, 0.003]  # a fingertip 3 mm off counts as 1 of 21 joints
    moved[2] += 1.0  # frame 2 is invalid: a translation there would not count anyway; make it a real error
    moved[2, 5] += 0.1
    err, per = mpjpe(moved, truth, np.array([True, True, False, True]))
    assert abs(err - 0.003 / 21) < 1e-12 and per.shape == (4, 21) and per[2, 5] > 0.09
    assert np.isnan(mpjpe(moved, truth, np.zeros(4, bool))[0])


def test_mpjpe_of_a_wrist_offset_is_felt_by_every_other_joint(rng):
    truth = rng.normal(scale=0.05, size=(3, 21, 3))
    moved = truth.copy()
    moved[:, 0] += [0.0, 0.002, 0.0]   # the wrist 2 mm off: the other 20 joints are 2 mm off relative to it
    err, per = mpjpe(moved, truth)
    assert abs(err - 20 * 0.002 / 21) < 1e-12 and np.allclose(per[:, 1:], 0.002) and np.allclose(per[:, 0], 0.0)


def test_rest_shape_error_is_the_mean_vertex_distance_of_the_rest_hands():
    m = load_hand_model("open", "right", flat_hand_mean=False)
    b = np.zeros(10)
    b2 = b.copy()
    b2[0] = 1.0
    v1, v2 = m.v_template, m.v_template + m.shapedirs[:, :, 0]
    naive = np.mean([np.linalg.norm((v2[i] - (m.J_regressor @ v2)[0]) - (v1[i] - (m.J_regressor @ v1)[0]))
                     for i in range(m.n_vertices)])
    assert abs(rest_shape_error(m, b2, b) - naive) < 1e-12 and rest_shape_error(m, b, b) == 0.0
