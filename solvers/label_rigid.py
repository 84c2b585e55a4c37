"""Finding a rigid marker cluster among anonymous points by its rest geometry, and telling when a layout
cannot be told apart from a copy of itself (symmetric layouts).

The signature of a rigid part is its inter-marker distances: every point triple whose three distances
match a triple of the part's markers is a pose hypothesis (Kabsch on the three), which is kept when the
rest of the part's markers land on points too (one point each, the nearest within the fit gate), then
refitted on all of them. Metres throughout.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from .label_kernels import kabsch, spread  # noqa: F401  (one-frame Kabsch, compiled; used here and by the labellers)

#: most model triples tried per search (the widest ones first): enough for a part of 8-10 markers
MAX_TRIPLES = 24


@dataclass(frozen=True, eq=False)
class RigidHit:
    """One pose hypothesis of a rigid part.

    points : (M,) int, the point each marker lands on (-1 none) ; R (3, 3), t (3,): rest -> world
    rms : metres, over the markers found ; n : markers found
    """

    points: np.ndarray
    R: np.ndarray
    t: np.ndarray
    rms: float

    @property
    def n(self) -> int:
        return int((self.points >= 0).sum())


def model_triples(rest: np.ndarray, most: int = MAX_TRIPLES) -> list[tuple[int, int, int]]:
    """Triples of the part's markers, widest (largest triangle) first."""
    M = len(rest)
    tri = list(combinations(range(M), 3))
    area = [np.linalg.norm(np.cross(rest[j] - rest[i], rest[k] - rest[i])) for i, j, k in tri]
    return [tri[i] for i in np.argsort(area)[::-1][:most]]


def find_rigid(rest: np.ndarray, points: np.ndarray, *, tol: float, fit_gate: float, min_found: int,
               triples=None, limit: int = 400) -> list[RigidHit]:
    """Pose hypotheses of the part `rest` (M, 3) among `points` (N, 3) (finite rows only), best first:
    those placing at least `min_found` markers within `fit_gate` of a point (one point per marker), refitted
    on them, distinct in their point assignment. tol : metres, how far a point pair's distance may be from
    the rest distance of a marker pair. limit : most point triples tried (the rest are not looked at)."""
    rest = np.asarray(rest, float)
    pts = np.asarray(points, float)
    M, N = len(rest), len(pts)
    if N < 3 or M < 3:
        return []
    Dp = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1))
    Dr = np.sqrt(((rest[:, None] - rest[None]) ** 2).sum(-1))
    near = [np.abs(Dp - Dr[i, j]) < tol for i, j in np.ndindex(M, M)]   # (M*M) of (N, N) bool, lazily small
    hyp = []   # (model triple, point triple) whose three distances match
    tried = 0
    for i, j, k in (triples or model_triples(rest)):
        A = near[i * M + j].copy()
        np.fill_diagonal(A, False)
        a, b = np.nonzero(A)
        if not len(a):
            continue
        C = near[i * M + k][a] & near[j * M + k][b]
        C[np.arange(len(a)), a] = False
        C[np.arange(len(a)), b] = False
        h, c = np.nonzero(C)
        if not len(h):
            continue
        tri_pts = np.stack([a[h], b[h], c], axis=1)[: max(limit - tried, 0)]
        tried += len(tri_pts)
        hyp.append((np.tile([i, j, k], (len(tri_pts), 1)), tri_pts))
        if tried >= limit:
            break
    seen: dict = {}
    if not hyp:
        return []
    # every hypothesis posed at once (batched Kabsch on its three markers); only those placing enough markers
    # near points, once per first assignment, are grown (the same assignment grows the same hit)
    mt = np.concatenate([m for m, _ in hyp])
    pt = np.concatenate([q for _, q in hyp])
    R, t = _kabsch_batch(rest[mt], pts[pt])
    pred = np.einsum("hij,mj->hmi", R, rest) + t[:, None]
    D = np.sqrt(((pred[:, :, None] - pts[None, None]) ** 2).sum(-1))     # (H, M, N)
    jn = D.argmin(2)
    ok = np.take_along_axis(D, jn[..., None], 2)[..., 0] < fit_gate
    firsts: dict = {}
    for h in np.flatnonzero(ok.sum(1) >= max(min_found, 3)):
        firsts.setdefault(tuple(np.where(ok[h], jn[h], -1)), h)
    for h in firsts.values():
        hit = _grow(rest, pts, R[h], t[h], fit_gate)
        if hit is not None and hit.n >= min_found:
            key = tuple(hit.points)
            if key not in seen:
                seen[key] = hit
    return sorted(seen.values(), key=lambda h: (-h.n, h.rms))


