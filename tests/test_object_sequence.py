import numpy as np
import pytest
from conftest import shared_data

from articap.calib.axis import calibrate_object
from articap.errors import ArticapError
from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from articap.sim.captures import simulate_calibration, simulate_object_capture, simulate_sequence
from articap.sim.objects import procedural_objects
from articap.solvers.arctic_metrics import acc_error
from articap.solvers.object_sequence import (
    SequenceConfig,
    bridge_frames,
    object_model,
    refine_sequence,
    sequence_residuals,
    solve_object_sequence,
)
from articap.solvers.object_solve import posed_object, solve_object

RATE = 120.0


@pytest.fixture(scope="module")
def laptop():
    sim = procedural_objects()["laptop"]
    stream, _ = simulate_calibration(sim, 1200, RATE, np.random.default_rng(3))
    return sim, calibrate_object(sim.object, stream.positions)


def _errors(sim, sol, cal, truth, frames):
    """(T,) mean vertex error (m) and the ACC (m/s^2) of the object (vertices relative to the base's centroid)
    against the truth, over `frames`."""
    o = sim.object
    est = posed_object(o, sol.R, sol.trans, sol.arti, cal)
    tru = posed_object(o, axis_angle_to_matrix(truth["rot"]), truth["trans"], truth["arti"],
                    axis=(truth["axis_point"], truth["axis_direction"]))
    nb = len(o.meshes["base"].vertices)
    err = np.linalg.norm(est - tru, axis=2).mean(axis=1)
    acc = acc_error(est - est[:, :nb].mean(axis=1, keepdims=True), tru - tru[:, :nb].mean(axis=1, keepdims=True), RATE, frames)
    return np.where(frames, err, np.nan), float(np.nanmean(acc))


def _angular_speed(rot):
    R = axis_angle_to_matrix(rot)
    om = np.linalg.norm(matrix_to_axis_angle(R[1:] @ R[:-1].transpose(0, 2, 1)), axis=1)
    return np.concatenate([[om[0]], np.maximum(om[1:], om[:-1]), [om[-1]]]) * RATE


def test_sequence_estimate_beats_the_per_frame_solve_without_lag_on_fast_motion(laptop):
    sim, cal = laptop
    stream, truth = simulate_sequence(sim, 600, RATE, np.random.default_rng(41), noise=0.0003, gap_fraction=0.05,
                                      motion={"max_speed": 0.6})
    pf = solve_object(sim.object, stream.positions, calib=cal)
    sol, report = solve_object_sequence(sim.object, stream.positions, cal, rate=RATE, per_frame=pf)
    v = pf.valid
    e0, acc0 = _errors(sim, pf, cal, truth, v)
    e1, acc1 = _errors(sim, sol, cal, truth, v)
    assert np.nanmean(e1) < 0.7 * np.nanmean(e0) and np.nanmean(e1) < 0.15e-3      # metres: 0.15 mm
    a0 = np.degrees(np.abs(pf.arti - truth["arti"]))[v].mean()
    a1 = np.degrees(np.abs(sol.arti - truth["arti"]))[v].mean()
    assert a1 < 0.8 * a0
    assert acc1 < acc0 / 3
    # no lag: on the fastest 5 % of frames the estimate is no worse than the per-frame solve
    fast = np.argsort(np.where(v, _angular_speed(truth["rot"]), -1))[::-1][: int(0.05 * v.sum())]
    assert np.mean(e1[fast]) <= np.mean(e0[fast])
    assert 0.25 < report.sigma_mm < 0.35                         # the simulated 0.3 mm, from the residuals
    assert sol.valid.sum() == v.sum() and np.isfinite(sol.arti[v]).all()


