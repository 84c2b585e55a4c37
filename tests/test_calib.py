import json
import warnings

import numpy as np
import pytest

from articap.calib.axis import AxisCalibration, arctic_transform, calibrate_axis, calibrate_object
from articap.calib.refine import refine_axis
from articap.errors import CalibrationError
from articap.geometry.fits import line_distance_at
from articap.geometry.rotations import rotate_about_axis
from articap.sim.captures import simulate_calibration
from articap.sim.objects import procedural_objects


@pytest.fixture(scope="module")
def sims():
    return procedural_objects()


def _centre(obj):
    return np.concatenate([np.asarray(m.vertices) for m in obj.meshes.values()]).mean(axis=0)


# -- fits ------------------------------------------------------------------------------------------


def test_refinement_converges_from_a_perturbed_axis_and_is_4_dof(rng):
    p, d = np.array([0.0, 0.075, 0.08]), np.array([-1.0, 0.0, 0.0])
    rest = rng.uniform(-0.1, 0.1, size=(5, 3)) + [0, -0.05, 0.09]
    w = np.radians(np.linspace(0, 100, 200))
    obs = rotate_about_axis(rest, p, d, w) + rng.normal(scale=0.0003, size=(200, 5, 3))
    fr, mk = np.nonzero(np.ones((200, 5), bool))
    d0 = d + np.array([0.0, 0.05, -0.04])
    ref = refine_axis(rest[mk], obs[fr, mk], fr, 200, p + [0.0, 0.004, -0.003], d0, rest.mean(0))
    assert ref.converged
    assert np.degrees(np.arccos(abs(ref.axis_direction @ d))) < 0.1
    assert line_distance_at(p, d, ref.axis_point, ref.axis_direction, rest.mean(0)) < 2e-4
    assert np.degrees(np.abs(ref.angles - w)).mean() < 0.1


# -- calibration of the simulated objects ----------------------------------------------------------

@pytest.mark.parametrize("name", ["box", "laptop", "scissors"])
def test_calibration_meets_accuracy_on_every_procedural_object(sims, name):
    sim = sims[name]
    stream, truth = simulate_calibration(sim, 1200, 120.0, np.random.default_rng([7, len(name)]),
                                         noise=0.0003, gap_fraction=0.05)
    cal = calibrate_object(sim.object, stream.positions)
    dir_err = np.degrees(np.arccos(np.clip(cal.axis_direction @ sim.axis_direction, -1, 1)))
    dist = line_distance_at(sim.axis_point, sim.axis_direction, cal.axis_point, cal.axis_direction, _centre(sim.object))
    assert dir_err <= 0.3                      # degrees, and the sign: opening positive like the truth
    assert dist <= 0.0005                      # metres (0.5 mm) at the object's centre
    used = cal.frames_used
    assert used.mean() > 0.95
    assert np.degrees(np.abs(cal.angles[used] - truth["arti"][used])).mean() <= 0.3
    assert 0.3 < cal.rms_mm < 1.5              # noise 0.3 mm per coordinate
    assert abs(cal.range_deg - np.degrees(np.ptp(truth["arti"][used]))) < 2.0  # max - min of noisy angles
    assert set(cal.marker_circle_rms_mm) == set(sim.object.labels_of("moving"))


def test_rest_frame_gives_the_same_axis_with_angles_relative_to_that_frame(sims):
    sim = sims["laptop"]
    stream, truth = simulate_calibration(sim, 1200, 120.0, np.random.default_rng(5))
    pos = stream.positions
    f = int(np.flatnonzero(np.isfinite(pos).all(axis=(1, 2)) & (truth["arti"] < np.radians(3)))[0])
    a = calibrate_object(sim.object, pos)
    b = calibrate_object(sim.object, pos, rest_frame=f)
    assert b.rest == f"frame {f}"
    assert np.degrees(np.arccos(np.clip(a.axis_direction @ b.axis_direction, -1, 1))) < 0.1
    both = a.frames_used & b.frames_used
    off = np.degrees(b.angles[both] - a.angles[both])
    assert np.std(off) < 0.1                   # a constant offset: the rest frame's own angle
    assert abs(np.median(off) + np.degrees(truth["arti"][f])) < 0.3


