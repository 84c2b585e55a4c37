"""Procedural articulated objects with exact axes, and marker placement on arbitrary part meshes.

An object is two watertight part meshes ("base", "moving") in its canonical frame (articulation 0)
plus a revolute axis (point p, unit direction d): the moving part rotates by w about (p, d),
right-handed about d, with d's sign chosen so that opening is positive (articap's object convention).
Everything is in metres and radians.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from articap.capture.layout import MARKER_RADIUS
from articap.errors import LayoutError
from articap.geometry.meshes import point_axis_distance, point_mesh_distance, points_inside
from articap.geometry.rotations import axis_angle_to_matrix
from articap.solvers.objects import ArticulatedObject

MIN_AXIS_DISTANCE = 0.02  # m, markers closer than this to the axis barely see the articulation


@dataclass(frozen=True, eq=False)
class SimObject:
    """A simulated articulated object with its exact axis.

    object : ArticulatedObject, meshes "base"/"moving", markers "<name>_b1.." and "<name>_m1.."
    axis_point : (3,) float, metres, a point on the axis (canonical frame)
    axis_direction : (3,) float, unit; opening is a positive rotation about it
    range : (2,) float, radians, plausible articulation [closed, fully open]
    """

    object: ArticulatedObject
    axis_point: np.ndarray
    axis_direction: np.ndarray
    range: np.ndarray

    @property
    def name(self) -> str:
        return self.object.name


def _sample_surface(mesh, n: int, rng: np.random.Generator):
    """Area-weighted surface samples from our own generator (trimesh's sampler seeds its own).

    -> points (n, 3), unit face normals (n, 3)."""
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    face = rng.choice(len(area), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    tri = np.asarray(mesh.triangles)[face]
    pts = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return pts, np.asarray(mesh.face_normals)[face]


def _farthest_points(points: np.ndarray, n: int, start: int, accept=None) -> np.ndarray:
    """Greedy farthest-point sampling: indices (<= n,) into points (N, 3), beginning at `start`.

    accept : optional callable index -> bool, asked only about the points about to be chosen
    (an expensive test, such as inside/outside, then runs a handful of times instead of N).
    """
    chosen = []
    dist = np.full(len(points), np.inf)
    i = start
    while True:
        if accept is None or accept(i):
            chosen.append(i)
            dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
        dist[i] = -np.inf  # chosen or rejected: never again
        if len(chosen) == n:
            break
        i = int(np.argmax(dist))
        if dist[i] == -np.inf:  # ran out of points
            break
    return np.array(chosen, dtype=np.intp)


def place_markers(name: str, base_mesh, moving_mesh, n_per_part, rng: np.random.Generator, *,
                  axis_point, axis_direction, radius: float = MARKER_RADIUS,
                  min_axis_distance: float = MIN_AXIS_DISTANCE, n_candidates: int = 1500,
                  mesh_files: dict | None = None) -> ArticulatedObject:
    """Put markers on two part meshes: spread out, off the axis, centres one radius off the surface.

    name : str, object name; labels are "<name>_b1".. on the base and "<name>_m1".. on the moving part
    base_mesh, moving_mesh : trimesh.Trimesh, canonical frame (articulation 0), metres, watertight
    n_per_part : int or (int, int) markers on (base, moving), at least 3 each
    rng : numpy Generator (the only source of randomness)
    axis_point : (3,), axis_direction : (3,) the revolute axis, metres
    radius : float, metres; a marker's centre is radius along the outward face normal from its surface point
    min_axis_distance : float, metres; no marker closer than this to the axis
    mesh_files : dict part -> file name for save_object (default base.obj / moving.obj)

    Candidates are area-weighted surface samples whose centre is free: about `radius` from its own part
    (not buried in a concave corner), outside both parts, and more than radius + 1 mm from the other part
    at articulation 0 (so no marker sits in the joint's contact faces). Farthest-point sampling then
    spreads the markers over each part.
    """
    n_b, n_m = (n_per_part, n_per_part) if np.isscalar(n_per_part) else tuple(n_per_part)
    if min(n_b, n_m) < 3:
        raise LayoutError(f"object {name}: need at least 3 markers per part, got {n_b} base / {n_m} moving")
    meshes = {"base": base_mesh, "moving": moving_mesh}
    labels, parts, positions = [], [], []
    for part, other, n, tag in (("base", "moving", n_b, "b"), ("moving", "base", n_m, "m")):
        mesh = meshes[part]
        pts, nrm = _sample_surface(mesh, n_candidates, rng)
        centres = pts + radius * nrm
        ok = point_axis_distance(centres, axis_point, axis_direction) >= min_axis_distance
        ok[ok] = point_mesh_distance(centres[ok], mesh) >= 0.9 * radius
        ok[ok] = point_mesh_distance(centres[ok], meshes[other]) >= radius + 1e-3
        cand = centres[ok]
        if len(cand) < n:
            raise LayoutError(f"object {name}: only {len(cand)} free marker sites on the {part} mesh "
                              f"at >= {min_axis_distance * 100:g} cm from the axis; need {n}")

        def outside_both(i, cand=cand, mesh=mesh, other=meshes[other]):
            c = cand[i:i + 1]
            return not (points_inside(c, mesh)[0] or points_inside(c, other)[0])

        # start at the site farthest from the part's centre: deterministic and on the periphery
        start = int(np.argmax(np.linalg.norm(cand - cand.mean(0), axis=1)))
        pick = _farthest_points(cand, n, start, accept=outside_both)
        if len(pick) < n:
            raise LayoutError(f"object {name}: only {len(pick)} marker sites outside both parts on the {part} mesh; need {n}")
        sel = cand[pick]
        sv = np.linalg.svd(sel - sel.mean(0), compute_uv=False)
        if sv[1] < 0.1 * sv[0]:
            raise LayoutError(f"object {name}: markers on the {part} part came out nearly collinear")
        for i, c in enumerate(sel, 1):
            labels.append(f"{name}_{tag}{i}")
            parts.append(part)
            positions.append(c)
    return ArticulatedObject(
        name=name,
        meshes=meshes,
        marker_labels=tuple(labels),
        marker_parts=tuple(parts),
        marker_positions=np.array(positions),
        mesh_files=dict(mesh_files or {"base": "base.obj", "moving": "moving.obj"}),
    )


# -- the procedural objects ------------------------------------------------------------------------

def _box(extents, centre):
    import trimesh

    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def _prism(outline_xy: np.ndarray, z0: float, z1: float):
    """Watertight convex prism: the convex hull of a 2D outline (K, 2) between heights z0 < z1."""
    import trimesh

    k = len(outline_xy)
    pts = np.vstack([np.c_[outline_xy, np.full(k, z0)], np.c_[outline_xy, np.full(k, z1)]])
    return trimesh.convex.convex_hull(pts)


def _rounded_outline(centres_r: list[tuple[float, float, float]], n: int = 16) -> np.ndarray:
    """Points on circles (x, y, r): their convex hull is a rounded, tapered outline."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.vstack([np.c_[x + r * np.cos(a), y + r * np.sin(a)] for x, y, r in centres_r])


def _box_object():
    # a 20 x 15 x 8 cm box with a 2 cm lid, hinged along the top back edge (y = +7.5 cm)
    base = _box((0.20, 0.15, 0.08), (0.0, 0.0, 0.04))
    lid = _box((0.20, 0.15, 0.02), (0.0, 0.0, 0.0805 + 0.01))
    p = np.array([0.0, 0.075, 0.0805])
    d = np.array([-1.0, 0.0, 0.0])  # about -x the front of the lid (y < 0.075) goes up: opening is positive
    return base, lid, p, d, np.radians([0.0, 110.0]), (5, 5)


def _laptop_object():
    # 30 x 20 cm laptop: 1.5 cm keyboard base, 0.7 cm screen lying on it when closed, hinge at the back
    base = _box((0.30, 0.20, 0.015), (0.0, 0.0, 0.0075))
    screen = _box((0.30, 0.20, 0.007), (0.0, 0.0, 0.0155 + 0.0035))
    p = np.array([0.0, 0.10, 0.0155])
    d = np.array([-1.0, 0.0, 0.0])
    return base, screen, p, d, np.radians([0.0, 130.0]), (5, 5)


def _scissors_object():
    # two 3 mm thick halves stacked at the pivot, blades to +x (10 cm), handles to -x, bent apart
    # in y so each handle shows from above; 18-19 cm overall. The pivot axis is the stacking normal.
    lower = _prism(_rounded_outline([(0.100, 0.000, 0.002), (0.0, 0.0, 0.008), (-0.068, -0.020, 0.013)]),
                   0.0, 0.003)
    upper = _prism(_rounded_outline([(0.100, 0.000, 0.002), (0.0, 0.0, 0.008), (-0.068, 0.020, 0.013)]),
                   0.0032, 0.0062)
    p = np.array([0.0, 0.0, 0.003])
    d = np.array([0.0, 0.0, -1.0])  # the upper handle (+y) swings further out to +y: opening is positive
    # "as scanned": the scanner's frame is arbitrary, so the axis is oblique and off the origin
    R = axis_angle_to_matrix(np.array([0.35, -0.6, 0.9]))
    t = np.array([0.03, -0.02, 0.05])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    lower.apply_transform(T)
    upper.apply_transform(T)
    return lower, upper, R @ p + t, R @ d, np.radians([0.0, 60.0]), (4, 4)


#: longest edge of the simulated meshes: a box of 8 corners has no vertex where a fingertip touches, so
#: contact labels and ARCTIC's vertex metrics (CDev, MDev, SR) need a mesh about as dense as a scan's
MESH_EDGE = 0.02


def _dense(mesh):
    """The same surface split into triangles no longer than MESH_EDGE (after the markers are placed, so
    the markers and everything simulated from them are those of the coarse mesh)."""
    import trimesh

    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=MESH_EDGE)
    dense = trimesh.Trimesh(v, f, process=True)
    return dense


_BUILDERS = {"box": _box_object, "laptop": _laptop_object, "scissors": _scissors_object}


def procedural_objects(*, seed: int = 2023) -> dict[str, SimObject]:
    """The simulated objects: "box", "laptop", "scissors" -> SimObject.

    The marker layout is part of the object (a physical fact), so it comes from a fixed `seed`
    independent of any capture's seed; the same call always gives the same objects.
    """
    out = {}
    for i, (name, build) in enumerate(_BUILDERS.items()):
        base, moving, p, d, rng_range, n = build()
        rng = np.random.default_rng([seed, i])
        obj = place_markers(name, base, moving, n, rng, axis_point=p, axis_direction=d)
        obj = replace(obj, meshes={part: _dense(m) for part, m in obj.meshes.items()})
        out[name] = SimObject(object=obj, axis_point=np.asarray(p, float),
                              axis_direction=np.asarray(d, float) / np.linalg.norm(d),
                              range=np.asarray(rng_range, float))
    return out
