import numpy as np
import pytest
from conftest import shared_data
from scipy.spatial.transform import Rotation

from articap.calib.axis import calibrate_object
from articap.capture.formats.arctic import arctic_rows, pose_arctic, to_arctic_frame
from articap.capture.stream import MarkerStream
from articap.errors import ArticapError, CalibrationError, LayoutError
from articap.sim.captures import simulate_calibration, simulate_object_capture, simulate_sequence
from articap.sim.objects import procedural_objects
from articap.solvers.evaluation import object_errors
from articap.solvers.object_solve import (
    filled_positions,
    posed_vertices,
    solve_object,
    stream_positions,
)
from articap.solvers.objects import ArticulatedObject


@pytest.fixture(scope="module")
def sims():
    return procedural_objects()


@pytest.fixture(scope="module")
def calibrated(sims):
    out = {}
    for i, (name, sim) in enumerate(sims.items()):
        stream, _ = simulate_calibration(sim, 1200, 120.0, np.random.default_rng([21, i]))
        out[name] = calibrate_object(sim.object, stream.positions)
    return out


def _rigid(obj, name="crate"):
    b = obj.part_mask("base")
    return ArticulatedObject(name=name, meshes={"base": obj.meshes["base"]}, marker_labels=tuple(obj.labels_of("base")),
                             marker_parts=("base",) * int(b.sum()), marker_positions=obj.marker_positions[b],
                             mesh_files={"base": "base.obj"})


@pytest.mark.parametrize("name", ["box", "laptop", "scissors"])
def test_object_solve_meets_accuracy_on_every_procedural_object(sims, calibrated, name):
    sim, cal = sims[name], calibrated[name]
    stream, truth = simulate_sequence(sim, 1200, 120.0, np.random.default_rng([5, len(name)]),
                                      noise=0.0003, gap_fraction=0.05)
    sol = solve_object(sim.object, stream.positions, calib=cal)
    e = object_errors(sim.object, sol, cal, truth)
    assert e["axis_direction_deg"] <= 0.3
    assert e["axis_distance_mm"] <= 0.5
    assert e["arti_mae_deg"] <= 0.3
    assert e["vertex_mean_mm"] <= 0.5
    assert e["valid"] >= 0.95 * e["frames"]
    assert np.nanmedian(sol.residual_mm) < 0.8        # noise 0.3 mm per coordinate -> ~0.5 mm 3D
    # invalid frames are NaN, never guessed
    assert np.isnan(sol.arti[~sol.valid]).all()
    assert np.isnan(sol.trans[~sol.base_valid]).all()


def test_joint_polish_beats_kabsch_alone_on_nearly_collinear_base_markers(sims, calibrated):
    sim, cal = sims["scissors"], calibrated["scissors"]
    stream, truth = simulate_sequence(sim, 600, 120.0, np.random.default_rng(8))
    e0 = object_errors(sim.object, solve_object(sim.object, stream.positions, calib=cal, refine=0), cal, truth)
    e2 = object_errors(sim.object, solve_object(sim.object, stream.positions, calib=cal), cal, truth)
    assert e2["vertex_mean_mm"] < 0.75 * e0["vertex_mean_mm"]
    assert e2["rot_mean_deg"] < e0["rot_mean_deg"]


def test_spikes_and_swaps_are_dropped_and_reported(sims, calibrated):
    sim, cal = sims["box"], calibrated["box"]
    stream, truth = simulate_sequence(sim, 1200, 120.0, np.random.default_rng(31), spikes=6, swaps=1)
    sol = solve_object(sim.object, stream.positions, calib=cal)
    col = {s: i for i, s in enumerate(sim.object.marker_labels)}
    checked = [(label, frame) for label, frame in truth["spikes"] if sol.valid[frame]]
    assert len(checked) >= len(truth["spikes"]) - 1 >= 4          # not vacuous: the spike frames are solved
    for label, frame in checked:
        assert sol.rejected[frame, col[label]], (label, frame)
    e = object_errors(sim.object, sol, cal, truth)
    assert e["vertex_mean_mm"] <= 0.5 and e["arti_mae_deg"] <= 0.3
    assert np.nanmax(sol.residual_mm) < 2.0           # the outliers do not reach the fit


