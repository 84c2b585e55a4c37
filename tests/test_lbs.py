import numpy as np
import pytest

from articap.errors import ModelError
from articap.geometry.rotations import axis_angle_to_matrix
from articap.solvers.lbs import LBSModel, forward, forward_points, forward_with_jacobian, vertex_normals


def chain_model(rng, V=30, J=3, S=2):
    """A tiny 3-bone chain along x with vertices rigidly bound to one joint each."""
    joints = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])[:J]
    owner = rng.integers(0, J, V)
    v = joints[owner] + rng.normal(scale=0.01, size=(V, 3)) + [0.05, 0, 0]
    Jreg = np.zeros((J, V))
    for j in range(J):  # each joint is the mean of 3 marked vertices placed around it
        v[j * 3:(j + 1) * 3] = joints[j] + np.array([[0.01, 0, 0], [-0.005, 0.0087, 0], [-0.005, -0.0087, 0]])
        owner[j * 3:(j + 1) * 3] = j
        Jreg[j, j * 3:(j + 1) * 3] = 1 / 3
    W = np.eye(J)[owner]
    return LBSModel(v, rng.normal(scale=0.001, size=(V, 3, S)), np.zeros((V, 3, 9 * (J - 1))), Jreg, W,
                    np.array([-1, 0, 1][:J]), np.zeros((0, 3), int), np.array([V - 1]), np.zeros(3 * J), "chain")


def test_zero_pose_gives_rest_and_translation(rng):
    m = chain_model(rng)
    out = forward(m, np.zeros((2, 9)), trans=[[0, 0, 0], [1, 2, 3]])
    np.testing.assert_allclose(out.vertices[0], m.v_template, atol=1e-12)
    np.testing.assert_allclose(out.vertices[1] - out.vertices[0], np.broadcast_to([1, 2, 3], (30, 3)), atol=1e-12)
    assert out.joints.shape == (2, 4, 3)


def test_rigidly_bound_vertices_follow_their_bone(rng):
    m = chain_model(rng)
    pose = np.zeros(9)
    pose[3:6] = [0, 0, np.pi / 2]  # bend joint 1 by 90 deg about z
    out = forward(m, pose)
    owner = m.weights.argmax(1)
    j1 = m.J_regressor[1] @ m.v_template
    R = axis_angle_to_matrix(np.array([0, 0, np.pi / 2]))
    want = (m.v_template - j1) @ R.T + j1
    np.testing.assert_allclose(out.vertices[owner >= 1], want[owner >= 1], atol=1e-12)
    np.testing.assert_allclose(out.vertices[owner == 0], m.v_template[owner == 0], atol=1e-12)
    np.testing.assert_allclose(out.joints[2], [0.1, 0.1, 0.0], atol=1e-12)


def test_shape_and_pose_errors_name_the_model(rng):
    m = chain_model(rng)
    with pytest.raises(ModelError, match="chain: pose has 6 numbers"):
        forward(m, np.zeros(6))
    with pytest.raises(ModelError, match="3 shape coefficients given"):
        forward(m, np.zeros(9), shape=np.zeros(3))


def blended_model(rng, V=40, S=3):
    """A branching 5-joint tree with smooth random weights, shape and pose correctives."""
    parents = np.array([-1, 0, 1, 0, 3])
    J = len(parents)
    v = rng.normal(scale=0.05, size=(V, 3))
    Jreg = rng.random((J, V))
    Jreg /= Jreg.sum(1, keepdims=True)
    W = rng.random((V, J)) ** 3
    W /= W.sum(1, keepdims=True)
    return LBSModel(v, rng.normal(scale=0.002, size=(V, 3, S)), rng.normal(scale=0.003, size=(V, 3, 9 * (J - 1))),
                    Jreg, W, parents, np.zeros((0, 3), int), np.array([0]), rng.normal(scale=0.2, size=3 * J), "tree")


