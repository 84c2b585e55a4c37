"""The project's own files, read (validated) and written (atomically) in one place:

  objects/<name>/object.json (+ the part meshes)  <-> articap.solvers.objects.ArticulatedObject
  objects/<name>/calib.json                        <-> articap.calib.axis.AxisCalibration
  subjects/<id>/subject.json                       <-> articap.pipelines.files.subject.Subject

Solvers and calibration receive the dataclasses and arrays; nothing below pipelines/ opens these files.
Errors are ArticapErrors naming the file (and, where it applies, the marker label).

object.json, exactly:
  {"name": "box", "parts": {"base": "bottom.obj", "moving": "top.obj"},
   "markers": {"box_b1": {"part": "base", "position": [x, y, z]}, ...},      # optional
   "axis": {"point": [x, y, z], "direction": [x, y, z]}}                     # optional
mesh paths relative to the folder, positions in metres (marker centres), canonical frame = articulation 0.
A part's mesh may be null: a pose-only object (`articap new-object` without --mesh) is solved and calibrated
from its markers; what needs a surface (vertices, contact, --truth) says so (require_meshes).
"markers" may be left out (or empty) for an object that is only posed from files (ARCTIC's); such an object
cannot be solved or calibrated from a capture. "axis" declares the rotation axis of an object known by
construction (ARCTIC's meshes: point (0, 0, 0), direction (0, 0, -1)); calib.json, when present, wins.
An object with only a `base` part is rigid. Its marker entries are parsed by the marker layout's own
parser (articap.capture.layout.object_markers), so `load_layout` reads them the same way.

subject.json (stage I adds shape, marker_offsets, fit_model, fit_layout):
    {"model": "open"  |  {"left": "MANO_LEFT.pkl", "right": "MANO_RIGHT.pkl"},   # relative to the folder or absolute
     "markers": {"<label>": {"side": "left"|"right", "vertex": <int>, "offset": <metres>}, ...}
        or "layout": "<MoSh++/SOMA or articap layout json>",                     # relative to the folder or absolute
     "shape": {"left": [10 floats], "right": [10 floats]},                        # after stage I
     "marker_offsets": {"<label>": [dx, dy, dz], ...},                            # after stage I, metres, rest frame
     "fit_model": {"left": "open", "right": "mano:MANO_RIGHT.pkl"},              # after stage I: the model it fits
     "fit_layout": {"left": "<digest>", ...},                                     # after stage I: the layout it fits
     "fix_left_shapedirs": true | false}                                          # optional, see below
"fix_left_shapedirs" decides the MANO left-hand shapedirs fix (articap.solvers.model_files) for the subject's
runs; left out, it is decided by comparing the left model with the right one (else applied with a warning).

calib.json is AxisCalibration.to_dict's output (axis, ARCTIC transform, the calibration's report).

A key written twice in one JSON object of object.json or subject.json is an error
(articap.capture.layout.unique_keys): plain JSON would keep the last one silently.
"""
from __future__ import annotations

import json
import math
import struct
import warnings
from pathlib import Path

import numpy as np

from articap.capture.formats.atomic import atomic_paths, write_text
from articap.capture.layout import SIDES, DuplicateKeyError, object_markers, object_parts, unique_keys
from articap.errors import CalibrationError, LayoutError
from articap.pipelines.files.subject import Subject
from articap.solvers.objects import ArticulatedObject, check_part_markers

OBJECT_NAME = "object.json"
CALIB_NAME = "calib.json"
SUBJECT_NAME = "subject.json"

#: what trimesh.load raises for a damaged mesh file: fuzzed OBJ, STL, PLY, GLB and OFF files (trimesh 5.2)
#: raise ValueError (UnicodeDecodeError, JSONDecodeError), KeyError, IndexError, TypeError,
#: NotImplementedError and UnboundLocalError (its PLY reader on a cut header); EOFError, struct.error
#: and OSError for truncated binaries and missing referenced files. ImportError (an optional trimesh
#: dependency for that format) is reported apart.
MESH_ERRORS = (ValueError, LookupError, TypeError, RuntimeError, NameError, EOFError, OSError, struct.error)