def test_rigid_object_has_zero_articulation_and_flags_frames_without_three_markers(sims, rng):
    sim = sims["box"]
    obj = _rigid(sim.object)
    rot = rng.normal(scale=0.4, size=(100, 3))
    trans = rng.normal(scale=0.2, size=(100, 3))
    stream, truth = simulate_object_capture(obj, np.zeros(100), rot, trans, 120.0, rng, gap_fraction=0.0)
    pos = stream.positions.copy()
    pos[40:45, 2:] = np.nan                           # two markers left
    sol = solve_object(obj, pos)
    assert not sol.valid[40:45].any() and sol.valid.sum() == 95
    assert np.isnan(sol.arti[40:45]).all() and (sol.arti[sol.valid] == 0).all()
    assert np.isnan(sol.rot[40:45]).all()
    e = object_errors(obj, sol, None, truth)
    assert e["vertex_mean_mm"] < 0.4
    rows = arctic_rows(sol)
    assert rows.dtype == np.float32 and rows.shape == (100, 7) and np.isnan(rows[40:45]).all()
    # rigid-body gap fill puts the missing markers back on the body in valid frames only
    filled, mask = filled_positions(obj, pos, sol)
    assert not mask[40:45].any()
    hole = np.isnan(pos).any(axis=2) & sol.valid[:, None]
    assert (mask == hole).all()
    np.testing.assert_allclose(filled[hole], truth["markers"][hole], atol=0.0015)


def test_articulated_object_without_calibration_is_an_error(sims):
    sim = sims["box"]
    with pytest.raises(CalibrationError, match="calibrat"):
        solve_object(sim.object, np.full((3, len(sim.object.marker_labels), 3), np.nan))


def test_wrong_shape_is_an_error(sims):
    with pytest.raises(ArticapError, match="shape"):
        solve_object(sims["box"].object, np.zeros((3, 2, 3)))


def test_export_poses_arctic_frame_meshes_exactly_like_our_posed_vertices(sims, calibrated, rng):
    sim, cal = sims["scissors"], calibrated["scissors"]   # an oblique axis off the origin: A is far from identity
    stream, truth = simulate_sequence(sim, 200, 120.0, rng, noise=0.0, gap_fraction=0.0)
    sol = solve_object(sim.object, stream.positions, calib=cal)
    rows = arctic_rows(sol, cal).astype(np.float64)
    for part, apart in (("moving", "top"), ("base", "bottom")):
        ours = posed_vertices(sim.object, sol, cal, part)
        theirs = pose_arctic(rows, to_arctic_frame(sim.object.meshes[part].vertices, cal), apart)
        np.testing.assert_allclose(theirs, ours, atol=2e-5)   # metres; float32 rows (trans in mm) limit it


def test_labels_match_with_a_vicon_subject_prefix(sims, rng):
    sim = sims["box"]
    stream, _ = simulate_sequence(sim, 50, 120.0, rng)
    pref = stream.replace(labels=tuple(f"box:{s}" for s in stream.labels))
    pos, missing = stream_positions(sim.object, pref)
    assert not missing
    np.testing.assert_array_equal(np.isnan(pos), np.isnan(stream.positions))
    prefixed = ArticulatedObject(name="box", meshes=sim.object.meshes, marker_parts=sim.object.marker_parts,
                                 marker_labels=tuple(f"box:{s}" for s in sim.object.marker_labels),
                                 marker_positions=sim.object.marker_positions, mesh_files=sim.object.mesh_files)
    pos2, missing = stream_positions(prefixed, stream)            # object.json from a Vicon export, bare capture
    assert not missing
    np.testing.assert_array_equal(pos2, pos)
    few = stream.select(stream.labels[:2])
    with pytest.raises(LayoutError, match="base markers"):
        stream_positions(sim.object, few)


