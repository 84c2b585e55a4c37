"""The compiled LM iteration of a rig without pose correctives (articap.solvers.rig_kernels) against the numpy
formulas it replaces: the chain, the SO(3) logarithm and inverse right Jacobian, the step, the normal equations."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from articap.geometry.rotations import axis_angle_to_matrix, log_so3, so3_right_jacobian_inv
from articap.solvers import marker_solve, rig_kernels
from articap.solvers.kinematics import chain


def _rotations(rng, shape, scale=1.0):
    return axis_angle_to_matrix(rng.normal(scale=scale, size=shape + (3,)))


def test_chain_log_jacobian_and_step_match_the_numpy_formulas(rng):
    B, J = 4, 16
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, J)])
    R, t, J_rest = _rotations(rng, (B, J)), rng.normal(size=(B, 3)), rng.normal(scale=0.05, size=(J, 3))
    for a, b in zip(chain(parents, J_rest, R, t), rig_kernels.chain_rigid(parents, J_rest, R, t)):
        np.testing.assert_allclose(b, a, atol=1e-14)   # metres and rotation entries
    near_pi = axis_angle_to_matrix(np.array([[3.1, 0.0, 0.0]]))   # the numpy path's scipy case, handed back to it
    for Rs in (R, near_pi):
        np.testing.assert_allclose(rig_kernels.log_so3_rigid(Rs), log_so3(Rs), atol=1e-12)   # radians
    phi = rng.normal(size=(B, J, 3))
    phi[0, 0] = 1e-6                                                       # the series branch
    np.testing.assert_allclose(rig_kernels.right_jacobian_inv_rigid(phi), so3_right_jacobian_inv(phi), atol=1e-12)
    delta = rng.normal(scale=0.1, size=(B, 3 * J + 3))
    delta[0, :3] = 0.0
    for a, b in zip(marker_solve.apply_step(R, t, delta), rig_kernels.apply_step_rigid(R, t, delta)):
        np.testing.assert_allclose(b, a, atol=1e-14)


def test_compiled_normal_equations_match_the_dense_path(rng, monkeypatch):
    from articap.sim.interaction import hand_models, simulate_interaction
    from articap.sim.objects import procedural_objects
    from articap.solvers.hand_fit import hand_rig

    _, tr = simulate_interaction(procedural_objects()["box"], 12, 120.0, rng, name="t")
    kin = replace(hand_rig(hand_models()["left"], tr["layout"], "left"), compiled=True).kinematics()
    B = 3
    R, t = _rotations(rng, (B, kin.n_joints), 0.3), rng.normal(scale=0.01, size=(B, 3))
    obs = rng.normal(scale=0.05, size=(B, kin.n_points, 3))
    obs[0, 2] = np.nan
    cfg = marker_solve.FitConfig()
    fast = marker_solve.FrameProblem(kin, obs, cfg)
    c1, cache = fast.cost(R, t)
    H1, g1 = fast.normal(R, t, cache)
    monkeypatch.setattr(marker_solve, "SPARSE_NORMAL", False)
    dense = marker_solve.FrameProblem(kin, obs, cfg)
    assert fast.compiled and not dense.compiled
    c2, cache = dense.cost(R, t)
    H2, g2 = dense.normal(R, t, cache)
    np.testing.assert_allclose(c1, c2, rtol=1e-12)
    np.testing.assert_allclose(H1, H2, rtol=1e-10, atol=1e-12 * np.abs(H2).max())
    np.testing.assert_allclose(g1, g2, rtol=1e-10, atol=1e-12 * np.abs(g2).max())
