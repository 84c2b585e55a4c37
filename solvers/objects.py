"""Articulated objects: part meshes in the canonical frame and the markers on them.

Positions in metres (marker centres), canonical frame = articulation 0; an object with only a `base`
part is rigid. The file edge (object.json and the meshes) is articap.pipelines.files.project.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from articap.errors import LayoutError


@dataclass(frozen=True, eq=False)
class ArticulatedObject:
    """name : str
    meshes : dict part -> trimesh.Trimesh, canonical frame, metres
    marker_labels : (M,) str ; marker_parts : (M,) str in articap.capture.layout.PARTS ; marker_positions : (M, 3) float, metres
    mesh_files : dict part -> file name (relative to the object folder)
    axis : (point (3,), unit direction (3,)) canonical frame, metres, for an object whose axis is known by
        construction (object.json "axis"; ARCTIC's meshes: (0, 0, 0), (0, 0, -1)), else None
    An object may have no markers (posed from files, e.g. ARCTIC's, but never solved from a capture).
    """

    name: str
    meshes: dict
    marker_labels: tuple
    marker_parts: tuple
    marker_positions: np.ndarray
    mesh_files: dict
    axis: tuple | None = None

    @property
    def has_markers(self) -> bool:
        return len(self.marker_labels) > 0

    @property
    def is_rigid(self) -> bool:
        return "moving" not in self.meshes

    def part_mask(self, part: str) -> np.ndarray:
        """(M,) bool, markers on `part`."""
        return np.array([p == part for p in self.marker_parts], dtype=bool)

    def labels_of(self, part: str) -> list[str]:
        return [s for s, p in zip(self.marker_labels, self.marker_parts) if p == part]


def check_part_markers(obj: ArticulatedObject, part: str, where) -> None:
    """At least 3 non-collinear markers on `part` (else LayoutError naming `where`, e.g. the object.json);
    a warning for markers more than 2 cm from the part's mesh."""
    pts = obj.marker_positions[obj.part_mask(part)]
    if len(pts) < 3:
        raise LayoutError(f"{where}: part {part} has {len(pts)} markers; at least 3 non-collinear are needed")
    s = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
    if s[1] < 1e-3 * max(s[0], 1e-12) or s[1] < 1e-4:
        raise LayoutError(f"{where}: the markers of part {part} are collinear; the pose is undetermined")
    # brute-force point-triangle distance: trimesh's nearest queries need rtree, which articap does not depend on
    from articap.geometry.meshes import point_mesh_distance

    mesh = obj.meshes[part]
    dist = point_mesh_distance(pts, mesh) if len(mesh.faces) else np.zeros(len(pts))
    far = [lab for lab, d in zip(obj.labels_of(part), dist) if d > 0.02]
    if far:
        warnings.warn(f"{where}: markers {far} lie more than 2 cm from the {part} mesh")


def moving_part_pose(R, t, arti, axis_point, axis_direction) -> tuple[np.ndarray, np.ndarray]:
    """The moving part's canonical -> world pose per frame from the base's (R (T, 3, 3), t (T, 3)) and the
    articulation arti (T,) radians about the line (axis_point, axis_direction) of the canonical frame:
    x -> R (Ra (x - p) + p) + t, returned as (R Ra, R (p - Ra p) + t), so posed moving vertices are
    v @ R_m.T + t_m like the base's."""
    from articap.geometry.rotations import axis_angle_to_matrix

    p = np.asarray(axis_point, dtype=np.float64)
    d = np.asarray(axis_direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    Ra = axis_angle_to_matrix(np.asarray(arti, dtype=np.float64).reshape(-1)[:, None] * d)
    return R @ Ra, np.einsum("tij,tj->ti", R, p - np.einsum("tij,j->ti", Ra, p)) + t
