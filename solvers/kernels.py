"""The compiled kernels (numba, cache=True) made ready at once: `warm_kernels()`.

The kernels of articap.geometry.surfaces, articap.solvers.contact, articap.solvers.fields,
articap.solvers.rig_kernels (the body fit's solver), articap.solvers.banded (the sequence estimates) and
articap.solvers.label_kernels compile on
first use (about a minute on one core) and are then kept in numba's cache (beside the modules, in
__pycache__, or under $NUMBA_CACHE_DIR), keyed by each module file's time stamp and the argument types.
Whoever calls one first pays the compilation: a test, or every worker of a batch at the same time.
`warm_kernels()` calls each public entry point once on a tiny scene (a cube against an octahedron, two
frames), with the argument types the library's own calls give them, so that the machine code is compiled
and written to the cache once (or only loaded from it: a fraction of a second). The test session runs it
first (tests/conftest.py); `articap batch` runs it before it starts worker processes, which then load
the cache instead of each compiling."""
from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

_CUBE_V = np.array([[x, y, z] for x in (-0.01, 0.01) for y in (-0.01, 0.01) for z in (-0.01, 0.01)])
_CUBE_F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                    [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int64)
_OCTA_V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]) * 0.008
_OCTA_F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]],
                   dtype=np.int64)


def warm_kernels(labelling: bool = True) -> float:
    """Compile (or load from numba's cache) every kernel of surfaces, contact, fields and rig_kernels, and of
    label_kernels unless `labelling` is False (a batch of labelled captures: about 30 s less on a cold cache).
    -> seconds taken."""
    from articap.solvers.banded import solve_banded_spd, zero_blocks
    from articap.solvers.contact import HandTrack, PartTrack, contact_sequence
    from articap.solvers.fields import interaction_fields
    from articap.solvers.kinematics import subtree_matrix
    from articap.solvers.rig_kernels import (
        apply_step_rigid,
        chain_rigid,
        damped_solve,
        data_normal,
        log_so3_rigid,
        prior_normal,
        right_jacobian_inv_rigid,
        skin_rigid,
        sparsity,
    )

    start = time.perf_counter()
    blocks = zero_blocks(3, 2)
    blocks[0][:] = np.eye(2)
    solve_banded_spd(blocks, np.ones((3, 2)))
    sp = sparsity(np.array([[1.0, 0.0], [0.5, 0.5]]), subtree_matrix(np.array([-1, 0])))   # two joints, two points
    Rg, o = np.tile(np.eye(3), (1, 2, 1, 1)), np.zeros((1, 2, 3))
    x, xk = skin_rigid(sp, Rg, o, np.array([[0.0, 0.1, 0.0], [0.0, 0.2, 0.0]]), np.array([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0]]))
    H, g = data_normal(sp, Rg, o, xk, np.ones((1, 2)), x)
    delta = damped_solve(H + np.eye(9), g, np.full(1, 1e-3))
    chain_rigid(np.array([-1, 0]), np.zeros((2, 3)), Rg, np.zeros((1, 3)))
    phi = log_so3_rigid(Rg[:, 1:])
    prior_normal(H, g, right_jacobian_inv_rigid(phi), np.eye(3)[None], phi, 1e-6)
    apply_step_rigid(Rg, np.zeros((1, 3)), delta)
    if labelling:
        _warm_label_kernels()
    T = 2
    hand = HandTrack(vertices=np.stack([_OCTA_V + [0.012, 0.0, 0.0]] * T), faces=_OCTA_F, valid=np.ones(T, bool))
    R, t = np.broadcast_to(np.eye(3), (T, 3, 3)).copy(), np.zeros((T, 3))

    def part(shift):
        mesh = SimpleNamespace(vertices=_CUBE_V + shift, faces=_CUBE_F)
        return PartTrack(mesh=mesh, R=R, t=t, valid=np.ones(T, bool))

    parts = {"base": part(0.0), "moving": part([0.0, 0.0, 0.02])}
    contact_sequence({"right": hand}, parts, threads=1)
    interaction_fields({"right": hand}, parts, threads=1)                    # an articulated object: two parts
    interaction_fields({"right": hand}, {"base": parts["base"]}, threads=1)  # a rigid one: one part
    return time.perf_counter() - start


def _warm_label_kernels() -> None:
    from articap.solvers.label_kernels import (
        accept_codes,
        clear_nearest,
        fit_dropping,
        gated_cost,
        hand_predict,
        kabsch,
        nearest2,
        pairwise,
        runner_up,
        spread,
    )

    pts = _CUBE_V[:4].copy()
    kabsch(pts, pts + 0.01)
    spread(pts)
    pairwise(pts, _OCTA_V)
    hand_predict(np.stack([_CUBE_V] * 3), 2, np.arange(8), np.full(8, 1), np.ones((8, 8)), 0.008, 0.015, 4)
    rows, cols, cost = gated_cost(pts, np.full(4, 0.02), _CUBE_V, np.arange(8), np.full(4, -1), 0.001, 1e6)
    runner_up(cost, np.arange(2), np.arange(2))
    nearest2(pts, _CUBE_V, np.arange(8))
    for others in (True, False):
        accept_codes(_CUBE_V, np.arange(2), np.arange(2), np.full(2, 0.001), np.ones(2), np.ones(2), 0.0015, pts, others,
                     2, 3)
    clear_nearest(pts, _CUBE_V, np.arange(8), np.arange(4), _CUBE_V, 0.003, 0.012, 0.0015, np.arange(4, dtype=np.int8))
    fit_dropping(_CUBE_V, _CUBE_V + 0.01, np.arange(8), np.arange(8), 0.003, 1e-3)