def test_a_base_marker_dropout_is_bridged_and_flagged_and_a_long_one_stays_invalid(laptop):
    sim, cal = laptop
    stream, truth = simulate_sequence(sim, 600, RATE, np.random.default_rng(42), noise=0.0003, gap_fraction=0.0)
    pos = stream.positions.copy()
    b = sim.object.part_mask("base")
    pos[200:224][:, b] = np.nan                                  # 0.2 s without any base marker
    pos[400:460] = np.nan                                        # 0.5 s without any marker: beyond the limit
    sol, report = solve_object_sequence(sim.object, pos, cal, rate=RATE)
    gap = np.zeros(len(pos), bool)
    gap[200:224] = True
    assert sol.bridged[gap].all() and not sol.valid[gap].any() and report.bridged == 24
    err, _ = _errors(sim, sol, cal, truth, gap)
    assert np.nanmax(err[gap]) < 2e-3                            # metres
    assert np.isfinite(sol.uncertainty_mm[gap]).all() and (sol.uncertainty_mm[gap] > 0).all()
    assert np.isnan(sol.uncertainty_mm[~sol.bridged]).all()
    assert not sol.bridged[400:460].any() and not sol.valid[400:460].any()
    assert np.isnan(sol.arti[400:460]).all() and np.isnan(sol.trans[400:460]).all()
    # the moving markers seen in the gap are used there
    assert sol.used[200:224][:, ~b].any()


