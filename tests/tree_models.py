"""Small synthetic kinematic-tree LBS models for the fitter's tests (no mesh files needed)."""
import numpy as np

from articap.solvers.lbs import LBSModel

HAND_PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])


def tree_model(parents, joints, rng, *, n_shape=10, radius=0.008, posedirs=1e-3, leaf_length=0.02,
               name="tree", side=None):
    """Vertices in rings around every bone (rigid mid-bone, blended near the joint), two vertices per
    joint that the regressor averages, linear-field shape directions and small random correctives.

    parents : (J,) int; joints : (J, 3) metres rest joint positions
    """
    parents = np.asarray(parents)
    joints = np.asarray(joints, float)
    J = len(parents)
    verts, W, tips = [], [], []
    Jreg_rows = []
    for j in range(J):  # two regressor vertices per joint
        e = np.array([0.0, 0.0, 0.003])
        verts += [joints[j] + e, joints[j] - e]
        W += [np.eye(J)[j]] * 2
        Jreg_rows.append(len(verts) - 2)
    children = {j: [c for c in range(J) if parents[c] == j] for j in range(J)}
    for j in range(J):
        ends = [joints[c] for c in children[j]]
        if not ends:  # leaf: extend the parent bone
            d = joints[j] - joints[parents[j]]
            ends = [joints[j] + leaf_length * d / np.linalg.norm(d)]
        for end in ends:
            b = end - joints[j]
            u = np.cross(b, [0, 0, 1.0])
            if np.linalg.norm(u) < 1e-9:
                u = np.cross(b, [0, 1.0, 0])
            u /= np.linalg.norm(u)
            v = np.cross(b / np.linalg.norm(b), u)
            for f in (0.15, 0.5, 0.85):
                for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
                    verts.append(joints[j] + f * b + radius * (np.cos(a) * u + np.sin(a) * v))
                    w = np.eye(J)[j].copy()
                    if f < 0.3 and parents[j] >= 0:
                        w = 0.7 * w + 0.3 * np.eye(J)[parents[j]]
                    W.append(w)
            if not children[j]:
                verts.append(end)
                W.append(np.eye(J)[j])
                tips.append(len(verts) - 1)
    V = np.array(verts)
    Wt = np.array(W)
    Jreg = np.zeros((J, len(V)))
    for j, r in enumerate(Jreg_rows):
        Jreg[j, r:r + 2] = 0.5
    root = joints[0]
    sd = np.zeros((len(V), 3, n_shape))
    sd[:, :, 0] = (V - root) * 0.05            # overall size
    if n_shape > 1:
        sd[:, 0, 1] = (V[:, 0] - root[0]) * 0.04  # length along x
    for s in range(2, n_shape):
        sd[:, :, s] = (V - root) @ rng.normal(scale=0.02, size=(3, 3)).T
    pd = rng.normal(scale=posedirs, size=(len(V), 3, 9 * (J - 1))) if posedirs else np.zeros((len(V), 3, 9 * (J - 1)))
    return LBSModel(V, sd, pd, Jreg, Wt, parents, np.zeros((0, 3), int), np.array(tips), np.zeros(3 * J), name, side)


def tree_hand(rng, **kw):
    """A 16-joint hand in MANO joint order, fingers along +x, palm facing -y."""
    J = np.zeros((16, 3))
    for base, y, lengths in ((1, 0.025, (0.04, 0.025, 0.02)), (4, 0.0, (0.045, 0.028, 0.022)),
                             (7, -0.038, (0.032, 0.02, 0.017)), (10, -0.02, (0.042, 0.026, 0.02))):
        x = 0.09 - (0.01 if base == 7 else 0.0)
        for k in range(3):
            J[base + k] = [x, y, 0.0]
            x += lengths[k]
    d = np.array([0.6, 0.7, -0.3]) / np.linalg.norm([0.6, 0.7, -0.3])
    for k, s in enumerate((0.025, 0.06, 0.09)):
        J[13 + k] = np.array([0.02, 0.02, -0.01]) + s * d
    return tree_model(HAND_PARENTS, J, rng, name="treehand", **kw)


def tree_layout(model, side="right", *, per_bone=1, offset=0.006, prefix=None):
    """Markers on the ring vertices facing +z (the dorsum side): per_bone per bone plus palm markers.
    returns {label: {"side", "vertex", "offset"}}"""
    prefix = prefix or side[0].upper()
    V = model.v_template
    owner = model.weights.argmax(1)
    rigid = model.weights.max(1) > 0.99
    out = {}
    J = model.n_joints
    for j in range(J):
        cand = np.flatnonzero((owner == j) & rigid)
        cand = cand[np.argsort(-V[cand, 2])]  # the most dorsal first
        take = cand[:per_bone] if j else cand[:4:1]
        if j == 0:  # spread the palm markers: dorsal vertices far apart
            pal = np.flatnonzero((owner == 0) & rigid & (V[:, 2] > 0.004))
            if len(pal) >= 4:
                order = np.argsort(V[pal, 0] + 3 * V[pal, 1])
                take = pal[order[np.linspace(0, len(pal) - 1, 4).astype(int)]]
        for i, v in enumerate(take):
            out[f"{prefix}{j:02d}_{i}"] = {"side": side, "vertex": int(v), "offset": offset}
    return out


def tree_with_correctives(rng):
    """The tree hand with denser blended weights, pose correctives and a non-zero pose mean."""
    m = tree_hand(rng, posedirs=2e-3)
    W = m.weights + 0.05 * rng.random(m.weights.shape) * (m.weights > 0)  # denser blends
    W /= W.sum(1, keepdims=True)
    return LBSModel(m.v_template, m.shapedirs, m.posedirs, m.J_regressor, W, m.parents, m.faces,
                    m.tip_vertices, rng.normal(scale=0.2, size=48), "tree")
