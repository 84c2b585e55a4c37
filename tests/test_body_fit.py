"""articap.solvers.body_fit against simulated ground truth (articap.sim.bodies) on the stand-in body and, once
it is in the package, the open body: accuracy in mm, invalid frames, unmarked sub-trees, the reduced model."""
import numpy as np
import pytest

from articap.errors import LayoutError, ModelError
from articap.geometry.rotations import axis_angle_to_matrix
from articap.sim.bodies import reach_hold_motion, segment_layout, simulate_body
from articap.sim.stand_in_body import LEG_JOINTS, stand_in_body, stand_in_layout
from articap.solvers.body_fit import (
    BODY_FIT,
    body_rig,
    fit_body,
    fit_body_sequence,
    joint_names,
    marked_joints,
    sub_model,
)
from articap.solvers.evaluation import mpjpe, rest_shape_error
from articap.solvers.kinematics import positions
from articap.solvers.lbs import forward
from articap.solvers.rig_fit import observations
from articap.solvers.stage_one import select_frames

RATE = 120.0


def _open_body():
    mod = pytest.importorskip("articap.solvers.open_body", reason="the open body is not in this build yet")
    return mod.open_body()


def _model_and_layout(name, rng):
    if name == "standin":
        m = stand_in_body()
        return m, stand_in_layout(m)
    m = _open_body()
    return m, segment_layout(m, rng)


def _capture(model, layout, seed, frames=360, **kw):
    rng = np.random.default_rng(seed)
    shape = rng.normal(scale=1.0, size=model.n_shape)
    pose, trans = reach_hold_motion(model, frames, RATE, rng, still=kw.pop("still", ()))
    stream, truth = simulate_body(model, layout, pose, shape, trans, RATE, rng, noise=0.0005, **kw)
    return stream, truth


def _vertex_error(model, fit, truth):
    v = fit.valid
    est = forward(model, fit.pose[v], fit.shape, fit.trans[v]).vertices
    tru = forward(model, truth["pose"][v], truth["shape"], truth["trans"][v]).vertices
    return float(np.linalg.norm(est - tru, axis=-1).mean())


@pytest.fixture(scope="module", params=["standin", "open"])
def solved(request):
    from dataclasses import replace

    from articap.solvers.body_fit import BODY_SHAPE

    rng = np.random.default_rng(7)
    model, layout = _model_and_layout(request.param, rng)
    stream, truth = _capture(model, layout, 11)
    # BODY_SHAPE's prior is per standard deviation of a population (the open body's, SMPL-X's coefficients);
    # the stand-in's random shape fields have no population, their coefficients move its markers by less
    cfg = replace(BODY_SHAPE, shape_prior=1e-4) if request.param == "standin" else BODY_SHAPE
    fit, brig, info = fit_body(model, layout, stream, shape_cfg=cfg)
    return model, layout, stream, truth, fit, brig, info


def test_exact_model_with_half_mm_noise_recovers_pose_within_5_mm(solved):
    model, _, _, truth, fit, _, _ = solved
    assert fit.valid.all()
    err, _ = mpjpe(fit.joints, truth["joints"], fit.valid)
    assert err <= 0.005                                    # 5 mm root-relative MPJPE
    assert _vertex_error(model, fit, truth) <= 0.005       # 5 mm mean vertex error, world frame
    assert np.abs(fit.trans - truth["trans"]).max() < 0.01


def test_marker_rms_is_at_the_noise_level(solved):
    *_, fit, _, _ = solved
    assert 0.0003 < fit.marker_rms <= 0.001   # 0.5 mm per coordinate: ~0.87 mm in 3D before the fit absorbs some


def test_stage_one_recovers_the_shape_within_3_mm(solved):
    model, _, _, truth, fit, _, info = solved
    assert rest_shape_error(model, fit.shape, truth["shape"]) <= 0.003
    assert len(info["frames"]) >= 12 and info["rms"] < 0.001


def test_stage_one_recovers_the_marker_placements(solved):
    _, _, _, truth, _, brig, _ = solved
    got = brig.offsets_by_label()
    err = [np.linalg.norm(got[lab] - truth["offsets"][lab]) for lab in brig.labels]
    assert np.median(err) < 0.002   # 2 mm, from a 9.5 mm offset with 0.5 mm placement jitter


def test_frames_below_the_marker_count_are_invalid_and_nan():
    model = stand_in_body()
    layout = stand_in_layout(model)
    stream, truth = _capture(model, layout, 3, frames=240)
    pos = stream.positions.copy()
    pos[100:120, 6:] = np.nan               # 6 markers left: below BODY_FIT.min_markers (10)
    pos[150, :] = np.nan                    # nothing seen
    fit, _, _ = fit_body(model, layout, stream.replace(positions=pos, visible=np.isfinite(pos).all(-1)))
    bad = np.zeros(240, bool)
    bad[100:120] = bad[150] = True
    assert BODY_FIT.min_markers == 10
    np.testing.assert_array_equal(fit.valid, ~bad)
    for a in (fit.pose, fit.trans, fit.joints, fit.fitting_err, fit.residual):
        assert np.isnan(a[bad]).all()
    for a in (fit.pose, fit.trans, fit.joints, fit.fitting_err):
        assert np.isfinite(a[~bad]).all()
    seen = np.isfinite(pos).all(-1)
    assert np.isfinite(fit.residual[~bad][seen[~bad]]).all() and np.isnan(fit.residual[~seen]).all()
    err, _ = mpjpe(fit.joints, truth["joints"], fit.valid)
    assert err <= 0.005   # the frames after the hole are tracked again


