"""The one kinematics: chain, skinned points and their Jacobians against finite differences and `forward`."""
import numpy as np
from test_lbs import blended_model, numeric_jacobian
from tree_models import tree_layout, tree_with_correctives

from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from articap.solvers.kinematics import (
    chain,
    jacobian,
    make_kinematics,
    positions,
    shape_jacobian,
    skin_points,
    subtree_matrix,
    vertex_kinematics,
)
from articap.solvers.lbs import LBSModel, forward
from articap.solvers.marker_rig import make_rig, marker_positions
from articap.solvers.marker_solve import apply_step


def test_pose_jacobian_matches_central_differences(rng):
    m = tree_with_correctives(rng)
    rig = make_rig(m, tree_layout(m), shape=rng.normal(size=10))
    kin = rig.kinematics()
    R = axis_angle_to_matrix(rng.normal(scale=0.6, size=(3, 16, 3)))
    t = rng.normal(size=(3, 3))
    Rg, o = chain(kin.parents, kin.J_rest, R, t)
    A = jacobian(kin, R, Rg, o, skin_points(kin, R, Rg, o)[1])
    eps = 1e-6
    for i in range(A.shape[-1]):
        d = np.zeros((3, A.shape[-1]))
        d[:, i] = eps
        xp = marker_positions(rig, *apply_step(R, t, d))
        xm = marker_positions(rig, *apply_step(R, t, -d))
        np.testing.assert_allclose(A[..., i], (xp - xm) / (2 * eps), atol=1e-8)


def test_shape_jacobian_matches_central_differences(rng):
    m = tree_with_correctives(rng)
    rig = make_rig(m, tree_layout(m))
    R = axis_angle_to_matrix(rng.normal(scale=0.6, size=(2, 16, 3)))
    t = rng.normal(size=(2, 3))
    kin = rig.kinematics()
    G = shape_jacobian(kin, chain(kin.parents, kin.J_rest, R, t)[0])
    eps = 1e-6
    for s in range(10):
        b = np.zeros(10)
        b[s] = eps
        xp = marker_positions(rig.with_fit(b, rig.offsets), R, t)
        xm = marker_positions(rig.with_fit(-b, rig.offsets), R, t)
        np.testing.assert_allclose(G[..., s], (xp - xm) / (2 * eps), atol=1e-9)


def test_vertices_are_forwards_and_their_jacobians_match_finite_differences_of_forward(rng):
    """Pose (local increments, correctives included), translation and shape, checked against `forward`."""
    m = blended_model(rng)
    ids = np.array([0, 5, 17, 39])
    pose = rng.normal(scale=0.8, size=(2, 15))
    pose[1, 3:6] = -m.pose_mean[3:6]  # a joint exactly at the identity
    shape, trans = rng.normal(size=3), rng.normal(size=(2, 3))
    kin = vertex_kinematics(m, ids, shape)
    R = axis_angle_to_matrix((pose + m.pose_mean).reshape(2, 5, 3))
    Rg, o = chain(kin.parents, kin.J_rest, R, trans)
    x, xk, _ = skin_points(kin, R, Rg, o)
    np.testing.assert_allclose(x, forward(m, pose, shape, trans).vertices[:, ids], atol=1e-14)  # same numbers
    A = jacobian(kin, R, Rg, o, xk)
    G = shape_jacobian(kin, Rg)
    for t in range(2):
        def f(d):  # forward at R exp([delta]x), t + delta_t, through the axis-angle the model file holds
            Rd, td = apply_step(R[t:t + 1], trans[t:t + 1], d[None])
            return forward(m, matrix_to_axis_angle(Rd[0]).ravel() - m.pose_mean, shape, td[0]).vertices[ids]
        num = numeric_jacobian(f, np.zeros(18))
        np.testing.assert_allclose(A[t], num, atol=1e-5 * np.abs(num).max())  # relative 1e-5 of the largest entry
        p = (pose[t], trans[t])
        num_s = numeric_jacobian(lambda b: forward(m, p[0], b, p[1]).vertices[ids], shape)
        np.testing.assert_allclose(G[t], num_s, atol=1e-5 * np.abs(num_s).max())


def test_pose_corrective_jacobian_matches_finite_differences(rng):
    """The corrective part alone: a model whose skinning is rigid (root only) moves points through posedirs."""
    m = blended_model(rng)
    rigid = LBSModel(m.v_template, m.shapedirs, m.posedirs * 10, m.J_regressor, np.eye(5)[np.zeros(40, int)],
                     m.parents, m.faces, m.tip_vertices, m.pose_mean, "rigid")
    kin = vertex_kinematics(rigid, np.arange(40))
    R = axis_angle_to_matrix(rng.normal(scale=0.7, size=(1, 5, 3)))
    t = np.zeros((1, 3))
    Rg, o = chain(kin.parents, kin.J_rest, R, t)
    A = jacobian(kin, R, Rg, o, skin_points(kin, R, Rg, o)[1])
    num = numeric_jacobian(lambda d: positions(kin, *apply_step(R, t, d[None]))[0], np.zeros(18))
    assert np.abs(num[..., 3:15]).max() > 1e-3  # the correctives do move the points
    np.testing.assert_allclose(A[0], num, atol=1e-6 * np.abs(num).max())


def test_extra_points_skin_like_vertices_of_a_model_without_correctives(rng):
    m = blended_model(rng)
    zero_pd = LBSModel(m.v_template, m.shapedirs, np.zeros_like(m.posedirs), m.J_regressor, m.weights,
                       m.parents, m.faces, m.tip_vertices, m.pose_mean, "tree0")
    ids = np.arange(10)
    kin = make_kinematics(zero_pd, m.v_template[ids], m.weights[ids], m.shapedirs[ids], None, np.array([0.5, -1, 0]))
    assert kin.posedirs is None
    pose = rng.normal(scale=0.5, size=(1, 15))
    R = axis_angle_to_matrix((pose + m.pose_mean).reshape(1, 5, 3))
    want = forward(zero_pd, pose, [0.5, -1, 0], [0.1, 0, 0]).vertices[:, ids]
    np.testing.assert_allclose(positions(kin, R, np.array([[0.1, 0, 0]])), want, atol=1e-14)


def test_chain_gives_forwards_joint_transforms_and_the_subtree_marks_descendants(rng):
    m = blended_model(rng)
    pose = rng.normal(scale=0.5, size=(3, 15))
    shape = rng.normal(size=(3, 3))  # per-frame rest joints (B, J, 3)
    out = forward(m, pose, shape)
    rest = np.einsum("jv,tvc->tjc", m.J_regressor, m.v_template + np.einsum("vcs,ts->tvc", m.shapedirs, shape))
    Rg, o = chain(m.parents, rest, axis_angle_to_matrix((pose + m.pose_mean).reshape(3, 5, 3)))
    np.testing.assert_allclose(Rg, out.transforms[:, :, :3, :3], atol=1e-14)
    np.testing.assert_allclose(o, out.transforms[:, :, :3, 3], atol=1e-14)
    D = subtree_matrix(m.parents)  # parents -1, 0, 1, 0, 3
    np.testing.assert_array_equal(D[0], 1.0)
    np.testing.assert_array_equal(D[1], [0, 1, 1, 0, 0])
    np.testing.assert_array_equal(D[3], [0, 0, 0, 1, 1])
