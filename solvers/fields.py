"""ARCTIC's interaction fields: distance from each vertex to the NEAREST VERTEX of the other mesh, clamped.

As ARCTIC's interfield.py: vertex-to-vertex (not point-to-surface, not signed), clamped to [0, clamp_m]
(0.10 m), and the index of the nearest vertex kept. The indices are the true nearest vertex even where
the distance is clamped (ARCTIC's knn gives the nearest for every vertex, then clamps the distance);
between equidistant vertices the lowest index is kept (ARCTIC's knn may pick another of them). Object
vertices are the parts' vertices concatenated, base first. NaN fields and index -1 on frames where the
hand or the object (any part) is invalid.

How it is computed (exact, float64 distances, no distance bound; compiled kernels, numba; pieces of frames
on threads, articap.solvers.frame_threads, with the same arrays for any number):
- each mesh's vertices are split once into spatially compact groups of 16 (median splits at multiples
  of 16; a part's in its canonical frame, a hand's in its first valid pose -- skinning keeps a group
  compact), each group as two halves of 8. Both directions run in each part's canonical frame: the
  part's groups and boxes are fixed there, the hand's vertices are moved in (R^T (x - t)) once per frame.
- queries go 16 at a time (a group, one SIMD lane each) against the other mesh's halves: a block is the
  16 x 8 squared distances (x-X)**2+(y-Y)**2+(z-Z)**2, each lane keeping its best and that point's index
  (the lower index on a tie). Bounds are axis-aligned boxes: group box to group box bounds every pair
  (float64; rounding is monotone, so never above a computed distance); query to box bounds one query.
- a query group starts from the nearer half of the group whose box is nearest to its own, and the half
  that held the previous group's first nearest (groups follow the split order: neighbours); U = the
  largest best. It then visits the groups whose box is within U of its box, and computes a half's block
  only if its box is within some query's best -- a test in float32 (16 lanes in two vectors), against
  a threshold with a slack (2**-20 relative, 2**-20 (max |coordinate|)**2 absolute) that covers the
  rounding, so it never skips a half the float64 test would keep.
- hand -> object: the parts in turn, the second seeded with the first's nearest (kept on a tie: lower
  indices); object -> hand: each part's vertices against the hand moved into that part's frame.

The search has no distance bound: one at the clamp would lose the true nearest index beyond it, which
ARCTIC keeps. The kernels are compiled without fastmath: contracting to FMA would change the distances.
"""
from __future__ import annotations

from functools import partial

import numpy as np
from numba import njit

from articap.capture.layout import PARTS
from articap.solvers.frame_threads import pieces, run_tasks, thread_count

SIDE_CODE = {"left": "l", "right": "r"}
G = 16  # queries per group (SIMD lanes)
H = 8   # points per half (a block is G x H)
PIECE_FRAMES = 4096   # frames a thread takes at once, at most (one thread: every frame in one call)