def test_marker_on_two_vicon_subjects_is_taken_from_the_objects_subject_or_is_an_error(sims, rng):
    sim = sims["box"]
    stream, _ = simulate_sequence(sim, 20, 120.0, rng)
    other = stream.positions + 1.0                       # a second subject carrying the same marker names
    both = np.concatenate([other, stream.positions], axis=1)
    labels = tuple(f"spare:{s}" for s in stream.labels) + tuple(f"box:{s}" for s in stream.labels)
    pos, missing = stream_positions(sim.object, MarkerStream(both, labels=labels, rate=120.0))
    assert not missing
    np.testing.assert_array_equal(pos, np.where(stream.visible[..., None], stream.positions, np.nan))
    labels = tuple(f"spare:{s}" for s in stream.labels) + tuple(f"crate:{s}" for s in stream.labels)
    with pytest.raises(LayoutError, match=r"marker box_b1 matches \['spare:box_b1', 'crate:box_b1'\]"):
        stream_positions(sim.object, MarkerStream(both, labels=labels, rate=120.0))


# -- real data ------------------------------------------------------------------------------------

@pytest.mark.parametrize("seq", ["box_grab_01", "box_use_01", "laptop_use_01"])
def test_real_arctic_meshes_and_trajectories_meet_accuracy_and_export_matches_arctic(seq):
    from dataclasses import replace

    from articap.sim.interaction import arctic_object

    folder = shared_data("arctic")
    name = seq.split("_")[0]
    rows = np.load(folder / "sequences" / "s1" / f"{seq}.object.npy")
    sim = replace(arctic_object(folder / "objects" / name, seed=7), range=np.radians([0.0, 120.0]))
    e = replay_arctic_sequence(sim, rows, np.random.default_rng(len(seq)))
    assert e["axis_direction_deg"] <= 0.3
    assert e["axis_distance_mm"] <= 0.5
    assert e["arti_mae_deg"] <= 0.3
    assert e["vertex_mean_mm"] <= 0.5
    # our float32 export, posed the way ARCTIC poses its own meshes, lands on ARCTIC's real rows
    assert e["arctic_vertex_mm"] <= 0.5 and e["arctic_arti_deg"] <= 0.3
    assert e["export_dtype"] == "float32"


def test_vicon_boite_solved_as_a_rigid_object_is_sub_millimetre():
    import trimesh

    from articap.capture.formats import read_markers

    stream = read_markers(shared_data("c3d", "Vicon.c3d"))
    labels = [s for s in stream.labels if s.startswith("boite:")]
    assert len(labels) == 8
    box = stream.select(labels)
    full = np.flatnonzero(box.visible.all(axis=1))
    ref = box.positions[full[0]]
    canon = ref - ref.mean(axis=0)
    obj = ArticulatedObject(name="boite", meshes={"base": trimesh.convex.convex_hull(canon)},
                            marker_labels=tuple(s.split(":")[1] for s in labels), marker_parts=("base",) * 8,
                            marker_positions=canon, mesh_files={"base": "hull.obj"})
    pos, missing = stream_positions(obj, stream)          # "boite:" prefix matched
    assert not missing
    sol = solve_object(obj, pos)
    assert sol.valid.all()                                # every frame sees >= 3 non-collinear markers
    all_seen = box.visible.all(axis=1)
    r = sol.residual_mm[all_seen]
    assert np.median(r) < 0.4 and np.mean(r < 1.0) > 0.99 and r.max() < 2.0    # mm
    # the rejected samples are real outliers: > 3 mm from the rigid body
    assert (sol.marker_residual[sol.rejected] > 0.003).all()


