import numpy as np
import pytest

from capture.errors import ModelError
from solvers.lbs import LBSModel, forward
from solvers.rotations import axis_angle_to_matrix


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