def interaction_fields(hands: dict, parts: dict, clamp_m: float = 0.10, *,
                       threads: int | None = None, hand_slots: dict | None = None) -> dict[str, np.ndarray]:
    """hands {"left"|"right": HandTrack}, parts {"base"|"moving": PartTrack} (articap.solvers.contact).
    threads : frames split across this many threads (None: $ARTICAP_THREADS, else every core this process
    may use; articap.solvers.frame_threads); the arrays are the same for any number.
    hand_slots : {side: group_slots of a pose} to use instead of the groups of this call's first valid pose
    (a long capture in windows keeps the groups of its first window; the nearest vertices are the same
    for any grouping, this keeps even the order of the search).

    -> field_r2o, field_l2o (T, V_hand) float32; field_o2r, field_o2l (T, V_object) float32; index_* int32
    beside each (nearest vertex: object vertex index for *2o, hand vertex index for o2*). Keys only for
    the hands given."""
    names = [p for p in PARTS if parts.get(p) is not None]
    hands = {k: v for k, v in hands.items() if v is not None}
    if not hands:
        return {}
    T = len(next(iter(hands.values())).valid)
    obj_valid = np.ones(T, dtype=bool) if names else np.zeros(T, dtype=bool)
    for p in names:
        obj_valid &= np.asarray(parts[p].valid, dtype=bool)
    canon = [np.ascontiguousarray(parts[p].mesh.vertices, dtype=np.float64).reshape(-1, 3) for p in names]
    offsets = np.cumsum([0] + [len(v) for v in canon])
    n_obj = offsets[-1]
    searched = [k for k, v in enumerate(canon) if len(v)]   # a part without vertices has no nearest
    obj = [_part_groups(canon[k], offsets[k]) for k in searched]
    obj = tuple(tuple(part[i] for part in obj) for i in range(9))   # per kind, a tuple over the parts
    Rs = np.zeros((len(searched), T, 3, 3))
    ts = np.zeros((len(searched), T, 3))
    for i, k in enumerate(searched):
        Rs[i], ts[i] = parts[names[k]].R, parts[names[k]].t

    out, tasks = {}, []
    n_threads = thread_count(threads)
    for side, tr in hands.items():
        c = SIDE_CODE[side]
        hv = np.ascontiguousarray(tr.vertices, dtype=np.float64)
        V = hv.shape[1]
        f_h2o = np.full((T, V), np.nan, dtype=np.float32)
        i_h2o = np.full((T, V), -1, dtype=np.int32)
        f_o2h = np.full((T, n_obj), np.nan, dtype=np.float32)
        i_o2h = np.full((T, n_obj), -1, dtype=np.int32)
        out[f"field_{c}2o"], out[f"index_{c}2o"] = f_h2o, i_h2o
        out[f"field_o2{c}"], out[f"index_o2{c}"] = f_o2h, i_o2h
        valid = np.nonzero(np.asarray(tr.valid, dtype=bool) & obj_valid)[0]
        if not len(valid) or n_obj == 0 or V == 0:
            continue
        slots = (hand_slots or {}).get(side)
        if slots is None:
            slots = group_slots(hv[valid[0]])
        tasks += [partial(_fields_frames, hv, valid[piece], slots, Rs, ts, *obj, clamp_m, f_h2o, i_h2o, f_o2h, i_o2h)
                  for piece in pieces(len(valid), n_threads, PIECE_FRAMES)]
    run_tasks(tasks, n_threads)   # both hands' pieces in one pool: the threads stay busy to the end
    return out