def _kabsch_batch(src, dst):
    """Rigid fits dst ≈ src @ R.T + t of a batch: src, dst (H, n, 3) -> R (H, 3, 3), t (H, 3)."""
    sc, dc = src.mean(1), dst.mean(1)
    H = np.einsum("hni,hnj->hij", src - sc[:, None], dst - dc[:, None])
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2).copy()
    flip = np.linalg.det(V @ np.swapaxes(U, 1, 2)) < 0
    V[flip, :, 2] *= -1
    R = V @ np.swapaxes(U, 1, 2)
    return R, dc - np.einsum("hij,hj->hi", R, sc)


def _grow(rest, pts, R, t, fit_gate, rounds: int = 2):
    """From a pose, every marker's nearest point within fit_gate (each point once), refitted."""
    for _ in range(rounds):
        pred = rest @ R.T + t
        D = np.sqrt(((pred[:, None] - pts[None]) ** 2).sum(-1))
        j = D.argmin(1)
        d = D[np.arange(len(rest)), j]
        ok = d < fit_gate
        if np.unique(j[ok]).size < ok.sum():   # two markers on one point: keep the nearer
            for p in np.unique(j[ok]):
                rows = np.flatnonzero(ok & (j == p))
                if len(rows) > 1:
                    ok[rows[rows != rows[np.argmin(d[rows])]]] = False
        if ok.sum() < 3 or spread(rest[ok]) < 1e-3:
            return None
        R, t = kabsch(rest[ok], pts[j[ok]])
    res = np.linalg.norm(rest[ok] @ R.T + t - pts[j[ok]], axis=1)
    if res.max() > fit_gate:
        return None
    return RigidHit(np.where(ok, j, -1), R, t, float(np.sqrt((res ** 2).mean())))


def best_unique(hits: list[RigidHit], *, margin: float) -> RigidHit | None:
    """The best hypothesis when no other one is as good (as many markers, RMS within `margin` metres)
    while putting a point under another marker: a symmetric match is left alone, never guessed."""
    if not hits:
        return None
    best = hits[0]
    for other in hits[1:]:
        if other.n == best.n and other.rms - best.rms <= margin:
            return None
    return best


def layout_symmetries(rest: np.ndarray, labels, *, tol: float = 0.003) -> list[dict]:
    """Ways a part's markers (rest (M, 3) metres) map onto themselves by a rigid motion within `tol` metres
    (largest residual): each {"swaps": [(label a, label b), ...] the markers a motion exchanges, "max_mm"}.
    Such markers cannot be told apart from their geometry alone: a labeller must leave them unlabelled."""
    rest = np.asarray(rest, float)
    out, found = [], set()
    for hit in find_rigid(rest, rest, tol=tol, fit_gate=tol, min_found=len(rest), limit=5000):
        perm = tuple(int(p) for p in hit.points)
        if perm == tuple(range(len(rest))) or perm in found:
            continue
        found.add(perm)
        res = np.linalg.norm(rest @ hit.R.T + hit.t - rest[list(perm)], axis=1)
        pairs = sorted({tuple(sorted((labels[i], labels[p]))) for i, p in enumerate(perm) if p != i})
        out.append({"swaps": pairs, "max_mm": float(res.max() * 1e3)})
    return out