def test_unmarked_legs_stay_at_rest_and_the_upper_body_is_fitted():
    model = stand_in_body()
    layout = stand_in_layout(model, legs=False)
    legs = [joint_names(model).index(n) for n in LEG_JOINTS]
    stream, truth = _capture(model, layout, 5, frames=240, still=legs)
    fit, brig, _ = fit_body(model, layout, stream)
    assert not set(legs) & set(brig.keep.tolist())          # the legs are not in the solve
    cols = (3 * np.array(legs)[:, None] + np.arange(3)).ravel()
    assert np.all(fit.pose[:, cols] == 0.0)                 # exactly at the mean pose
    upper = [j for j in range(model.n_joints) if j not in legs]
    err, _ = mpjpe(fit.joints[:, upper], truth["joints"][:, upper], fit.valid)
    assert err <= 0.005
    assert fit.marker_rms <= 0.001


def test_sub_model_moves_the_markers_as_the_whole_model_does():
    rng = np.random.default_rng(0)
    model = stand_in_body()
    J = model.n_joints
    layout = stand_in_layout(model, legs=False)
    keep = body_rig(model, layout).keep
    assert len(keep) < J and 0 in keep
    pm = np.zeros((J, 3))
    pm[keep] = rng.normal(scale=0.2, size=(len(keep), 3))   # a mean pose on the kept joints is carried over
    from dataclasses import replace
    model = replace(model, pose_mean=pm.ravel())
    brig = body_rig(model, layout)
    np.testing.assert_array_equal(brig.keep, keep)
    pose = np.zeros((5, 3 * J))
    cols = (3 * keep[:, None] + np.arange(3)).ravel()
    pose[:, cols] = rng.normal(scale=0.4, size=(5, len(cols)))
    full = forward(model, pose, None, None, vertex_ids=brig.rig.vertex).vertices
    R = axis_angle_to_matrix((pose + pm.ravel()).reshape(5, J, 3)[:, keep])
    sub = positions(brig.rig.kinematics(offsets=np.zeros((len(layout), 3))), R, np.zeros((5, 3)))
    np.testing.assert_allclose(sub, full, atol=1e-12)
    assert sub_model(model, np.arange(J)) is model
    # a leg with a mean pose moves the markers through its correctives: it is kept
    pm[joint_names(stand_in_body()).index("left_knee")] = 0.1
    assert len(body_rig(replace(model, pose_mean=pm.ravel()), layout).keep) == len(keep) + 2


def test_marked_joints_are_closed_under_parents():
    model = stand_in_body()
    names = joint_names(model)
    wrist = names.index("left_wrist")
    v = np.flatnonzero(model.weights[:, wrist] == 1.0)[:1]
    keep = marked_joints(model, v)
    assert [names[j] for j in keep] == ["pelvis", "spine", "chest", "left_clavicle", "left_shoulder", "left_elbow",
                                        "left_wrist"]


def test_a_joint_a_marker_barely_moves_is_held_at_rest_and_its_weight_goes_to_its_parent():
    """The open body's Plug-in Gait RFIN carries 8 % of right_index1: that finger stays out of the solve, and the
    sub-model puts the marker's vertex where the whole body does with the finger at rest."""
    from articap.sim.bodies import body_model
    from articap.solvers.body_fit import MIN_MARKED_WEIGHT, sub_model

    model, layout = body_model()
    names = joint_names(model)
    fin = layout["RFIN"]["vertex"]
    index1 = names.index("right_index1")
    assert 0 < model.weights[fin, index1] < MIN_MARKED_WEIGHT
    keep = marked_joints(model, np.array([fin]))
    assert index1 not in keep and index1 in marked_joints(model, np.array([fin]), min_weight=0.0)
    sub = sub_model(model, keep)
    assert np.allclose(sub.weights.sum(1), 1.0)
    rng = np.random.default_rng(5)
    pose = np.zeros((3, model.n_joints, 3))
    pose[:, keep] = rng.normal(scale=0.3, size=(3, len(keep), 3))
    want = forward(model, pose.reshape(3, -1), vertex_ids=[fin]).vertices
    got = forward(sub, pose[:, keep].reshape(3, -1), vertex_ids=[fin]).vertices
    assert np.abs(got - want).max() < 1e-12