@njit(cache=True, nogil=True)
def group_slots(points):
    """-> (n_groups, 16) point indices: spatially compact groups of 16 (median splits at multiples of 16,
    all full but one), each as two halves of 8 (slots 0-7, 8-15, split along its widest axis); a short
    half repeats its first point (a repeated query or point changes no nearest)."""
    n = len(points)
    order = np.arange(n)
    n_g = max((n + G - 1) // G, 1)
    runs = np.empty((2 * n_g + 2, 2), dtype=np.int64)   # a stack of (lo, hi)
    runs[0] = 0, n
    top, starts = 1, []
    while top:
        top -= 1
        lo, hi = runs[top]
        if hi - lo <= G:
            starts.append(lo)
            continue
        mid = G * max(1, min(round((hi - lo) / (2 * G)), (hi - lo - 1) // G))
        _split_widest(points, order[lo:hi], mid)
        runs[top] = lo, lo + mid
        runs[top + 1] = lo + mid, hi
        top += 2
    starts.sort()
    starts.append(n)
    slots = np.empty((len(starts) - 1, G), dtype=np.int64)
    for g in range(len(starts) - 1):
        m = order[starts[g]:starts[g + 1]].copy()
        h = (len(m) + 1) // 2
        _split_widest(points, m, h)
        for j in range(G):
            s, r = divmod(j, H)   # half s, its r-th point (or its first again)
            a, b = (0, h) if s == 0 else (h, len(m))
            slots[g, j] = m[a + r] if a + r < b else (m[a] if b > a else m[0])
    return slots


@njit(cache=True, nogil=True)
def _split_widest(points, idx, k):
    """idx reordered in place so that its first k points are the lowest along their widest axis."""
    axis, widest = 0, -1.0
    for c in range(3):
        lo = hi = points[idx[0], c]
        for i in idx:
            lo, hi = min(lo, points[i, c]), max(hi, points[i, c])
        if hi - lo > widest:
            axis, widest = c, hi - lo
    key = np.empty(len(idx))
    for i in range(len(idx)):
        key[i] = points[idx[i], axis]
    lo, hi = 0, len(idx) - 1
    while lo < hi:   # quickselect (Hoare): key[:k] <= key[k:]
        pivot = key[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while key[i] < pivot:
                i += 1
            while key[j] > pivot:
                j -= 1
            if i <= j:
                key[i], key[j] = key[j], key[i]
                idx[i], idx[j] = idx[j], idx[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break


def _part_groups(v: np.ndarray, offset: int):
    """A part's fixed groups in its canonical frame (ids: vertex index + offset) -> (query blocks
    (n, 3, 16), their ids (n, 16), point blocks (the halves, 2n, 3, 8), their ids (2n, 8) float, query
    boxes (6, n), point boxes (6, 2n), id -> half, the query blocks and point boxes in float32)."""
    slots = group_slots(v)
    Q = np.ascontiguousarray(v[slots].transpose(0, 2, 1))
    qid = slots + offset
    P, pid = _halves(Q), _halves(qid[:, None, :].astype(np.float64))[:, 0].copy()
    qbox, pbox = np.empty((6, len(Q))), np.empty((6, len(P)))
    _boxes(Q, qbox)
    _boxes(P, pbox)
    half_of = np.zeros(offset + len(v), dtype=np.int64)   # vertex id -> its half
    half_of[pid.astype(np.int64).ravel()] = np.repeat(np.arange(len(P)), H)
    return Q, qid, P, pid, qbox, pbox, half_of, Q.astype(np.float32), pbox.astype(np.float32)


def _halves(B):
    """(n, c, 16) -> (2n, c, 8): each group's two halves as point blocks."""
    n, c = B.shape[:2]
    return np.ascontiguousarray(B.reshape(n, c, 2, H).transpose(0, 2, 1, 3).reshape(2 * n, c, H))


@njit(cache=True, nogil=True)
def _boxes(B, box):
    """box[:, k]: (x0, x1, y0, y1, z0, z1) of block k's points."""
    for k in range(B.shape[0]):
        for c in range(3):
            lo = hi = B[k, c, 0]
            for j in range(1, B.shape[2]):
                lo = min(lo, B[k, c, j])
                hi = max(hi, B[k, c, j])
            box[2 * c, k] = lo
            box[2 * c + 1, k] = hi


@njit(cache=True, nogil=True)
def _fields_frames(hv, frames, slots, Rs, ts, OQ, oqid, OP, opid, oqbox, opbox, ohalf_of, OQ32, opbox32, clamp,
                   f_h2o, i_h2o, f_o2h, i_o2h):
    """Every valid frame: the hand moved into each part's frame, both directions searched there.
    OQ ... opbox: tuples over the parts (_part_groups)."""
    n_g = slots.shape[0]
    HQ = np.empty((n_g, 3, G))
    HP = np.empty((2 * n_g, 3, H))
    hpid = np.empty((2 * n_g, H))
    half_of = np.zeros(hv.shape[1], dtype=np.int64)   # hand vertex -> its half
    for g in range(n_g):
        for j in range(G):
            hpid[2 * g + j // H, j % H] = slots[g, j]
            half_of[slots[g, j]] = 2 * g + j // H
    hqbox, hpbox = np.empty((6, n_g)), np.empty((6, 2 * n_g))
    HQ32, hpbox32 = np.empty((n_g, 3, G), dtype=np.float32), np.empty((6, 2 * n_g), dtype=np.float32)
    hd2, harg = np.empty((n_g, G)), np.empty((n_g, G))
    n_q = max([q.shape[0] for q in OQ])
    od2_all, oarg_all = np.empty((n_q, G)), np.empty((n_q, G))
    for f in frames:
        for p in range(len(OQ)):
            _move_in(hv[f], slots, Rs[p, f], ts[p, f], HQ, HP)
            _boxes(HQ, hqbox)
            _boxes(HP, hpbox)
            HQ32[:] = HQ
            hpbox32[:] = hpbox
            # hand -> object: the parts in turn, each after the first seeded with the nearest so far
            _search(HQ, HQ32, hqbox, OP[p], opid[p], opbox[p], opbox32[p], oqbox[p], ohalf_of[p], p > 0, hd2, harg)
            ids = oqid[p]
            od2, oarg = od2_all[:len(ids)], oarg_all[:len(ids)]
            _search(OQ[p], OQ32[p], oqbox[p], HP, hpid, hpbox, hpbox32, hqbox, half_of, False, od2, oarg)
            _write(od2, oarg, ids, clamp, f_o2h[f], i_o2h[f])
        _write(hd2, harg, slots, clamp, f_h2o[f], i_h2o[f])


@njit(cache=True, nogil=True)
def _write(d2, arg, ids, clamp, field, index):
    """A frame's results by slot (squared distance, nearest id) to the vertices' field and index."""
    for g in range(ids.shape[0]):
        for u in range(G):
            field[ids[g, u]] = min(np.sqrt(d2[g, u]), clamp)
            index[ids[g, u]] = int(arg[g, u])


@njit(cache=True, nogil=True)
def _move_in(x, slots, R, t, Q, P):
    """The hand's vertices x (V, 3) in a part's canonical frame, R^T (x - t), as query and point blocks."""
    for g in range(slots.shape[0]):
        for j in range(G):
            v = slots[g, j]
            dx, dy, dz = x[v, 0] - t[0], x[v, 1] - t[1], x[v, 2] - t[2]
            for c in range(3):
                y = dx * R[0, c] + dy * R[1, c] + dz * R[2, c]
                Q[g, c, j] = y
                P[2 * g + j // H, c, j % H] = y


@njit(cache=True, nogil=True)
def _search(Q, Q32, qbox, P, pid, pbox, pbox32, gbox, half_of, seeded, out_d2, out_arg):
    """Nearest point to every query: Q (n, 3, 16) query groups with boxes qbox (6, n); P (2m, 3, 8) the
    point groups' halves, pid their ids (half_of: id -> half), pbox their boxes, gbox (6, m) the groups'
    boxes. -> out_d2, out_arg (n, 16): squared distance and id of the nearest point (the lowest id on a
    tie); seeded: out_d2/out_arg already hold a nearest of other points (kept unless these are nearer).
    Q32, pbox32: Q and pbox rounded to float32, for the query-to-box test (8 lanes a vector, not 4)."""
    m = gbox.shape[1]
    lb = np.empty(m)
    cand = np.empty(m, dtype=np.int64)
    best, arg = np.empty(G), np.empty(G)
    reach = np.empty(G, dtype=np.float32)
    slack = _float32_slack(qbox, pbox)
    prev = -1
    for g in range(Q.shape[0]):
        _box_bounds(qbox, g, gbox, lb)
        h0 = h1 = -1
        if seeded:
            best[:] = out_d2[g]
            arg[:] = out_arg[g]
        else:   # start from the nearer half of the nearest group, and the previous group's nearest
            k0 = _argmin(lb)
            h0 = 2 * k0 + (_pair_bound(qbox, g, pbox, 2 * k0 + 1) < _pair_bound(qbox, g, pbox, 2 * k0))
            h1 = prev if prev != h0 else -1
            best[:] = np.inf
            arg[:] = 0.0
            _block(Q, g, P, pid, h0, best, arg)
            if h1 >= 0:
                _block(Q, g, P, pid, h1, best, arg)
        U = _lane_max(best)
        _reach32(best, slack, reach)
        nc = 0
        for k in range(m):   # the groups that can hold a nearer point (branch-free list)
            cand[nc] = k
            nc += lb[k] <= U
        for w in range(nc):
            k = cand[w]
            if lb[k] > U:
                continue
            for h in range(2 * k, 2 * k + 2):
                if h != h0 and h != h1 and _can_improve(Q32, g, pbox32, h, reach):
                    _block(Q, g, P, pid, h, best, arg)
                    U = _lane_max(best)
                    _reach32(best, slack, reach)
        out_d2[g] = best
        out_arg[g] = arg
        if not seeded:
            prev = half_of[int(arg[0])]


@njit(cache=True, nogil=True, inline="always")
def _argmin(a):
    k0 = 0
    for k in range(1, len(a)):
        if a[k] < a[k0]:
            k0 = k
    return k0


@njit(cache=True, nogil=True, inline="always")
def _pair_bound(qbox, g, pbox, k):
    """Squared distance between box g of qbox and box k of pbox."""
    gx = max(max(qbox[0, g] - pbox[1, k], pbox[0, k] - qbox[1, g]), 0.0)
    gy = max(max(qbox[2, g] - pbox[3, k], pbox[2, k] - qbox[3, g]), 0.0)
    gz = max(max(qbox[4, g] - pbox[5, k], pbox[4, k] - qbox[5, g]), 0.0)
    return gx * gx + gy * gy + gz * gz


@njit(cache=True, nogil=True, inline="always")
def _box_bounds(qbox, g, pbox, lb):
    """lb[k]: squared distance between box g of qbox and box k of pbox, a lower bound of every pair in them
    (as computed: the rounding of a difference is monotone, so never above a pair's computed distance)."""
    x0, x1, y0, y1, z0, z1 = qbox[0, g], qbox[1, g], qbox[2, g], qbox[3, g], qbox[4, g], qbox[5, g]
    for k in range(pbox.shape[1]):
        gx = max(max(x0 - pbox[1, k], pbox[0, k] - x1), 0.0)
        gy = max(max(y0 - pbox[3, k], pbox[2, k] - y1), 0.0)
        gz = max(max(z0 - pbox[5, k], pbox[4, k] - z1), 0.0)
        lb[k] = gx * gx + gy * gy + gz * gz


@njit(cache=True, nogil=True, inline="always")
def _float32_slack(qbox, pbox):
    """2**-20 (max |coordinate|)**2: with a relative 2**-20 it covers what rounding the queries and boxes
    to float32 and the float32 arithmetic can take off a query-to-box bound (a few 2**-24 R a gap)."""
    r = 0.0
    for c in range(6):
        for k in range(qbox.shape[1]):
            r = max(r, abs(qbox[c, k]))
        for k in range(pbox.shape[1]):
            r = max(r, abs(pbox[c, k]))
    return r * r * 2.0 ** -20


@njit(cache=True, nogil=True, inline="always")
def _reach32(best, slack, reach):
    """float32 thresholds for the query-to-box test, never below the float64 best it stands for."""
    for u in range(G):
        reach[u] = (best[u] + slack) * (1.0 + 2.0 ** -20)


@njit(cache=True, nogil=True, inline="always")
def _can_improve(Q, g, pbox, k, best):
    """Is box k within the current best of any query of group g (<=: a tie may have a lower id)?
    In float32 (Q, pbox, best: _reach32): a bound a little low, never above the float64 one."""
    x0, x1, y0, y1, z0, z1 = pbox[0, k], pbox[1, k], pbox[2, k], pbox[3, k], pbox[4, k], pbox[5, k]
    near = False
    for u in range(G):
        gx = max(max(x0 - Q[g, 0, u], Q[g, 0, u] - x1), np.float32(0.0))
        gy = max(max(y0 - Q[g, 1, u], Q[g, 1, u] - y1), np.float32(0.0))
        gz = max(max(z0 - Q[g, 2, u], Q[g, 2, u] - z1), np.float32(0.0))
        near |= gx * gx + gy * gy + gz * gz <= best[u]
    return near


@njit(cache=True, nogil=True)
def _block(Q, g, P, pid, k, best, arg):
    """The 16 x 8 block: each query of group g keeps the nearer of its best and half k's points.
    Not inlined: on its own the compiler keeps best/arg in registers over the 8 points."""
    for j in range(H):
        px, py, pz, i = P[k, 0, j], P[k, 1, j], P[k, 2, j], pid[k, j]
        for u in range(G):
            d = (Q[g, 0, u] - px) ** 2 + (Q[g, 1, u] - py) ** 2 + (Q[g, 2, u] - pz) ** 2
            take = (d < best[u]) | ((d == best[u]) & (i < arg[u]))
            best[u] = min(best[u], d)
            arg[u] = i if take else arg[u]


@njit(cache=True, nogil=True, inline="always")
def _lane_max(best):
    m = best[0]
    for u in range(1, G):
        m = max(m, best[u])
    return m