def test_sign_of_the_axis_makes_the_calibration_articulation_positive(sims):
    sim = sims["box"]
    for sign in (1.0, -1.0):
        # the same object articulated the other way about its hinge: the calibration must follow the
        # motion (opening positive), not a fixed orientation of the hinge line
        flipped = type(sim)(object=sim.object, axis_point=sim.axis_point, axis_direction=sign * sim.axis_direction,
                            range=sim.range)
        stream, truth = simulate_calibration(flipped, 1200, 120.0, np.random.default_rng(9))
        cal = calibrate_object(sim.object, stream.positions)
        assert cal.axis_direction @ (sign * sim.axis_direction) > 0.999
        assert np.degrees(np.mean(cal.angles[cal.frames_used])) > 10
        assert np.degrees(np.abs(cal.angles - truth["arti"])[cal.frames_used]).mean() < 0.3


# -- degenerate input --------------------------------------------------------------------------------

def _parts(sim, stream):
    o = sim.object
    b, m = o.part_mask("base"), o.part_mask("moving")
    return o.marker_positions[b], stream.positions[:, b], o.marker_positions[m], stream.positions[:, m]


def test_too_little_articulation_is_an_error_that_says_what_to_do(sims):
    sim = sims["box"]
    small = type(sim)(object=sim.object, axis_point=sim.axis_point, axis_direction=sim.axis_direction,
                      range=np.radians([0.0, 6.0]))
    stream, _ = simulate_calibration(small, 600, 120.0, np.random.default_rng(1))
    with warnings.catch_warnings(), pytest.raises(CalibrationError, match=r"spans only .* open and close the object"):
        warnings.simplefilter("ignore")        # short arcs also look like markers near the axis
        calibrate_object(sim.object, stream.positions)


def test_base_markers_unseen_in_most_frames_is_an_error(sims):
    sim = sims["box"]
    stream, _ = simulate_calibration(sim, 600, 120.0, np.random.default_rng(2))
    br, bp, mr, mp = _parts(sim, stream)
    bp = bp.copy()
    bp[:400, 2:] = np.nan                        # only 2 base markers in 2/3 of the frames
    with pytest.raises(CalibrationError, match="base markers"):
        calibrate_axis(br, bp, mr, mp)


def test_moving_markers_on_the_axis_is_an_error(sims):
    sim = sims["box"]
    o = sim.object
    m = o.part_mask("moving")
    d = sim.axis_direction
    e1 = np.cross(d, [0.0, 0.0, 1.0]); e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    th = np.radians([0, 90, 180, 270, 45])[: m.sum()]
    rest = o.marker_positions.copy()
    # not collinear, but every moving marker within 5 mm of the hinge
    rest[m] = (sim.axis_point + np.linspace(-0.08, 0.08, m.sum())[:, None] * d
               + 0.0045 * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2))
    obj2 = type(o)(name=o.name, meshes=o.meshes, marker_labels=o.marker_labels, marker_parts=o.marker_parts,
                   marker_positions=rest, mesh_files=o.mesh_files)
    sim2 = type(sim)(object=obj2, axis_point=sim.axis_point, axis_direction=d, range=sim.range)
    stream, _ = simulate_calibration(sim2, 600, 120.0, np.random.default_rng(4))
    with pytest.raises(CalibrationError, match="every moving marker lies on the rotation axis"):
        calibrate_object(obj2, stream.positions)


def test_collinear_markers_are_an_error(sims):
    sim = sims["box"]
    stream, _ = simulate_calibration(sim, 300, 120.0, np.random.default_rng(6))
    br, bp, mr, mp = _parts(sim, stream)
    line = np.linspace(0, 0.1, len(br))[:, None] * np.array([1.0, 0.0, 0.0])
    with pytest.raises(CalibrationError, match="collinear"):
        calibrate_axis(line, bp, mr, mp)


def test_rigid_object_needs_no_calibration(sims):
    o = sims["box"].object
    rigid = type(o)(name="crate", meshes={"base": o.meshes["base"]}, marker_labels=o.labels_of("base"),
                    marker_parts=("base",) * len(o.labels_of("base")),
                    marker_positions=o.marker_positions[o.part_mask("base")], mesh_files={"base": "base.obj"})
    with pytest.raises(CalibrationError, match="rigid"):
        calibrate_object(rigid, np.zeros((20, 5, 3)))


