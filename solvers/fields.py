"""ARCTIC's interaction fields: distance from each vertex to the NEAREST VERTEX of the other mesh, clamped.

As ARCTIC's interfield.py: vertex-to-vertex (not point-to-surface, not signed), clamped to [0, clamp_m]
(0.10 m), and the index of the nearest vertex kept. The indices are the true nearest vertex even where
the distance is clamped (ARCTIC's knn gives the nearest for every vertex, then clamps the distance);
ties between equidistant vertices may pick a different one of them. Object vertices are the parts'
vertices concatenated, base first. Rigid parts are searched in their canonical frame (one cKDTree per
part, built once per call; hand vertices moved by R^T (x - t)); the hand side builds one small tree per
frame. NaN fields and index -1 on frames where the hand or the object (any part) is invalid.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

SIDE_CODE = {"left": "l", "right": "r"}


def interaction_fields(hands: dict, parts: dict, clamp_m: float = 0.10) -> dict[str, np.ndarray]:
    """hands {"left"|"right": HandTrack}, parts {"base"|"moving": PartTrack} (articap.solvers.contact).

    -> field_r2o, field_l2o (T, V_hand) float32; field_o2r, field_o2l (T, V_object) float32; index_* int32
    beside each (nearest vertex: object vertex index for *2o, hand vertex index for o2*). Keys only for
    the hands given."""
    names = [p for p in ("base", "moving") if parts.get(p) is not None]
    hands = {k: v for k, v in hands.items() if v is not None}
    T = len(next(iter(hands.values())).valid) if hands else 0
    obj_valid = np.ones(T, dtype=bool) if names else np.zeros(T, dtype=bool)
    canon, offsets = [], []
    off = 0
    for p in names:
        v = np.asarray(parts[p].mesh.vertices, dtype=np.float64)
        canon.append(v)
        offsets.append(off)
        off += len(v)
        obj_valid &= np.asarray(parts[p].valid, dtype=bool)
    trees = [cKDTree(v) for v in canon]
    out = {}
    for side, tr in hands.items():
        c = SIDE_CODE[side]
        hv = np.asarray(tr.vertices, dtype=np.float64)
        V = hv.shape[1]
        f_h2o = np.full((T, V), np.nan, dtype=np.float32)
        i_h2o = np.full((T, V), -1, dtype=np.int32)
        f_o2h = np.full((T, off), np.nan, dtype=np.float32)
        i_o2h = np.full((T, off), -1, dtype=np.int32)
        fr = np.nonzero(np.asarray(tr.valid, dtype=bool) & obj_valid)[0]
        if len(fr):
            x = hv[fr]
            best = np.full((len(fr), V), np.inf)
            arg = np.zeros((len(fr), V), dtype=np.int64)
            world = []
            for p, tree, o, v in zip(names, trees, offsets, canon):
                R = np.asarray(parts[p].R, dtype=np.float64)[fr]
                t = np.asarray(parts[p].t, dtype=np.float64)[fr]
                q = np.einsum("fvi,fij->fvj", x - t[:, None], R)  # R^T (x - t)
                d, i = tree.query(q.reshape(-1, 3), k=1, workers=-1)
                d, i = d.reshape(len(fr), V), i.reshape(len(fr), V)
                take = d < best
                best = np.where(take, d, best)
                arg = np.where(take, i + o, arg)
                world.append(v @ R.transpose(0, 2, 1) + t[:, None])
            f_h2o[fr] = np.minimum(best, clamp_m)
            i_h2o[fr] = arg
            ov = np.concatenate(world, axis=1)  # (n, V_obj, 3)
            for k, f in enumerate(fr):
                d, i = cKDTree(x[k]).query(ov[k], k=1, workers=-1)
                f_o2h[f] = np.minimum(d, clamp_m)
                i_o2h[f] = i
        out[f"field_{c}2o"], out[f"index_{c}2o"] = f_h2o, i_h2o
        out[f"field_o2{c}"], out[f"index_o2{c}"] = f_o2h, i_o2h
    return out