def numeric_jacobian(f, x, h=1e-6):
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_vertex_jacobian_matches_finite_differences(rng):
    m = blended_model(rng)
    ids = np.array([0, 5, 17, 39])
    pose = rng.normal(scale=0.8, size=(2, 15))
    pose[1, 3:6] = 0.0  # a joint exactly at the identity (series branch of the left Jacobian)
    shape, trans = rng.normal(size=3), rng.normal(size=(2, 3))
    pts, jac, jac_s = forward_with_jacobian(m, pose, shape, trans, ids, shape_jacobian=True)
    np.testing.assert_allclose(pts, forward(m, pose, shape, trans).vertices[:, ids], atol=1e-14)
    for t in range(2):
        def f(x):
            return forward(m, x[:15], shape, x[15:]).vertices[ids]
        num = numeric_jacobian(f, np.concatenate([pose[t], trans[t]]))
        scale = np.abs(num).max()
        np.testing.assert_allclose(jac[t], num, atol=1e-5 * scale)  # relative 1e-5 of the largest entry
        num_s = numeric_jacobian(lambda b: forward(m, pose[t], b, trans[t]).vertices[ids], shape)
        np.testing.assert_allclose(jac_s[t], num_s, atol=1e-5 * np.abs(num_s).max())


def test_forward_points_skins_extra_points_like_vertices(rng):
    m = blended_model(rng)
    pose = rng.normal(scale=0.5, size=15)
    zero_pd = LBSModel(m.v_template, m.shapedirs, np.zeros_like(m.posedirs), m.J_regressor, m.weights,
                       m.parents, m.faces, m.tip_vertices, m.pose_mean, "tree0")
    ids = np.arange(10)
    got = forward_points(zero_pd, pose, [0.5, -1, 0], [0.1, 0, 0], m.v_template[ids], m.weights[ids],
                         point_shapedirs=m.shapedirs[ids])
    want = forward(zero_pd, pose, [0.5, -1, 0], [0.1, 0, 0]).vertices[ids]
    np.testing.assert_allclose(got, want, atol=1e-14)
    # an off-surface point, Jacobian against finite differences (pose and trans)
    p = m.v_template[:3] + 0.01
    pts, jac = forward_points(m, pose, None, None, p, m.weights[:3], jacobian=True)
    num = numeric_jacobian(lambda x: forward_points(m, x[:15], None, x[15:], p, m.weights[:3]),
                           np.concatenate([pose, np.zeros(3)]))
    np.testing.assert_allclose(jac, num, atol=1e-5 * np.abs(num).max())


def test_vertex_normals_of_a_sphere_are_radial_and_batched():
    import trimesh
    sphere = trimesh.creation.icosphere(subdivisions=2)
    n = vertex_normals(sphere.vertices, sphere.faces)
    radial = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    assert np.einsum("vc,vc->v", n, radial).min() > 0.999  # within 2.6 degrees of radial
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(vertex_normals(np.stack([sphere.vertices] * 2), sphere.faces)[1], n, atol=1e-15)


def test_one_frame_inputs_give_unbatched_outputs(rng):
    m = blended_model(rng)
    pose = rng.normal(scale=0.5, size=15)
    pts, jac, jac_s = forward_with_jacobian(m, pose, np.ones(3), [0.0, 0.1, 0.0], [1, 2], shape_jacobian=True)
    assert pts.shape == (2, 3) and jac.shape == (2, 3, 18) and jac_s.shape == (2, 3, 3)
    many, jac_many = forward_with_jacobian(m, pose[None].repeat(3, 0), np.ones(3), [0.0, 0.1, 0.0], [1, 2])
    np.testing.assert_allclose(many[2], pts, atol=1e-15)
    np.testing.assert_allclose(jac_many[1], jac, atol=1e-15)
    with pytest.raises(ModelError, match="vertex ids must lie in"):
        forward_with_jacobian(m, pose, None, None, [40])
    with pytest.raises(ModelError, match=r"point_weights has shape \(2, 3\), expected \(2, 5\)"):
        forward_points(m, pose, None, None, np.zeros((2, 3)), np.zeros((2, 3)))


def test_forward_of_some_vertices_gives_the_full_meshs_vertices_and_joints():
    from articap.solvers.hand_models import load_hand_model
    from articap.solvers.lbs import forward

    model = load_hand_model("open", "right", flat_hand_mean=False)
    rng = np.random.default_rng(3)
    pose, shape, trans = rng.normal(scale=0.3, size=(5, 48)), rng.normal(size=10), rng.normal(size=(5, 3))
    full = forward(model, pose, shape, trans)
    ids = np.array([7, 3, 700])
    part = forward(model, pose, shape, trans, vertex_ids=ids)
    np.testing.assert_allclose(part.vertices, full.vertices[:, ids], atol=1e-12)
    np.testing.assert_allclose(part.joints, full.joints, atol=1e-12)
    assert forward(model, pose, shape, trans, vertex_ids=[]).vertices.shape == (5, 0, 3)