def test_select_frames_covers_a_marker_the_best_frames_miss():
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(200, 20, 3))
    obs[:, 19] = np.nan
    obs[[5, 77, 140], 19] = 0.0             # marker 19 seen in three frames only
    obs[[5, 77, 140], :10] = np.nan         # ... which see few other markers
    plain = select_frames(obs, 12, 8)
    assert not np.isin([5, 77, 140], plain).any()
    covered = select_frames(obs, 12, 8, cover=3)
    assert np.isin([5, 77, 140], covered).all() and len(covered) == 15


def test_stage_two_with_the_stage_one_of_another_capture():
    model = stand_in_body()
    layout = stand_in_layout(model)
    s1, truth = _capture(model, layout, 21, frames=240)
    _, brig, _ = fit_body(model, layout, s1)
    # the same subject (shape, placements) in another take: only stage II runs
    rng = np.random.default_rng(22)
    pose, trans = reach_hold_motion(model, 120, RATE, rng)
    s2, t2 = simulate_body(model, layout, pose, truth["shape"], trans, RATE, rng, noise=0.0005, offset_jitter=0.0)
    fit = fit_body_sequence(brig, observations(s2, brig.rig))
    err, _ = mpjpe(fit.joints, t2["joints"], fit.valid)
    assert err <= 0.005


def test_a_layout_vertex_the_model_lacks_names_the_marker():
    model = stand_in_body()
    with pytest.raises(ModelError, match="marker chest_9 sits on vertex 100000"):
        body_rig(model, {**stand_in_layout(model), "chest_9": {"vertex": 100000, "offset": 0.01}})


def test_a_capture_without_body_markers_is_one_line():
    model = stand_in_body()
    stream, _ = _capture(model, stand_in_layout(model), 2, frames=20)
    stream = stream.replace(labels=tuple(f"other{i}" for i in range(stream.n_markers)))
    with pytest.raises(LayoutError, match="none of the body's 57 markers"):
        fit_body(model, stand_in_layout(model), stream)


def test_compiled_stage_two_matches_the_dense_path_on_the_open_body(monkeypatch):
    """The compiled path (chain blocks only, rig_kernels) against the dense numpy product over every Jacobian
    block, on a short open-body capture with markers on the torso, arms, legs, head and fingertips: the same
    joints to 1e-6 m, and the same normal equations block by block (a dropped block would show)."""
    from articap.solvers import marker_solve
    from articap.solvers.marker_solve import FrameProblem
    from articap.solvers.tracking import init_frames

    model = _open_body()
    rng = np.random.default_rng(3)
    layout = segment_layout(model, rng)
    stream, _ = _capture(model, layout, 4, frames=60)
    brig = body_rig(model, layout, shape=rng.normal(scale=0.5, size=model.n_shape))
    kin = brig.rig.kinematics()
    assert kin.compiled and kin.posedirs is None and len(brig.keep) == model.n_joints
    obs = observations(stream, brig.rig)
    fast = fit_body_sequence(brig, obs)
    R, t = init_frames(brig.rig, obs[:8], BODY_FIT)
    R = R @ axis_angle_to_matrix(rng.normal(scale=0.1, size=R.shape[:2] + (3,)))   # off the optimum
    prob = FrameProblem(kin, obs[:8], BODY_FIT, prev=(R, t + 0.01, np.ones(8)))
    assert prob.compiled
    _, cache = prob.cost(R, t)
    H, g = prob.normal(R, t, cache)
    step = prob.step(R, t, cache, np.full(8, 1e-3))
    monkeypatch.setattr(marker_solve, "SPARSE_NORMAL", False)
    dense_prob = FrameProblem(kin, obs[:8], BODY_FIT, prev=(R, t + 0.01, np.ones(8)))
    assert not dense_prob.compiled
    c_dense, cache_d = dense_prob.cost(R, t)
    np.testing.assert_allclose(prob.cost(R, t)[0], c_dense, rtol=1e-12)
    Hd, gd = dense_prob.normal(R, t, cache_d)
    assert np.abs(Hd).max() > 0
    np.testing.assert_allclose(H, Hd, rtol=0, atol=1e-9 * np.abs(Hd).max())
    np.testing.assert_allclose(g, gd, rtol=0, atol=1e-9 * np.abs(gd).max())
    np.testing.assert_allclose(step, dense_prob.step(R, t, cache_d, np.full(8, 1e-3)), rtol=0, atol=1e-9)
    slow = fit_body_sequence(brig, obs)
    np.testing.assert_array_equal(fast.valid, slow.valid)
    assert np.nanmax(np.abs(fast.joints - slow.joints)) < 1e-6
    assert np.nanmax(np.abs(fast.residual - slow.residual)) < 1e-6


def test_open_body_sub_tree_without_fingers_drops_them():
    model = _open_body()
    names = joint_names(model)
    body = [j for j, n in enumerate(names) if not any(f in n for f in ("thumb", "index", "middle", "ring", "pinky"))]
    layout = segment_layout(model, np.random.default_rng(0), joints=body)
    brig = body_rig(model, layout)
    assert len(brig.keep) < model.n_joints and brig.rig.model.joint_names == tuple(names[j] for j in brig.keep)
    assert not brig.rig.model.has_posedirs