def test_joint_polish_reaches_the_least_squares_optimum_of_all_markers(sims, rng):
    from scipy.optimize import least_squares

    from articap.geometry.rotations import axis_angle_to_matrix, rotate_about_axis
    from articap.solvers.object_solve import _solve_spd, refine_pose

    sim = sims["laptop"]
    o = sim.object
    b, m = o.part_mask("base"), o.part_mask("moving")
    T = 6
    rv, tt, w = rng.normal(scale=0.5, size=(T, 3)), rng.normal(scale=0.3, size=(T, 3)), rng.uniform(0, 2, T)
    R = axis_angle_to_matrix(rv)
    xb = np.einsum("tij,mj->tmi", R, o.marker_positions[b]) + tt[:, None] + rng.normal(scale=0.001, size=(T, b.sum(), 3))
    can = rotate_about_axis(o.marker_positions[m], sim.axis_point, sim.axis_direction, w)
    xm = np.einsum("tij,tmj->tmi", R, can) + tt[:, None] + rng.normal(scale=0.001, size=(T, m.sum(), 3))
    xm[0, :2] = np.nan
    R0 = np.matmul(axis_angle_to_matrix(rng.normal(scale=0.02, size=(T, 3))), R)
    R1, t1, w1 = refine_pose(o.marker_positions[b], xb, o.marker_positions[m], xm, R0, tt + 0.003, w + 0.02,
                             sim.axis_point, sim.axis_direction, iterations=6)
    for f in range(T):   # the reference: scipy's least squares on the same 7 unknowns, frame by frame
        def res(z):
            Rz = axis_angle_to_matrix(z[:3])
            cz = rotate_about_axis(o.marker_positions[m], sim.axis_point, sim.axis_direction, z[6])
            rb = xb[f] - (o.marker_positions[b] @ Rz.T + z[3:6])
            rm = xm[f] - (cz @ Rz.T + z[3:6])
            return np.concatenate([rb.ravel(), rm[np.isfinite(rm).all(axis=1)].ravel()])
        ref = least_squares(res, np.concatenate([rv[f], tt[f], [w[f]]]), xtol=1e-15, ftol=1e-15, gtol=1e-15)
        ours = np.concatenate([Rotation.from_matrix(R1[f]).as_rotvec(), t1[f], [w1[f]]])
        assert (res(ours) ** 2).sum() <= (ref.cost * 2) * (1 + 1e-9)     # at least as low a cost
        np.testing.assert_allclose(R1[f], axis_angle_to_matrix(ref.x[:3]), atol=1e-7)
        np.testing.assert_allclose(t1[f], ref.x[3:6], atol=1e-8)       # metres
        assert abs(w1[f] - ref.x[6]) < 1e-7
    # the batched Cholesky against numpy's solver
    A = rng.normal(size=(50, 4, 4))
    A = np.matmul(A, A.transpose(0, 2, 1)) + 0.1 * np.eye(4)
    g = rng.normal(size=(50, 4))
    np.testing.assert_allclose(_solve_spd(A, g), np.linalg.solve(A, g[..., None])[..., 0], rtol=1e-9, atol=1e-12)


def test_a_rest_frame_calibration_measures_the_solve_from_that_frame_too(sims):
    sim = sims["box"]
    stream, truth = simulate_calibration(sim, 1200, 120.0, np.random.default_rng(17))
    pos = stream.positions
    # a nearly closed frame (3-6 degrees): the calibration's angles, and the solve's, start there
    open_ = np.flatnonzero(np.isfinite(pos).all(axis=(1, 2)) & (truth["arti"] > np.radians(3))
                           & (truth["arti"] < np.radians(6)))[0]
    cal = calibrate_object(sim.object, pos, rest_frame=int(open_))
    assert cal.rest == f"frame {open_}" and set(cal.moving_rest) == set(sim.object.labels_of("moving"))
    import json

    from articap.calib.axis import AxisCalibration
    cal = AxisCalibration.from_dict(json.loads(json.dumps(cal.to_dict())))     # through calib.json
    use, tu = simulate_sequence(sim, 600, 120.0, np.random.default_rng(18))
    sol = solve_object(sim.object, use.positions, calib=cal)
    off = np.degrees(sol.arti[sol.valid] - (tu["arti"][sol.valid] - truth["arti"][open_]))
    off = (off + 180) % 360 - 180
    assert np.abs(off).mean() < 0.3     # degrees: zero is the rest frame's articulation