def _read_json(path: Path, error, *, missing: str, what: str | None, duplicate=None):
    """The JSON in `path`, or `error(message)` naming it.

    missing : message when the file does not exist ; what : 'cannot read <what>' for other OSErrors
        (None: they propagate) ; duplicate : keys -> message, to refuse a key repeated in one object
    """
    try:
        return json.loads(path.read_text(), object_pairs_hook=None if duplicate is None else unique_keys)
    except DuplicateKeyError as e:
        raise error(f"{path}: {duplicate(e.keys)}") from None
    except FileNotFoundError:
        raise error(f"{path}: {missing}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error(f"{path}: not valid JSON ({e})") from None
    except OSError as e:  # a directory named like the file, a file given as the folder, no permission
        if what is None:
            raise
        raise error(f"{path}: cannot read {what} ({e.strerror or e})") from None


# -- object.json ---------------------------------------------------------------------------------

def load_object(folder: str | Path, *, meshes: bool = True) -> ArticulatedObject:
    """Read `folder/object.json` and its meshes; errors name the file and what is wrong.

    meshes=False: object.json alone (parts, axis, markers; each mesh file must exist but is not parsed, its
    part maps to None, and the markers are not checked against the meshes), without importing trimesh:
    enough to tell whether calib.json is current or which files to hash, not to solve or draw."""
    if meshes:
        import trimesh

    folder = Path(folder)
    path = folder / OBJECT_NAME
    spec = _read_json(path, LayoutError, missing=f"no object description (expected object.json in {folder})",
                      what="the object description",
                      duplicate=lambda keys: f"duplicate keys {sorted(keys)} (each marker label must appear once)")
    if not isinstance(spec, dict) or not isinstance(spec.get("parts"), dict) or not isinstance(spec.get("markers", {}), dict):
        raise LayoutError(f"{path}: expected keys 'parts' and (optionally) 'markers' (objects)")
    parts = object_parts(spec["parts"], path)
    axis = _declared_axis(spec, path)
    if axis is not None and "moving" not in parts:
        raise LayoutError(f"{path}: declares an 'axis' but has no moving part")
    part_meshes = {}
    for part, fname in parts.items():
        if fname is None:   # no mesh: the part can be posed from its markers, not drawn or touched
            part_meshes[part] = trimesh.Trimesh() if meshes else None
            continue
        if not isinstance(fname, str) or not fname.strip():
            raise LayoutError(f"{path}: part {part} must name its mesh file (a path relative to {folder}) or be "
                              f"null (no mesh: pose only), got {fname!r}")
        mesh_path = folder / fname
        if not mesh_path.is_file():
            what = "is not a file" if mesh_path.exists() else "does not exist"
            raise LayoutError(f"{mesh_path}: the {part} mesh file named in {path.name} {what}")
        if not meshes:
            part_meshes[part] = None
            continue
        try:
            mesh = trimesh.load(mesh_path, force="mesh", process=False)
        except ImportError:  # trimesh guesses a binary file's text encoding with an optional package
            raise LayoutError(f"{mesh_path}: cannot load the {part} mesh (not a mesh file trimesh can read)") from None
        except MESH_ERRORS as e:
            raise LayoutError(f"{mesh_path}: cannot load the {part} mesh ({e})") from None
        if len(mesh.vertices) == 0:
            raise LayoutError(f"{mesh_path}: the {part} mesh is empty")
        if not mesh.is_watertight:
            warnings.warn(f"{mesh_path}: the {part} mesh is not watertight; contact labels may be wrong")
        part_meshes[part] = mesh
    markers = object_markers(spec.get("markers") or {}, parts, path)
    obj = ArticulatedObject(
        name=str(spec.get("name", folder.name)),
        meshes=part_meshes,
        marker_labels=tuple(label for label, _, _ in markers),
        marker_parts=tuple(part for _, part, _ in markers),
        marker_positions=np.array([pos for _, _, pos in markers]).reshape(-1, 3),
        mesh_files={k: None if v is None else str(v) for k, v in parts.items()},
        axis=axis,
    )
    if markers and meshes:   # an object without markers can be posed from files (ARCTIC's), not solved from a capture
        for part in parts:
            check_part_markers(obj, part, path)
    return obj


def _declared_axis(spec: dict, path: Path):
    """object.json's optional "axis": {"point": [3], "direction": [3]} (canonical frame, metres) ->
    (point, unit direction) or None."""
    if "axis" not in spec:
        return None
    from articap.calib.axis import axis_line

    a = spec["axis"]
    if not isinstance(a, dict) or "point" not in a or "direction" not in a:
        raise LayoutError(f"{path}: 'axis' must be {{\"point\": [x, y, z], \"direction\": [x, y, z]}} (metres)")
    return axis_line(a["point"], a["direction"], where=str(path), error=LayoutError)


def require_markers(obj: ArticulatedObject, folder, what: str = "solved from a capture") -> None:
    """An object.json without markers describes meshes to pose from files only: say so in one line."""
    if not obj.has_markers:
        raise LayoutError(f"{Path(folder) / OBJECT_NAME}: object {obj.name} has no markers, so it cannot be {what} "
                          "(it can be posed from files, e.g. `articap import-arctic`); add its \"markers\"")


def meshless_parts(obj: ArticulatedObject) -> list[str]:
    """The parts of obj without a mesh (object.json "parts": {"moving": null}): posed, never drawn."""
    return [part for part, mesh in obj.meshes.items() if len(mesh.faces) == 0]


def require_meshes(obj: ArticulatedObject, what: str, folder=None) -> None:
    """A LayoutError naming the object.json when a part has no mesh and `what` (an output) needs one."""
    missing = meshless_parts(obj)
    if missing:
        where = f"{Path(folder) / OBJECT_NAME}: " if folder is not None else ""
        raise LayoutError(f"{where}object {obj.name} has no mesh for part {', '.join(missing)}; {what} needs the "
                          "part meshes (name them in \"parts\"; a pose-only solve does not)")


def save_object(obj: ArticulatedObject, folder: str | Path, *, mesh_sources: dict | None = None) -> Path:
    """Write the meshes and object.json into `folder`, all or none (atomic); returns the json path.
    A part without a mesh (meshless_parts) is written as "parts": {part: null}.
    mesh_sources : {part: path} mesh files copied byte for byte (a scan keeps its own file) instead of exported."""
    import shutil

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sources = mesh_sources or {}
    files = {part: None if part in meshless_parts(obj) else (obj.mesh_files.get(part) or f"{part}.obj")
             for part in obj.meshes}
    spec = {"name": obj.name, "parts": files}
    if obj.has_markers:
        spec["markers"] = {
            lab: {"part": part, "position": [float(x) for x in pos]}
            for lab, part, pos in zip(obj.marker_labels, obj.marker_parts, obj.marker_positions)
        }
    if obj.axis is not None:
        spec["axis"] = {"point": [float(x) for x in obj.axis[0]], "direction": [float(x) for x in obj.axis[1]]}
    meshes = {part: folder / fname for part, fname in files.items() if fname is not None}
    path = folder / OBJECT_NAME
    with atomic_paths(*meshes.values(), path) as tmps:
        for (part, target), tmp in zip(meshes.items(), tmps):
            if part in sources:
                shutil.copyfile(sources[part], tmp)
            else:
                obj.meshes[part].export(tmp, file_type=target.suffix.lstrip(".") or "obj")
        tmps[-1].write_text(json.dumps(spec, indent=2) + "\n")
    return path


# -- calib.json ----------------------------------------------------------------------------------

def save_calibration(object_dir, calibration) -> Path:
    """Write OBJECT_DIR/calib.json (an AxisCalibration's to_dict) atomically; returns its path."""
    path = Path(object_dir) / CALIB_NAME
    write_text(path, json.dumps(calibration.to_dict(), indent=2) + "\n")
    return path


def load_calibration(object_dir, obj: ArticulatedObject | None = None):
    """Read OBJECT_DIR/calib.json -> AxisCalibration, or None for a rigid object (a calib.json there is ignored).

    Without calib.json, the axis object.json declares (`declared_calibration`) stands in."""
    from articap.calib.axis import AxisCalibration

    path = Path(object_dir) / CALIB_NAME
    if obj is not None and obj.is_rigid:
        return None
    if not path.exists():
        axis = obj.axis if obj is not None else _declared_axis_of(object_dir)
        if axis is not None:
            return declared_calibration(*axis)
    spec = _read_json(path, CalibrationError, what="the calibration",
                      missing=("no axis calibration for this articulated object; "
                               f"run `articap calibrate {object_dir} CALIBRATION_CAPTURE` first"))
    if not isinstance(spec, dict):
        raise CalibrationError(f"{path}: expected a JSON object")
    cal = AxisCalibration.from_dict(spec, where=str(path))
    if obj is not None and cal.moving_rest:
        # a calib.json copied from another object, or an object.json edited since: its axis is meaningless here
        ours = set(obj.labels_of("moving"))
        if not ours & set(cal.moving_rest):
            raise CalibrationError(f"{path}: calibrated for moving markers {sorted(cal.moving_rest)}, but object "
                                   f"{obj.name} has {sorted(ours)}; recalibrate with `articap calibrate {object_dir} "
                                   f"CALIBRATION_CAPTURE`")
    stale = cal.stale_markers(obj) if obj is not None else None
    if stale:
        raise CalibrationError(f"{path}: stale, object.json changed since this calibration ({', '.join(stale[:4])}"
                               f"{', ...' if len(stale) > 4 else ''}); run `articap calibrate {object_dir} "
                               "CALIBRATION_CAPTURE` again")
    return cal


def declared_calibration(point, direction):
    """An AxisCalibration for an axis known by construction (object.json "axis"): no report, no moving_rest;
    its ARCTIC transform is the identity for ARCTIC's own meshes (point 0, direction -z), so their poses go
    out and come back unchanged."""
    from articap.calib.axis import AxisCalibration

    d = np.asarray(direction, dtype=np.float64)
    return AxisCalibration(axis_point=np.asarray(point, dtype=np.float64), axis_direction=d / np.linalg.norm(d),
                           rms_mm=float("nan"), range_deg=float("nan"), angles=np.zeros(0), marker_circle_rms_mm={},
                           marker_rms_mm={}, marker_radius_mm={}, frames_used=np.zeros(0, bool),
                           rest="object.json axis", iterations=0)


def _declared_axis_of(object_dir):
    path = Path(object_dir) / OBJECT_NAME
    if not path.is_file():
        return None
    spec = _read_json(path, LayoutError, missing="", what="the object description")
    return _declared_axis(spec, path) if isinstance(spec, dict) else None


# -- subject.json --------------------------------------------------------------------------------

def subject_file(path: str | Path) -> Path:
    """The subject.json of a subject folder (or the file itself)."""
    path = Path(path)
    return path / SUBJECT_NAME if path.is_dir() or path.suffix != ".json" else path


def _resolve(folder: Path, p) -> str:
    q = Path(str(p)).expanduser()
    return str(q if q.is_absolute() else folder / q)


def _subject_model(spec: dict, folder: Path, src: str):
    """subject.json's "model" ("open" by default), MANO paths resolved against the subject folder."""
    model = spec.get("model", "open")
    if isinstance(model, str):
        if model != "open":
            raise LayoutError(f"{src}: model must be \"open\" or {{\"left\": <file>, \"right\": <file>}}, got {model!r}")
    elif isinstance(model, dict):
        bad = sorted(set(model) - set(SIDES))
        if bad or not model:
            raise LayoutError(f"{src}: model must map 'left'/'right' to MANO files, got keys {sorted(model)}")
        for s, p in model.items():
            if not isinstance(p, str) or not p.strip():
                raise LayoutError(f"{src}: model of the {s} hand must be a file path (a string), got {p!r}")
        model = {s: "open" if p.strip().lower() == "open" else _resolve(folder, p) for s, p in model.items()}
    else:
        raise LayoutError(f"{src}: model must be \"open\" or {{\"left\": <file>, \"right\": <file>}}")
    return model


def _read_subject_spec(path) -> tuple[Path, dict]:
    f = subject_file(path)
    spec = _read_json(f, LayoutError, what=None,
                      missing=('no subject.json (a subject folder needs one: '
                               '{"model": "open", "markers": {...}} or "layout": "<file>")'),
                      duplicate=lambda keys: f"key {keys[0]!r} appears twice in one object (JSON keeps only the last)")
    if not isinstance(spec, dict):
        raise LayoutError(f"{f}: expected a JSON object at the top")
    return f, spec


def read_subject_model(path: str | Path):
    """Only the hand model of a subject ("open" or {side: MANO path}): posing a subject's solved hands
    (imported ARCTIC sequences) needs no marker layout, so subject.json may have none for that use."""
    f, spec = _read_subject_spec(path)
    return _subject_model(spec, f.parent, str(f))


def read_subject_left_fix(path: str | Path) -> bool | None:
    """Only subject.json's "fix_left_shapedirs" (True / False, None when absent), as read_subject_model."""
    f, spec = _read_subject_spec(path)
    return _left_fix(spec, str(f))


def _left_fix(spec: dict, src: str) -> bool | None:
    """subject.json's optional "fix_left_shapedirs": true | false."""
    v = spec.get("fix_left_shapedirs")
    if "fix_left_shapedirs" in spec and not isinstance(v, bool):
        raise LayoutError(f"{src}: \"fix_left_shapedirs\" must be true (negate the left MANO model's shapedirs x "
                          f"rows) or false (keep them); leave it out to decide by the right model, got {v!r}")
    return v


def read_subject(path: str | Path, *, hands_optional: bool = False) -> Subject:
    """Read and validate subjects/<id>/subject.json (path: the folder or the file). hands_optional: a layout
    without hand markers (a subject captured for the object, or the body, alone) is a Subject with none, not
    an error (a dataset's object-only sequences)."""
    from articap.capture.layout import layout_from_dict, load_layout

    f, spec = _read_subject_spec(path)
    src = str(f)
    folder = f.parent
    model = _subject_model(spec, folder, src)

    if "markers" in spec and "layout" in spec:
        raise LayoutError(f"{src}: give either 'markers' or 'layout', not both")
    layout_model = None
    if "markers" in spec:
        lay = layout_from_dict({"model": model, "markers": spec["markers"]}, source=src)
    elif "layout" in spec:
        lay = load_layout(_resolve(folder, spec["layout"]))
        if lay.meta.get("format") == "moshpp":
            layout_model = str(lay.meta.get("surface_model") or "smplx")
    else:
        raise LayoutError(f"{src}: no 'markers' and no 'layout'")
    markers = {}
    for e in lay.entries:
        if not e.entity.startswith("hand:"):
            continue  # objects / body markers in a shared layout are not the hands'
        markers[e.label] = {"side": e.entity.split(":", 1)[1], "vertex": int(e.vertex), "offset": float(e.offset)}
    if not markers and not hands_optional:
        raise LayoutError(f"{src}: the layout has no hand markers")
    if isinstance(model, dict):
        missing = sorted({m["side"] for m in markers.values()} - set(model))
        if missing:
            raise LayoutError(f"{src}: markers on the {missing[0]} hand but no {missing[0]} model file")

    shape = {}
    for side, beta in (spec.get("shape") or {}).items():
        if side not in SIDES:
            raise LayoutError(f"{src}: shape has side {side!r}, expected left or right")
        arr = _numbers(beta)
        if arr is None or arr.ndim != 1 or not np.isfinite(arr).all():
            raise LayoutError(f"{src}: shape of the {side} hand must be a list of finite numbers")
        shape[side] = arr
    offsets = {}
    for lab, v in (spec.get("marker_offsets") or {}).items():
        if lab not in markers:
            raise LayoutError(f"{src}: marker_offsets has marker {lab}, which is not in the layout")
        arr = _numbers(v)
        if arr is None or arr.shape != (3,) or not np.isfinite(arr).all():
            raise LayoutError(f"{src}: marker_offsets of marker {lab} must be 3 finite numbers (metres)")
        offsets[lab] = arr
    fit_model = spec.get("fit_model") or {}
    if not isinstance(fit_model, dict) or not all(s in SIDES and isinstance(v, str) for s, v in fit_model.items()):
        raise LayoutError(f"{src}: fit_model must map left/right to model names, got {fit_model!r}")
    fit_layout = spec.get("fit_layout") or {}
    if not isinstance(fit_layout, dict) or not all(s in SIDES and isinstance(v, str) for s, v in fit_layout.items()):
        raise LayoutError(f"{src}: fit_layout must map left/right to layout digests, got {fit_layout!r}")
    return Subject(f, model, markers, shape, offsets, spec, dict(fit_model), layout_model, dict(fit_layout),
                   _left_fix(spec, src), _body(spec, folder, src))


def _body(spec: dict, folder: Path, src: str):
    """subject.json's optional "body" entry -> BodySpec (None when absent); each bad value one line."""
    from articap.pipelines.files.subject import BodySpec

    b = spec.get("body")
    if b is None:
        return None
    if not isinstance(b, dict):
        raise LayoutError(f"{src}: \"body\" must be an object {{\"model\": \"open\", \"markers\": {{...}}}}")
    unknown = sorted(set(b) - {"model", "layout", "markers", "shape", "marker_offsets", "fit_model", "fit_layout"})
    if unknown:
        raise LayoutError(f"{src}: body has unknown key {unknown[0]!r}")
    model = b.get("model", "open")
    if not isinstance(model, str) or not model.strip():
        raise LayoutError(f"{src}: body model must be \"open\" or the path of a SMPL-X .npz, got {model!r}")
    model = "open" if model.strip().lower() == "open" else _resolve(folder, model)
    markers = {}
    raw = b.get("markers", {} if "layout" in b else None)
    if "layout" in b:   # a layout shipped for the open body; "markers" add to it or move its markers
        from articap.solvers.body_landmarks import open_layout

        if model != "open":
            raise LayoutError(f"{src}: body layout {b['layout']!r} is placed on the open body; with model {model!r} "
                              "give the markers' vertex ids as body \"markers\"")
        try:
            markers.update(open_layout(b["layout"]))
        except LayoutError as e:
            raise LayoutError(f"{src}: {e}") from None
    if not isinstance(raw, dict) or not (raw or markers):
        raise LayoutError(f"{src}: body markers must be an object {{label: {{\"vertex\": id, \"offset\": metres}}}}")
    for lab, m in raw.items():
        v, off = (m.get("vertex"), m.get("offset", 0.0)) if isinstance(m, dict) else (None, None)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0 or not isinstance(off, (int, float)) \
                or not math.isfinite(off):
            raise LayoutError(f"{src}: body marker {lab} needs a vertex id (an integer >= 0) and an offset in metres")
        markers[lab] = {"vertex": int(v), "offset": float(off)}
    shape = None
    if "shape" in b:
        shape = _numbers(b["shape"])
        if shape is None or shape.ndim != 1 or not np.isfinite(shape).all():
            raise LayoutError(f"{src}: body shape must be a list of finite numbers")
    offsets = {}
    for lab, v in (b.get("marker_offsets") or {}).items():
        arr = _numbers(v)
        if lab not in markers or arr is None or arr.shape != (3,) or not np.isfinite(arr).all():
            raise LayoutError(f"{src}: body marker_offsets of {lab} must be 3 finite numbers (metres) of a body marker")
        offsets[lab] = arr
    fm, fl = b.get("fit_model"), b.get("fit_layout")
    if not all(x is None or isinstance(x, str) for x in (fm, fl)):
        raise LayoutError(f"{src}: body fit_model and fit_layout must be strings")
    return BodySpec(model, markers, shape, offsets, fm, fl)


def _numbers(v):
    """A JSON list of numbers as a float array, or None."""
    if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return None
    return np.asarray(v, dtype=float)


def subject_json(subject: Subject) -> dict:
    """The JSON object to write: the original keys ("model", "markers"/"layout", others) kept as read,
    "shape" and "marker_offsets" replaced by the subject's."""
    out = dict(subject.raw)
    if not out:
        out["model"] = subject.model if isinstance(subject.model, str) else dict(subject.model)
        out["markers"] = subject.markers
    if subject.shape:
        out["shape"] = {s: [float(x) for x in subject.shape[s]] for s in SIDES if s in subject.shape}
    for key, value in (("fit_model", subject.fit_model), ("fit_layout", subject.fit_layout)):
        if value:
            out[key] = {s: value[s] for s in SIDES if s in value}
        else:
            out.pop(key, None)
    if subject.offsets:
        out["marker_offsets"] = {lab: [float(x) for x in subject.offsets[lab]] for lab in subject.markers
                                 if lab in subject.offsets}
    if subject.body is not None and subject.body.shape is not None:
        b = subject.body
        out["body"] = {**out.get("body", {}), "shape": [float(x) for x in b.shape],
                       "marker_offsets": {lab: [float(x) for x in b.offsets[lab]] for lab in b.markers
                                          if lab in b.offsets},
                       "fit_model": b.fit_model, "fit_layout": b.fit_layout}
    return out


def write_subject(subject: Subject, path: str | Path | None = None) -> Path:
    """Write subject.json atomically (to subject.path unless path is given); returns the path."""
    f = subject_file(path) if path is not None else subject.path
    try:
        write_text(f, json.dumps(subject_json(subject), indent=1) + "\n")
    except OSError as e:  # read-only folder, disk full: the old file is untouched (atomic write)
        raise LayoutError(f"{f}: cannot write ({e.strerror or e})") from None
    return f


def new_subject(folder: str | Path, markers: dict, model="open") -> Subject:
    """A subject for `folder` (not yet written) with an inline marker layout
    {label: {"side", "vertex", "offset" (metres)}}."""
    f = subject_file(folder)
    raw = {"model": model, "markers": {lab: {"side": m["side"], "vertex": int(m["vertex"]), "offset": float(m["offset"])}
                                       for lab, m in markers.items()}}
    return Subject(f, model, {lab: dict(v) for lab, v in raw["markers"].items()}, raw=raw)
