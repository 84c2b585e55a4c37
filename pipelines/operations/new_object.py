"""`articap new-object` as a function: read the static capture and the meshes, place the markers
(articap.calib.new_object), write object.json (and copies of the meshes) all or none."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from articap.errors import CalibrationError, LayoutError
from articap.pipelines.files.project import MESH_ERRORS, OBJECT_NAME, save_object


def run_new_object(folder: Path, capture, *, base, moving=(), row=None, meshes=(), name=None, offset_mm=1.5,
                   max_fit_mm=1.0, topic=None, force=False) -> dict:
    """-> {"object": ArticulatedObject, "row", "rows" (median over), "first_frame", "frame" (how the canonical
    frame was defined), "registration" (Registration or None), "written": object.json path}."""
    import trimesh

    from articap.calib.new_object import HALF_WINDOW, base_frame, register_to_meshes, static_pose
    from articap.capture.formats import read_markers
    from articap.capture.layout import check_labels, match_labels
    from articap.solvers.objects import ArticulatedObject, check_part_markers

    folder = Path(folder)
    base, moving, meshes = list(base), list(moving), list(meshes)
    labels = base + moving
    twice = sorted({s for s in labels if labels.count(s) > 1})
    if twice:
        raise LayoutError(f"--base/--moving: markers {twice} are given twice")
    for part, labs in (("base", base), ("moving", moving)):
        if labs and len(labs) < 3:
            raise LayoutError(f"--{part}: {len(labs)} markers; a part needs at least 3 (its pose is undetermined)")
    if len(meshes) > (2 if moving else 1):
        raise LayoutError(f"--mesh: {len(meshes)} files for {'two parts' if moving else 'one part (no --moving)'}")
    if not (offset_mm >= 0 and max_fit_mm > 0):
        raise LayoutError(f"need --offset-mm >= 0 and --max-fit-mm > 0, got {offset_mm:g} and {max_fit_mm:g}")
    if (folder / OBJECT_NAME).exists() and not force:
        raise LayoutError(f"{folder / OBJECT_NAME}: exists; add --force to replace it (its calib.json then goes stale)")
    parts = ["base", "moving"][:len(meshes)]
    loaded = {}
    for part, path in zip(parts, meshes):
        try:
            loaded[part] = trimesh.load(path, force="mesh", process=False)
        except (ImportError, *MESH_ERRORS) as e:
            raise LayoutError(f"{path}: cannot load the {part} mesh ({e})") from None
        if len(loaded[part].faces) == 0:
            raise LayoutError(f"{path}: the {part} mesh has no faces")

    stream = read_markers(capture, topic=topic)
    check_labels(labels, stream.labels, where=str(capture), owner="--base/--moving",
                 hint="give the capture's labels (case and Vicon prefix matter)")
    cols = match_labels(labels, stream.labels)
    x = np.where(stream.visible[:, [cols[s] for s in labels], None], stream.positions[:, [cols[s] for s in labels]], np.nan)
    pose, row = static_pose(x, row=row, labels=labels, where=str(capture), first_frame=stream.first_frame)
    marker_parts = np.array(["base"] * len(base) + ["moving"] * len(moving))

    reg = None
    if loaded:
        use = np.isin(marker_parts, list(loaded))
        reg = register_to_meshes(pose[use], marker_parts[use], loaded, offset=offset_mm / 1000)
        if reg.rms_mm > max_fit_mm:
            raise CalibrationError(f"{capture}: frame {stream.first_frame + row}: the markers fit the meshes with RMS "
                                   f"{reg.rms_mm:.2f} mm (over --max-fit-mm {max_fit_mm:g}): other meshes, other "
                                   "markers, the object not at articulation 0, or a wrong --offset-mm")
        if np.isfinite(reg.ambiguous_mm):
            warnings.warn(f"{capture}: the markers fit the meshes nearly as well in another pose {reg.ambiguous_mm:.0f} mm "
                          "away (a symmetric mesh, or too few markers across its faces): check object.json")
        R, t, how = reg.R, reg.t, "the meshes' (registered)"
    else:
        R, t = base_frame(pose[: len(base)])
        how = f"the base markers' (origin at their mean, x towards {base[0]})"
    can = pose @ R.T + t
    obj = ArticulatedObject(
        name=name or folder.resolve().name,
        meshes={part: loaded.get(part, trimesh.Trimesh()) for part in (["base", "moving"] if moving else ["base"])},
        marker_labels=tuple(labels), marker_parts=tuple(marker_parts), marker_positions=can,
        mesh_files={part: Path(p).name for part, p in zip(parts, meshes)})
    for part in obj.meshes:
        check_part_markers(obj, part, f"{capture}: --{part}")
    warn_symmetries(obj, capture)
    written = save_object(obj, folder, mesh_sources=dict(zip(parts, meshes)))
    return {"object": obj, "row": row, "rows": min(len(x), row + HALF_WINDOW + 1) - max(0, row - HALF_WINDOW),
            "first_frame": stream.first_frame, "frame": how, "registration": reg, "written": written}


def warn_symmetries(obj, where) -> list[dict]:
    """A warning per part whose markers a rigid motion maps onto each other within 3 mm (a symmetric layout):
    a raw capture's trajectories cannot be labelled by their geometry there (`articap label` leaves them out)."""
    from articap.solvers.label_rigid import layout_symmetries

    found = []
    for part in obj.meshes:
        labels = obj.labels_of(part)
        if len(labels) < 3:
            continue
        for sym in layout_symmetries(obj.marker_positions[obj.part_mask(part)], labels):
            pairs = ", ".join(f"{a}<->{b}" for a, b in sym["swaps"])
            warnings.warn(f"{where}: the {part} markers are symmetric ({pairs} within {sym['max_mm']:.1f} mm): "
                          f"labelling cannot tell them apart by geometry; move one of them 1-2 cm (or add one off the "
                          "symmetry) and run new-object again")
            found.append(sym)
    return found