def test_markers_in_other_units_than_object_json_are_an_error(sims, rng):
    from articap.solvers.object_solve import check_marker_scale

    sim = sims["laptop"]
    stream, _ = simulate_sequence(sim, 60, 120.0, rng)
    assert abs(check_marker_scale(sim.object, stream.positions) - 1) < 0.01
    with pytest.raises(LayoutError, match=r"spaced 1000 times as far apart as in object.json \(a unit mix-up"):
        check_marker_scale(sim.object, stream.positions * 1000, "take.c3d")
    with pytest.raises(LayoutError, match=r"take.c3d: object laptop: the captured markers are spaced 0.5 times"):
        check_marker_scale(sim.object, stream.positions * 0.5, "take.c3d")


def upsample_arctic(rows, rate_in: float = 30.0, rate_out: float = 120.0):
    """ARCTIC rows (T, 7) [arti, rot, trans mm] at rate_in -> arti (N,), rot (N, 3), trans (N, 3) metres
    at rate_out, smooth: cubic splines for angle and translation, a rotation spline for the orientation."""
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, RotationSpline

    rows = np.asarray(rows, dtype=np.float64)
    tk = np.arange(len(rows)) / rate_in
    tn = np.arange(int(np.floor(tk[-1] * rate_out + 1e-9)) + 1) / rate_out
    arti = CubicSpline(tk, rows[:, 0])(tn)
    trans = CubicSpline(tk, rows[:, 4:7] / 1000.0)(tn)
    rot = RotationSpline(tk, Rotation.from_rotvec(rows[:, 1:4]))(tn).as_rotvec()
    return arti, rot, trans


def replay_arctic_sequence(sim, rows, rng, *, calib_frames: int = 1200, noise: float = 0.0003,
                           gap_fraction: float = 0.05) -> dict:
    """Calibrate `sim` from a simulated sweep, replay `rows` (ARCTIC, 30 Hz) at 120 Hz, solve, and
    return object_errors plus `arctic_vertex_mm`: mean vertex distance (both parts, valid frames at
    the original 30 Hz) between ARCTIC's rows and our export, both posed ARCTIC's way."""
    from articap.calib.axis import calibrate_object
    from articap.capture.formats.arctic import arctic_rows, pose_arctic
    from articap.sim.captures import simulate_calibration, simulate_object_capture
    from articap.solvers.evaluation import object_errors
    from articap.solvers.object_solve import solve_object

    stream_c, _ = simulate_calibration(sim, calib_frames, 120.0, rng, noise=noise, gap_fraction=gap_fraction)
    cal = calibrate_object(sim.object, stream_c.positions)
    arti, rot, trans = upsample_arctic(rows)
    stream, truth = simulate_object_capture(sim, arti, rot, trans, 120.0, rng, noise=noise, gap_fraction=gap_fraction)
    sol = solve_object(sim.object, stream.positions, calib=cal)
    err = object_errors(sim.object, sol, cal, truth)
    ours = arctic_rows(sol, cal)[::4].astype(np.float64)   # 120 Hz frame 4k is ARCTIC's frame k
    rows = np.asarray(rows, dtype=np.float64)[: len(ours)]
    ok = np.isfinite(ours).all(axis=1)
    d = []
    for part, ppart in (("moving", "top"), ("base", "bottom")):
        v = np.asarray(sim.object.meshes[part].vertices)
        d.append(np.linalg.norm(pose_arctic(rows[ok], v, ppart) - pose_arctic(ours[ok], v, ppart), axis=2))
    err["arctic_vertex_mm"] = float(1000 * np.concatenate(d, axis=1).mean())
    err["arctic_arti_deg"] = float(np.degrees(np.abs(ours[ok, 0] - rows[ok, 0])).mean())
    err["export_dtype"] = str(arctic_rows(sol, cal).dtype)
    return err