def test_rest_frame_without_the_markers_is_an_error(sims):
    sim = sims["box"]
    stream, _ = simulate_calibration(sim, 300, 120.0, np.random.default_rng(8))
    pos = stream.positions.copy()
    pos[10, sim.object.part_mask("moving")] = np.nan
    with pytest.raises(CalibrationError, match=r"rest frame 10 .* nearest frame that sees them all is (\d+)") as e:
        calibrate_object(sim.object, pos, rest_frame=10)
    hint = int(str(e.value).rsplit(" ", 1)[1])
    assert hint != 10 and np.isfinite(pos[hint]).all()          # the suggested frame does work
    calibrate_object(sim.object, pos, rest_frame=hint)
    with pytest.raises(CalibrationError, match="outside"):
        calibrate_object(sim.object, pos, rest_frame=5000)


# -- calib.json content and the ARCTIC transform ------------------------------------------------------

def test_arctic_transform_takes_the_axis_through_the_origin_along_minus_z(rng):
    for d in [rng.normal(size=3), np.array([0, 0, 1.0]), np.array([0, 0, -1.0])]:
        d = d / np.linalg.norm(d)
        p = rng.normal(size=3) * 0.1
        A_R, A_t = arctic_transform(p, d)
        np.testing.assert_allclose(A_R @ d, [0, 0, -1], atol=1e-12)
        np.testing.assert_allclose((A_R @ p + A_t)[:2], 0, atol=1e-12)       # p lands on the z axis
        q = p - (p @ d) * d                                                    # the point closest to the origin
        np.testing.assert_allclose(A_R @ q + A_t, 0, atol=1e-12)
        np.testing.assert_allclose(A_R @ A_R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(A_R) > 0
    A_R, A_t = arctic_transform(np.zeros(3), np.array([0, 0, -1.0]))
    np.testing.assert_allclose(A_R, np.eye(3)); np.testing.assert_allclose(A_t, 0)


def test_calib_dict_round_trips_through_json_and_has_the_documented_keys(sims):
    sim = sims["laptop"]
    stream, _ = simulate_calibration(sim, 600, 120.0, np.random.default_rng(11))
    cal = calibrate_object(sim.object, stream.positions)
    spec = json.loads(json.dumps(cal.to_dict()))
    for key in ["axis_point", "axis_direction", "rms_mm", "range_deg", "marker_circle_rms_mm", "frames_used",
                "arctic_transform"]:
        assert key in spec
    assert abs(np.linalg.norm(spec["axis_direction"]) - 1) < 1e-12
    back = AxisCalibration.from_dict(spec)
    np.testing.assert_allclose(back.axis_point, cal.axis_point)
    np.testing.assert_allclose(back.axis_direction, cal.axis_direction)
    assert set(back.moving_rest) == set(sim.object.labels_of("moving"))     # the solve measures angles from these
    for lab, v in cal.moving_rest.items():
        np.testing.assert_allclose(back.moving_rest[lab], v)
    np.testing.assert_allclose(back.arctic_rotation, cal.arctic_rotation)
    bad = dict(spec, axis_direction=[0, 0, 2.0])
    with pytest.raises(CalibrationError, match="unit vector"):
        AxisCalibration.from_dict(bad, where="x/calib.json")
    # report fields edited by hand are not needed to solve: they read as NaN / empty, never a TypeError
    odd = dict(spec, rms_mm=None, range_deg="wide", iterations=[], marker_rms_mm={"m": "x"}, marker_radius_mm=[])
    back = AxisCalibration.from_dict(odd)
    assert np.isnan(back.rms_mm) and np.isnan(back.range_deg) and back.marker_rms_mm == {}
    assert back.to_dict()["iterations"] == 0
    lab = next(iter(spec["moving_rest"]))
    with pytest.raises(CalibrationError, match=f"'moving_rest' of markers \\['{lab}'\\] is not finite"):
        AxisCalibration.from_dict(dict(spec, moving_rest={**spec["moving_rest"], lab: [0, float("nan"), 0]}))
    with pytest.raises(CalibrationError, match="axis_point"):
        AxisCalibration.from_dict({"axis_direction": [0, 0, 1]})
    with pytest.raises(CalibrationError, match="arctic_transform"):
        AxisCalibration.from_dict(dict(spec, arctic_transform={"rotation": np.eye(3).tolist(), "translation": [1, 0, 0]}))


def test_calibration_survives_spikes_and_label_swaps(sims):
    sim = sims["laptop"]
    stream, truth = simulate_calibration(sim, 1800, 120.0, np.random.default_rng(4), spikes=15, swaps=2)
    assert truth["swaps"]
    cal = calibrate_object(sim.object, stream.positions)
    assert np.degrees(np.arccos(np.clip(cal.axis_direction @ sim.axis_direction, -1, 1))) <= 0.3
    assert line_distance_at(sim.axis_point, sim.axis_direction, cal.axis_point, cal.axis_direction,
                            _centre(sim.object)) <= 0.0005
    assert cal.rms_mm < 1.0


def test_moving_markers_never_seen_is_an_error_naming_them(sims):
    sim = sims["box"]
    stream, _ = simulate_calibration(sim, 300, 120.0, np.random.default_rng(12))
    br, bp, mr, mp = _parts(sim, stream)
    with pytest.raises(CalibrationError, match=r"moving markers \['a', 'b', 'c', 'd', 'e'\]"):
        calibrate_axis(br, bp, mr, np.full_like(mp, np.nan), moving_labels=list("abcde"))


@pytest.mark.parametrize("swap", [("box_m2", "box_m4"), ("box_b1", "box_b2")])
def test_mislabelled_object_json_is_an_error_not_a_calibration(sims, swap):
    sim = sims["box"]
    o = sim.object
    stream, _ = simulate_calibration(sim, 600, 120.0, np.random.default_rng(13))
    pos = o.marker_positions.copy()
    i, j = (o.marker_labels.index(s) for s in swap)
    pos[[i, j]] = pos[[j, i]]                       # object.json with two labels exchanged
    wrong = type(o)(name=o.name, meshes=o.meshes, marker_labels=o.marker_labels, marker_parts=o.marker_parts,
                    marker_positions=pos, mesh_files=o.mesh_files)
    with pytest.raises(CalibrationError, match=r"do not move as a rigid base .* RMS residual \d+\.\d mm \(> 3\)"):
        calibrate_object(wrong, stream.positions)


def test_static_lid_on_nearly_collinear_base_markers_is_not_calibrated_from_noise(sims):
    from articap.sim.captures import pose_markers

    sim = sims["scissors"]                           # base markers nearly collinear: the base pose jitters
    T = 240
    rng = np.random.default_rng(0)
    pos = pose_markers(sim.object, np.full(T, 0.3), np.tile([0.1, 0.2, 0.3], (T, 1)), np.tile([0.1, 0.2, 0.8], (T, 1)),
                       sim.axis_point, sim.axis_direction) + rng.normal(0, 3e-4, (T, len(sim.object.marker_labels), 3))
    with warnings.catch_warnings(), pytest.raises(CalibrationError, match="noise, not motion.*Open and close the object"):
        warnings.simplefilter("ignore")              # "markers near the axis" of the noise circles
        calibrate_object(sim.object, pos)            # wrote a calib.json with a 30 degree 'range' before


def test_one_frame_capture_is_an_error_that_says_what_to_do(sims):
    o = sims["box"].object
    with pytest.raises(CalibrationError, match=r"take.c3d: only 1 frame \(at least 10 are needed\); record the object"):
        calibrate_object(o, o.marker_positions[None], where="take.c3d")


def test_a_calibration_remembers_its_markers_and_a_moved_one_makes_it_stale(sims):
    from dataclasses import replace

    sim = sims["box"]
    stream, _ = simulate_calibration(sim, 600, 120.0, np.random.default_rng(3), noise=0.0003)
    cal = AxisCalibration.from_dict(json.loads(json.dumps(calibrate_object(sim.object, stream.positions).to_dict())))
    assert len(cal.markers_digest) == 16 and cal.stale_markers(sim.object) is None       # survives calib.json
    pos = sim.object.marker_positions.copy()
    pos[sim.object.marker_labels.index("box_m2"), 0] += 0.010                             # 10 mm
    assert cal.stale_markers(replace(sim.object, marker_positions=pos)) == ["box_m2 moved 10.0 mm"]
    labels = tuple("box_b9" if s == "box_b5" else s for s in sim.object.marker_labels)
    assert cal.stale_markers(replace(sim.object, marker_labels=labels)) == ["box_b5 removed", "box_b9 added"]
    old = dict(cal.to_dict())
    del old["object_markers_digest"], old["object_markers"]                               # a calib.json of before
    assert AxisCalibration.from_dict(old).stale_markers(replace(sim.object, marker_positions=pos)) is None
