"""ARCTIC's interaction fields: distance from each vertex to the NEAREST VERTEX of the other mesh, clamped.

As ARCTIC's interfield.py: vertex-to-vertex (not point-to-surface, not signed), clamped to [0, clamp_m]
(0.10 m), and the index of the nearest vertex kept. The indices are the true nearest vertex even where
the distance is clamped (ARCTIC's knn gives the nearest for every vertex, then clamps the distance);
ties between equidistant vertices may pick a different one of them. Object vertices are the parts'
vertices concatenated, base first. NaN fields and index -1 on frames where the hand or the object (any
part) is invalid.

How it is computed (exact: scipy's cKDTree, float64, no eps, no distance bound):
- hand -> object: rigid parts are searched in their canonical frame (one cKDTree per part, built once per
  call; hand vertices moved by R^T (x - t)), one query per part per chunk of frames.
- object -> hand (the cost: V_object ~ 10x V_hand queries per frame): one small cKDTree over the hand's
  vertices per frame, queried by the posed object vertices in a spatially coherent order (each part's
  canonical kd-tree leaf order, fixed for the call) -- neighbouring queries walk the same tree nodes, which
  measured ~15-25% faster than mesh order.
- frames are processed in chunks on a thread pool (cKDTree releases the GIL), which bounds the working
  memory to a chunk for long captures and uses every core.
Measured and left out: stacking all frames into one 4-D cKDTree (frame index x 10 m as a 4th coordinate,
one query with workers=-1) was 2-4x SLOWER per query than the per-frame 3-D trees; distance_upper_bound
at the clamp would halve the object -> hand cost but loses the true nearest index beyond the clamp (about
2/3 of object vertices in the bench), which ARCTIC keeps; no cheaper exact certificate for those far
vertices was found (bounding-ball pruning between vertex clusters leaves ~170 candidate hand vertices per
far object vertex, i.e. slower than the tree).
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.spatial import cKDTree

from articap.geometry.kabsch import to_canonical

SIDE_CODE = {"left": "l", "right": "r"}
# cKDTree build options: 32-point leaves, sliding-midpoint splits, uncompacted nodes measured ~15% (hand
# trees) and ~45% (part trees) less CPU per query than scipy's defaults on the bench scene; exact either way.
TREE = {"leafsize": 32, "balanced_tree": False, "compact_nodes": False}
CHUNK_MAX = 256  # frames per task: bounds the per-task working memory (~ CHUNK_MAX x V_hand x 3 x 8 bytes)


def _workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def interaction_fields(hands: dict, parts: dict, clamp_m: float = 0.10) -> dict[str, np.ndarray]:
    """hands {"left"|"right": HandTrack}, parts {"base"|"moving": PartTrack} (articap.solvers.contact).

    -> field_r2o, field_l2o (T, V_hand) float32; field_o2r, field_o2l (T, V_object) float32; index_* int32
    beside each (nearest vertex: object vertex index for *2o, hand vertex index for o2*). Keys only for
    the hands given."""
    names = [p for p in ("base", "moving") if parts.get(p) is not None]
    hands = {k: v for k, v in hands.items() if v is not None}
    T = len(next(iter(hands.values())).valid) if hands else 0
    obj_valid = np.ones(T, dtype=bool) if names else np.zeros(T, dtype=bool)
    canon, offsets, trees, orders, Rs, ts = [], [], [], [], [], []
    off = 0
    for p in names:
        v = np.asarray(parts[p].mesh.vertices, dtype=np.float64)
        tree = cKDTree(v, **TREE)
        canon.append(v)
        trees.append(tree)
        orders.append(tree.indices)  # the part's vertices in kd-tree leaf order: spatially coherent queries
        offsets.append(off)
        off += len(v)
        obj_valid &= np.asarray(parts[p].valid, dtype=bool)
        Rs.append(np.asarray(parts[p].R, dtype=np.float64))
        ts.append(np.asarray(parts[p].t, dtype=np.float64))
    order = np.concatenate([o + a for o, a in zip(orders, offsets)]) if names else np.zeros(0, np.intp)
    inverse = np.argsort(order)  # results come back in `order`; gather them to vertex order
    sorted_canon = [v[o] for v, o in zip(canon, orders)]

    out, jobs = {}, []
    for side, tr in hands.items():
        c = SIDE_CODE[side]
        hv = np.asarray(tr.vertices, dtype=np.float64)
        V = hv.shape[1]
        f_h2o = np.full((T, V), np.nan, dtype=np.float32)
        i_h2o = np.full((T, V), -1, dtype=np.int32)
        f_o2h = np.full((T, off), np.nan, dtype=np.float32)
        i_o2h = np.full((T, off), -1, dtype=np.int32)
        out[f"field_{c}2o"], out[f"index_{c}2o"] = f_h2o, i_h2o
        out[f"field_o2{c}"], out[f"index_o2{c}"] = f_o2h, i_o2h
        fr = np.nonzero(np.asarray(tr.valid, dtype=bool) & obj_valid)[0]
        jobs.append((hv, fr, f_h2o, i_h2o, f_o2h, i_o2h))
    if not jobs or off == 0:
        return out

    def hand_to_object(hv, fr, f_h2o, i_h2o):
        x = hv[fr]
        best = np.full(x.shape[:2], np.inf)
        arg = np.zeros(x.shape[:2], dtype=np.int64)
        for tree, o, R, t in zip(trees, offsets, Rs, ts):
            q = to_canonical(R[fr], t[fr], x)
            d, i = tree.query(q.reshape(-1, 3), k=1)
            d, i = d.reshape(x.shape[:2]), i.reshape(x.shape[:2])
            take = d < best
            best = np.where(take, d, best)
            arg = np.where(take, i + o, arg)
        f_h2o[fr] = np.minimum(best, clamp_m)
        i_h2o[fr] = arg

    def object_to_hand(hv, fr, f_o2h, i_o2h):
        for f in fr:
            ov = np.concatenate([v @ R[f].T + t[f] for v, R, t in zip(sorted_canon, Rs, ts)])
            d, i = cKDTree(hv[f], **TREE).query(ov, k=1)
            f_o2h[f] = np.minimum(d[inverse], clamp_m)
            i_o2h[f] = i[inverse]

    def task(job, fr):
        hv, _, f_h2o, i_h2o, f_o2h, i_o2h = job
        hand_to_object(hv, fr, f_h2o, i_h2o)
        object_to_hand(hv, fr, f_o2h, i_o2h)

    n_workers = _workers()
    total = sum(len(j[1]) for j in jobs)
    chunk = int(np.clip(-(-total // (4 * n_workers)), 1, CHUNK_MAX))
    tasks = [(job, job[1][s:s + chunk]) for job in jobs for s in range(0, len(job[1]), chunk)]
    if n_workers == 1 or len(tasks) <= 1:
        for job, fr in tasks:
            task(job, fr)
    else:
        with ThreadPoolExecutor(min(n_workers, len(tasks))) as pool:
            for r in [pool.submit(task, job, fr) for job, fr in tasks]:
                r.result()
    return out
