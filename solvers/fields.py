"""ARCTIC's interaction fields: distance from each vertex to the NEAREST VERTEX of the other mesh, clamped.

As ARCTIC's interfield.py: vertex-to-vertex (not point-to-surface, not signed), clamped to [0, clamp_m]
(0.10 m), and the index of the nearest vertex kept. The indices are the true nearest vertex even where
the distance is clamped (ARCTIC's knn gives the nearest for every vertex, then clamps the distance);
ties between equidistant vertices may pick a different one of them. Object vertices are the parts'
vertices concatenated, base first. NaN fields and index -1 on frames where the hand or the object (any
part) is invalid.

How it is computed (exact, float64, no distance bound; one compiled kernel, numba):
- both meshes' vertices are split once into spatially compact groups of <= 16 (median splits:
  articap.geometry.surfaces.point_groups; a part's in its canonical frame, a hand's in its first valid
  pose -- skinning keeps a group compact). Per frame each group gets a bounding sphere.
- a query group (centre g, radius rho) against the other mesh's groups (centre c_k, radius r_k): the
  group's nearest distances are at most U = min_k (|g - c_k| + r_k) + rho, so only groups with
  |g - c_k| - r_k - rho <= U can hold a nearest vertex; each query vertex then visits those nearest-first
  and skips one whose sphere is farther than its best so far.
- hand -> object: the hand's vertices moved into each part's canonical frame (R^T (x - t)), where the
  part's groups are fixed; object -> hand: the parts' vertices posed in world against the posed hand.
Measured and left out: per-frame cKDTrees (what this replaced; ~0.45 us a query from Python, 77-140
frames/s on the bench) and threads (no gain on the 2 shared cores; one core is the pipeline's budget);
distance_upper_bound at the clamp loses the true nearest index beyond it, which ARCTIC keeps.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from articap.geometry.kabsch import apply_rigid, to_canonical
from articap.geometry.surfaces import bounding_sphere, point_groups

SIDE_CODE = {"left": "l", "right": "r"}
CHUNK_MAX = 256  # frames per kernel call: bounds the working memory (~ CHUNK_MAX x V_object x 3 x 8 bytes)


def interaction_fields(hands: dict, parts: dict, clamp_m: float = 0.10) -> dict[str, np.ndarray]:
    """hands {"left"|"right": HandTrack}, parts {"base"|"moving": PartTrack} (articap.solvers.contact).

    -> field_r2o, field_l2o (T, V_hand) float32; field_o2r, field_o2l (T, V_object) float32; index_* int32
    beside each (nearest vertex: object vertex index for *2o, hand vertex index for o2*). Keys only for
    the hands given."""
    names = [p for p in ("base", "moving") if parts.get(p) is not None]
    hands = {k: v for k, v in hands.items() if v is not None}
    T = len(next(iter(hands.values())).valid) if hands else 0
    obj_valid = np.ones(T, dtype=bool) if names else np.zeros(T, dtype=bool)
    canon, groups, offsets, Rs, ts = [], [], [], [], []
    off = 0
    for p in names:
        v = np.ascontiguousarray(np.asarray(parts[p].mesh.vertices, dtype=np.float64))
        canon.append(v)
        groups.append(point_groups(v))
        offsets.append(off)
        off += len(v)
        obj_valid &= np.asarray(parts[p].valid, dtype=bool)
        Rs.append(np.asarray(parts[p].R, dtype=np.float64))
        ts.append(np.asarray(parts[p].t, dtype=np.float64))
    obj_groups = (np.concatenate([g[0] + o for g, o in zip(groups, offsets)]) if names else np.zeros(0, np.int64),
                  np.concatenate([g[1][:-1] + o for g, o in zip(groups, offsets)] + [np.array([off])]))

    out = {}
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
        valid = np.nonzero(np.asarray(tr.valid, dtype=bool) & obj_valid)[0]
        if not len(valid) or off == 0:
            continue
        hgroups = point_groups(hv[valid[0]])
        for s in range(0, len(valid), CHUNK_MAX):
            fr = valid[s:s + CHUNK_MAX]
            x = hv[fr]
            best = np.full(x.shape[:2], np.inf)
            arg = np.zeros(x.shape[:2], dtype=np.int64)
            for v, g, o, R, t in zip(canon, groups, offsets, Rs, ts):
                d, i = nearest_vertices(to_canonical(R[fr], t[fr], x), hgroups, v[None], g)
                take = d < best
                best = np.where(take, d, best)
                arg = np.where(take, i + o, arg)
            f_h2o[fr] = np.minimum(best, clamp_m)
            i_h2o[fr] = arg
            ov = np.concatenate([apply_rigid(R[fr], t[fr], v) for v, R, t in zip(canon, Rs, ts)], axis=1)
            d, i = nearest_vertices(ov, obj_groups, x, hgroups)
            f_o2h[fr] = np.minimum(d, clamp_m)
            i_o2h[fr] = i
    return out


def nearest_vertices(queries, query_groups, points, point_groups_):
    """queries (n, M, 3), points (n or 1, L, 3) (one set for every block, or one per block), each with its
    groups (perm, starts) -> (distance (n, M) float64, index (n, M) int64) of the nearest point, exact."""
    q = np.ascontiguousarray(queries, dtype=np.float64)
    p = np.ascontiguousarray(points, dtype=np.float64)
    return _nearest_kernel(q, query_groups[0], query_groups[1], p, point_groups_[0], point_groups_[1])


@njit(cache=True)
def _spheres(X, perm, starts, cen, rad, pad):
    for g in range(len(starts) - 1):
        cen[g, 0], cen[g, 1], cen[g, 2], r = bounding_sphere(X, perm, starts[g], starts[g + 1], pad)
        rad[g] = r * (1 + 1e-12) + 1e-15


@njit(cache=True)
def _nearest_kernel(Q, qperm, qstarts, P, pperm, pstarts):
    n, M = Q.shape[0], Q.shape[1]
    Gq, Gp = len(qstarts) - 1, len(pstarts) - 1
    dist = np.empty((n, M))
    idx = np.empty((n, M), dtype=np.int64)
    qc = np.empty((Gq, 3))
    qr = np.empty(Gq)
    pc = np.empty((Gp, 3))
    pr = np.empty(Gp)
    dgk = np.empty(Gp)
    cand = np.empty(Gp, dtype=np.int64)
    order = np.empty(Gp, dtype=np.int64)
    lbs = np.empty(Gp)
    slb = np.empty(Gp)
    # the points' coordinates in group order (contiguous scans)
    L = P.shape[1]
    Ps = np.empty((P.shape[0], L, 3))
    ppad, qpad = np.zeros(L), np.zeros(M)   # points, not balls
    for b in range(P.shape[0]):
        for u in range(L):
            Ps[b, u] = P[b, pperm[u]]
    for i in range(n):
        b = i if P.shape[0] > 1 else 0
        if i == 0 or P.shape[0] > 1:
            _spheres(P[b], pperm, pstarts, pc, pr, ppad)
        X = Ps[b]
        _spheres(Q[i], qperm, qstarts, qc, qr, qpad)
        for g in range(Gq):
            gx, gy, gz, rho = qc[g, 0], qc[g, 1], qc[g, 2], qr[g]
            U = np.inf
            for k in range(Gp):
                d = np.sqrt((gx - pc[k, 0]) ** 2 + (gy - pc[k, 1]) ** 2 + (gz - pc[k, 2]) ** 2)
                dgk[k] = d
                U = min(U, d + pr[k])
            U += rho
            nc = 0
            for k in range(Gp):
                if dgk[k] - pr[k] - rho <= U:
                    cand[nc] = k
                    lbs[nc] = dgk[k] - pr[k]
                    nc += 1
            srt = np.argsort(lbs[:nc])   # the group's candidates nearest-first, once for all its vertices
            for w in range(nc):
                order[w] = cand[srt[w]]
                slb[w] = lbs[srt[w]]
            for u in range(qstarts[g], qstarts[g + 1]):
                m = qperm[u]
                x, y, z = Q[i, m, 0], Q[i, m, 1], Q[i, m, 2]
                delta = np.sqrt((x - gx) ** 2 + (y - gy) ** 2 + (z - gz) ** 2)
                best = np.inf
                bd = np.inf
                bi = -1
                for w in range(nc):
                    # |x - c_k| - r_k >= |g - c_k| - r_k - |x - g|: sorted, so nothing after can beat bd
                    if slb[w] - delta > bd:
                        break
                    k = order[w]
                    lim = bd + pr[k]
                    if (x - pc[k, 0]) ** 2 + (y - pc[k, 1]) ** 2 + (z - pc[k, 2]) ** 2 > lim * lim:
                        continue
                    improved = False
                    for v in range(pstarts[k], pstarts[k + 1]):
                        d2 = (x - X[v, 0]) ** 2 + (y - X[v, 1]) ** 2 + (z - X[v, 2]) ** 2
                        if d2 < best or (d2 == best and pperm[v] < bi):
                            best = d2
                            bi = pperm[v]
                            improved = True
                    if improved:
                        bd = np.sqrt(best) * (1 + 1e-12)
                dist[i, m] = np.sqrt(best)
                idx[i, m] = bi
    return dist, idx