def test_bridge_frames_takes_short_inner_runs_only():
    valid = np.array([0, 1, 1, 0, 0, 1, 0, 0, 0, 1, 0], bool)
    np.testing.assert_array_equal(bridge_frames(valid, 2), [0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(bridge_frames(valid, 3), [0, 0, 0, 1, 1, 0, 1, 1, 1, 0, 0])


def test_spikes_are_dropped_by_the_sequence_estimate(laptop):
    sim, cal = laptop
    stream, truth = simulate_sequence(sim, 600, RATE, np.random.default_rng(43), spikes=8)
    sol, _ = solve_object_sequence(sim.object, stream.positions, cal, rate=RATE)
    col = {s: i for i, s in enumerate(sim.object.marker_labels)}
    for label, frame in truth["spikes"]:
        assert not sol.used[frame, col[label]], (label, frame)
    err, _ = _errors(sim, sol, cal, truth, sol.valid)
    assert np.nanmean(err) < 0.2e-3
    assert np.nanmax(sol.residual_mm) < 2.0


def test_rigid_object_sequence_keeps_zero_articulation(rng):
    from articap.solvers.objects import ArticulatedObject

    o = procedural_objects()["box"].object
    b = o.part_mask("base")
    obj = ArticulatedObject(name="crate", meshes={"base": o.meshes["base"]}, marker_labels=tuple(o.labels_of("base")),
                            marker_parts=("base",) * int(b.sum()), marker_positions=o.marker_positions[b],
                            mesh_files={"base": "base.obj"})
    t = np.arange(300) / RATE
    rot = np.stack([0.5 * np.sin(2 * t), 0.3 * np.cos(3 * t), t], axis=1)
    trans = np.stack([0.2 * np.sin(t), 0.1 * t, 0.05 * np.cos(4 * t)], axis=1)
    stream, truth = simulate_object_capture(obj, np.zeros(300), rot, trans, RATE, rng, gap_fraction=0.05)
    pf = solve_object(obj, stream.positions)
    sol, _ = solve_object_sequence(obj, stream.positions, rate=RATE, per_frame=pf)
    assert (sol.arti[sol.valid] == 0).all()
    e0 = np.linalg.norm(pf.trans - truth["trans"], axis=1)[pf.valid].mean()
    e1 = np.linalg.norm(sol.trans - truth["trans"], axis=1)[pf.valid].mean()
    assert e1 < 0.75 * e0


def test_gauss_newton_reaches_the_minimum_scipy_finds_on_the_stacked_problem(laptop, rng):
    from scipy.optimize import least_squares

    sim, cal = laptop
    T = 10
    stream, truth = simulate_sequence(sim, T, RATE, rng, noise=0.001, gap_fraction=0.1)
    model = object_model(sim.object, cal)
    x = np.nan_to_num(stream.positions)
    used = np.isfinite(stream.positions[..., 0])
    used[4] = False
    used[4, :2] = True                                            # a frame with two markers: the prior carries it
    W = np.tile([1e6, 1e8, 1e5], (T - 2, 1))
    R0 = axis_angle_to_matrix(truth["rot"] + 0.01)
    t0, w0 = truth["trans"] + 0.002, truth["arti"] + 0.02
    R, t, w = refine_sequence(model, R0, t0, w0, x, used, 0.001, W, np.ones(T, bool), iterations=12, huber=np.inf)
    ours = np.column_stack([matrix_to_axis_angle(R), t, w])
    start = np.column_stack([truth["rot"] + 0.01, t0, w0])
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):   # a loaded machine's threads slow its 70 x 70 algebra
        ref = least_squares(lambda p: sequence_residuals(model, p.reshape(T, 7), x, used, 0.001, W), start.ravel(),
                            xtol=1e-15, ftol=1e-15, gtol=1e-15)
    cost = (sequence_residuals(model, ours, x, used, 0.001, W) ** 2).sum()
    assert cost <= 2 * ref.cost * (1 + 1e-8)
    np.testing.assert_allclose(t, ref.x.reshape(T, 7)[:, 3:6], atol=1e-7)          # metres
    np.testing.assert_allclose(w, ref.x.reshape(T, 7)[:, 6], atol=1e-6)            # radians


def test_bad_rate_is_an_error(laptop):
    sim, cal = laptop
    with pytest.raises(ArticapError, match="rate"):
        solve_object_sequence(sim.object, np.zeros((3, len(sim.object.marker_labels), 3)), cal, rate=0.0)


def test_fixed_process_noise_skips_the_cross_validation(laptop):
    sim, cal = laptop
    stream, _ = simulate_sequence(sim, 200, RATE, np.random.default_rng(44))
    _, report = solve_object_sequence(sim.object, stream.positions, cal, rate=RATE,
                                      config=SequenceConfig(process=(20.0, 2.0, 20.0)))
    assert report.cv == {} and np.allclose(report.process, [20.0, 2.0, 20.0])


# -- real motions -------------------------------------------------------------------------------------

def test_real_arctic_motion_meets_the_sequence_goals():
    """A held-out ARCTIC motion (box_use_01, its first 8 s) replayed at 120 Hz: 0.3 mm noise, 5 % gaps."""
    from dataclasses import replace

    from test_object_solve import upsample_arctic

    from articap.sim.interaction import arctic_object

    folder = shared_data("arctic")
    rows = np.load(folder / "sequences" / "s1" / "box_use_01.object.npy")[:240]
    sim = replace(arctic_object(folder / "objects" / "box", seed=7), range=np.radians([0.0, 120.0]))
    rng = np.random.default_rng(10)
    stream_c, _ = simulate_calibration(sim, 1200, RATE, rng)
    cal = calibrate_object(sim.object, stream_c.positions)
    stream, truth = simulate_object_capture(sim, *upsample_arctic(rows), RATE, rng, noise=0.0003, gap_fraction=0.05)
    pf = solve_object(sim.object, stream.positions, calib=cal)
    sol, _ = solve_object_sequence(sim.object, stream.positions, cal, rate=RATE, per_frame=pf)
    v = pf.valid
    e0, acc0 = _errors(sim, pf, cal, truth, v)
    e1, acc1 = _errors(sim, sol, cal, truth, v)
    assert np.nanmean(e1) <= 0.15e-3                              # metres
    assert np.degrees(np.abs(sol.arti - truth["arti"]))[v].mean() <= 0.15
    assert acc1 <= acc0 / 3
    fast = np.argsort(np.where(v, _angular_speed(truth["rot"]), -1))[::-1][: int(0.05 * v.sum())]
    assert np.mean(e1[fast]) <= np.mean(e0[fast])


def test_a_long_sequence_solved_in_overlapping_pieces_matches_one_solve(laptop, monkeypatch):
    import articap.solvers.object_sequence as osq

    sim, cal = laptop
    stream, _ = simulate_sequence(sim, 700, RATE, np.random.default_rng(45), noise=0.0003, gap_fraction=0.05)
    cfg = SequenceConfig(factor=1.0)
    a, _ = solve_object_sequence(sim.object, stream.positions, cal, rate=RATE, config=cfg)
    monkeypatch.setattr(osq, "SEQUENCE_PIECE", 300)
    monkeypatch.setattr(osq, "SEQUENCE_OVERLAP", 100)
    b, _ = solve_object_sequence(sim.object, stream.positions, cal, rate=RATE, config=cfg)
    np.testing.assert_allclose(b.trans[a.valid], a.trans[a.valid], atol=2e-6)        # metres: 2 microns
    np.testing.assert_allclose(b.arti[a.valid], a.arti[a.valid], atol=2e-5)          # radians
    assert osq.spread_windows(10 ** 6, osq.CV_SHARE, osq.CV_WINDOW, osq.CV_WINDOWS).sum() == 4 * osq.CV_WINDOW
