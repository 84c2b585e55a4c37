"""Distances and inside tests between points and triangle meshes, and point-to-line distance.

Every function takes metres and returns metres. Written out with numpy because trimesh's nearest-point
and containment queries need rtree, which articap does not depend on. Wrong shapes are refused with a
ValueError naming the argument (articap.geometry.checks).
"""
from __future__ import annotations

import numpy as np

from articap.geometry.checks import checked


def point_mesh_distance(points: np.ndarray, mesh, *, chunk: int = 512) -> np.ndarray:
    """Unsigned distance from points to a triangle mesh: (N, 3) metres -> (N,) metres.

    Written out because trimesh's nearest-point queries need rtree, which articap does not depend on.
    Exact: each point is tested only against the triangles whose bounding sphere could beat the
    nearest vertex distance (a cheap cull), then by exact point-triangle distance.
    """
    pts = checked(points, "points", ("N", 3))
    tri = _triangles(mesh)  # (F, 3, 3)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    centre = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centre[:, None], axis=2).max(axis=1)
    out = np.empty(len(pts))
    for s in range(0, len(pts), chunk):
        q = pts[s:s + chunk]
        upper = np.sqrt(((q[:, None] - verts[None]) ** 2).sum(-1).min(axis=1))  # nearest vertex
        lower = np.linalg.norm(q[:, None] - centre[None], axis=2) - radius  # (n, F)
        i, f = np.nonzero(lower <= upper[:, None] + 1e-12)
        sq = _point_triangle_sq(q[i], tri[f, 0], tri[f, 1], tri[f, 2])
        best = np.full(len(q), np.inf)
        np.minimum.at(best, i, sq)
        out[s:s + chunk] = np.sqrt(np.minimum(best, upper**2))
    return out


def point_mesh_distance_naive(points: np.ndarray, mesh) -> np.ndarray:
    """The slow, obvious reference for point_mesh_distance: every point against every triangle."""
    pts = checked(points, "points", ("N", 3))
    tri = _triangles(mesh)
    return np.sqrt(_point_triangle_sq(pts[:, None], tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]).min(axis=1))


def _triangles(mesh) -> np.ndarray:
    """The mesh's triangles (F, 3, 3) float64, checked."""
    return checked(mesh.triangles, "mesh.triangles", ("F", 3, 3))


def _point_triangle_sq(p, a, b, c):
    """Squared distance from p to triangles abc (broadcast (..., 3)); Ericson's region tests, vectorised."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + ab * v[..., None] + ac * w[..., None]  # interior
        # edges
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    e_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    closest = np.where(e_bc[..., None], b + (c - b) * t_bc[..., None], closest)
    closest = np.where(e_ac[..., None], a + ac * t_ac[..., None], closest)
    closest = np.where(e_ab[..., None], a + ab * t_ab[..., None], closest)
    # vertices (checked last so they win)
    closest = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, closest)
    closest = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, closest)
    diff = p - closest
    return (diff * diff).sum(-1)


def points_inside(points: np.ndarray, mesh, *, chunk: int = 256) -> np.ndarray:
    """(N, 3) points -> (N,) bool, inside the closed mesh, by the winding number (solid angles summed).

    Robust for watertight meshes and needs no spatial index (trimesh's `contains` needs rtree)."""
    pts = checked(points, "points", ("N", 3))
    tri = _triangles(mesh)
    out = np.empty(len(pts), dtype=bool)
    for s in range(0, len(pts), chunk):
        a, b, c = (tri[None, :, k] - pts[s:s + chunk, None] for k in range(3))  # (n, F, 3)
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        num = np.einsum("nfi,nfi->nf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("nfi,nfi->nf", a, b) * lc
               + np.einsum("nfi,nfi->nf", b, c) * la + np.einsum("nfi,nfi->nf", c, a) * lb)
        winding = 2 * np.arctan2(num, den).sum(axis=1) / (4 * np.pi)  # Van Oosterom-Strackee
        out[s:s + chunk] = winding > 0.5
    return out


def point_axis_distance(points: np.ndarray, axis_point: np.ndarray, axis_direction: np.ndarray) -> np.ndarray:
    """(..., 3) points -> (...) distance to the line (p, d), metres."""
    d = checked(axis_direction, "axis_direction", (3,))
    d = d / np.linalg.norm(d)
    v = checked(points, "points", ("...", 3)) - checked(axis_point, "axis_point", (3,))
    return np.linalg.norm(v - (v @ d)[..., None] * d, axis=-1)
