"""Articulated objects: part meshes in the canonical frame and the markers on them (object.json).

object.json, exactly:
  {"name": "box", "parts": {"base": "bottom.obj", "moving": "top.obj"},
   "markers": {"box_b1": {"part": "base", "position": [x, y, z]}, ...}}
mesh paths relative to the folder, positions in metres (marker centres), canonical frame = articulation 0.
An object with only a `base` part is rigid.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from articap.capture.layout import PARTS, marker_position
from articap.errors import LayoutError


@dataclass(frozen=True, eq=False)
class ArticulatedObject:
    """name : str
    meshes : dict part -> trimesh.Trimesh, canonical frame, metres
    marker_labels : (M,) str ; marker_parts : (M,) str in PARTS ; marker_positions : (M, 3) float, metres
    mesh_files : dict part -> file name (relative to the object folder)
    """

    name: str
    meshes: dict
    marker_labels: tuple
    marker_parts: tuple
    marker_positions: np.ndarray
    mesh_files: dict

    @property
    def is_rigid(self) -> bool:
        return "moving" not in self.meshes

    def part_mask(self, part: str) -> np.ndarray:
        """(M,) bool, markers on `part`."""
        return np.array([p == part for p in self.marker_parts], dtype=bool)

    def labels_of(self, part: str) -> list[str]:
        return [s for s, p in zip(self.marker_labels, self.marker_parts) if p == part]


def load_object(folder: str | Path) -> ArticulatedObject:
    """Read `folder/object.json` and its meshes; errors name the file and what is wrong."""
    import trimesh

    folder = Path(folder)
    path = folder / "object.json"
    def no_duplicates(pairs):
        keys = [k for k, _ in pairs]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise LayoutError(f"{path}: duplicate keys {dup} (each marker label must appear once)")
        return dict(pairs)

    try:
        spec = json.loads(path.read_text(), object_pairs_hook=no_duplicates)
    except FileNotFoundError:
        raise LayoutError(f"{path}: no object description (expected object.json in {folder})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LayoutError(f"{path}: not valid JSON ({e})") from None
    except OSError as e:  # a directory named object.json, a file given as the folder, no permission
        raise LayoutError(f"{path}: cannot read the object description ({e.strerror or e})") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("parts"), dict) or not isinstance(spec.get("markers"), dict):
        raise LayoutError(f"{path}: expected keys 'parts' and 'markers' (objects)")
    parts = spec["parts"]
    if "base" not in parts or set(parts) - set(PARTS):
        raise LayoutError(f"{path}: parts must be 'base' and optionally 'moving', got {sorted(parts)}")
    meshes = {}
    for part, fname in parts.items():
        if not isinstance(fname, str) or not fname.strip():
            raise LayoutError(f"{path}: part {part} must name its mesh file (a path relative to {folder}), got {fname!r}")
        mesh_path = folder / fname
        if not mesh_path.is_file():
            what = "is not a file" if mesh_path.exists() else "does not exist"
            raise LayoutError(f"{mesh_path}: the {part} mesh file named in {path.name} {what}")
        try:
            mesh = trimesh.load(mesh_path, force="mesh", process=False)
        except ImportError:  # trimesh guesses a binary file's text encoding with an optional package
            raise LayoutError(f"{mesh_path}: cannot load the {part} mesh (not a mesh file trimesh can read)") from None
        except Exception as e:  # trimesh raises many types for a bad file
            raise LayoutError(f"{mesh_path}: cannot load the {part} mesh ({e})") from None
        if len(mesh.vertices) == 0:
            raise LayoutError(f"{mesh_path}: the {part} mesh is empty")
        if not mesh.is_watertight:
            warnings.warn(f"{mesh_path}: the {part} mesh is not watertight; contact labels may be wrong")
        meshes[part] = mesh
    labels, mparts, positions = [], [], []
    for label, m in spec["markers"].items():
        if not isinstance(m, dict) or not isinstance(m.get("part"), str) or m["part"] not in parts:
            raise LayoutError(f"{path}: marker {label} must name a part among {sorted(parts)}")
        pos = marker_position(m, path, label)
        labels.append(str(label))
        mparts.append(m["part"])
        positions.append(pos)
    obj = ArticulatedObject(
        name=str(spec.get("name", folder.name)),
        meshes=meshes,
        marker_labels=tuple(labels),
        marker_parts=tuple(mparts),
        marker_positions=np.array(positions).reshape(-1, 3),
        mesh_files={k: str(v) for k, v in parts.items()},
    )
    for part in parts:
        _check_part_markers(obj, part, path)
    return obj


def _check_part_markers(obj: ArticulatedObject, part: str, path: Path) -> None:
    pts = obj.marker_positions[obj.part_mask(part)]
    if len(pts) < 3:
        raise LayoutError(f"{path}: part {part} has {len(pts)} markers; at least 3 non-collinear are needed")
    s = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
    if s[1] < 1e-3 * max(s[0], 1e-12) or s[1] < 1e-4:
        raise LayoutError(f"{path}: the markers of part {part} are collinear; the pose is undetermined")
    # brute-force point-triangle distance: trimesh's nearest queries need rtree, which articap does not depend on
    from articap.geometry.meshes import point_mesh_distance

    mesh = obj.meshes[part]
    dist = point_mesh_distance(pts, mesh) if len(mesh.faces) else np.zeros(len(pts))
    far = [lab for lab, d in zip(obj.labels_of(part), dist) if d > 0.02]
    if far:
        warnings.warn(f"{path}: markers {far} lie more than 2 cm from the {part} mesh")


def save_object(obj: ArticulatedObject, folder: str | Path) -> Path:
    """Write the meshes and object.json into `folder` (atomically per file); returns the json path."""
    from articap.capture.formats.atomic import atomic_path, write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for part, mesh in obj.meshes.items():
        fname = obj.mesh_files.get(part, f"{part}.obj")
        with atomic_path(folder / fname) as tmp:
            mesh.export(tmp, file_type=Path(fname).suffix.lstrip(".") or "obj")
    spec = {
        "name": obj.name,
        "parts": {part: obj.mesh_files.get(part, f"{part}.obj") for part in obj.meshes},
        "markers": {
            lab: {"part": part, "position": [float(x) for x in pos]}
            for lab, part, pos in zip(obj.marker_labels, obj.marker_parts, obj.marker_positions)
        },
    }
    path = folder / "object.json"
    write_text(path, json.dumps(spec, indent=2) + "\n")
    return path
