"""subjects/<id>/subject.json: the subject's hand model, marker layout and (after stage I) fitted shape
and marker offsets. Reading validates; writing is atomic.

Shape of the file (the issue's, plus what stage I adds):

    {"model": "open"  |  {"left": "MANO_LEFT.pkl", "right": "MANO_RIGHT.pkl"},   # relative to the folder or absolute
     "markers": {"<label>": {"side": "left"|"right", "vertex": <int>, "offset": <metres>}, ...}
        or "layout": "<MoSh++/SOMA or articap layout json>",                     # relative to the folder or absolute
     "shape": {"left": [10 floats], "right": [10 floats]},                        # after stage I
     "marker_offsets": {"<label>": [dx, dy, dz], ...},                            # after stage I, metres, rest frame
     "fit_model": {"left": "open", "right": "mano:MANO_RIGHT.pkl"},              # after stage I: the model it fits
     "fit_layout": {"left": "<digest>", ...}}                                     # after stage I: the layout it fits

Errors are LayoutError naming the file and, where it applies, the label.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from articap.capture.formats.atomic import write_text
from articap.capture.layout import SIDES
from articap.errors import LayoutError


@dataclass(frozen=True)
class Subject:
    """A parsed subject.json.

    path    : Path of the subject.json
    model   : "open" or {side: absolute path str or "open"}
    markers : {label: {"side", "vertex", "offset"}} (resolved from "layout" when given that way)
    shape   : {side: (S,) float array}, empty before stage I
    offsets : {label: (3,) float array} fitted rest-frame offsets, metres, empty before stage I
    fit_model : {side: model name (LBSModel.name)} the stage I fit belongs to; a side missing here
              (files written before it was recorded) was fitted with the subject's own model
    raw     : the JSON object as read (kept so that writing preserves "layout" and unknown keys)
    fit_layout : {side: layout_digest(side)} at stage I; a side missing here is not checked
    layout_model : the surface model a MoSh++ / SOMA "layout" file's vertex ids index ("mano", "smplx"),
              None for articap's own layouts
    """

    path: Path
    model: object
    markers: dict
    shape: dict = field(default_factory=dict)
    offsets: dict = field(default_factory=dict)
    raw: dict = field(default_factory=dict)
    fit_model: dict = field(default_factory=dict)
    layout_model: str | None = None
    fit_layout: dict = field(default_factory=dict)

    @property
    def folder(self) -> Path:
        return self.path.parent

    def has_fit(self, side: str) -> bool:
        return side in self.shape

    def fitted(self) -> dict:
        """{side: {"shape", "offsets"}} for articap.solvers.hand_fit.fit_hands."""
        out = {}
        for side in SIDES:
            if side in self.shape:
                labs = [lab for lab, m in self.markers.items() if m["side"] == side]
                out[side] = {"shape": self.shape[side], "offsets": {lab: self.offsets[lab] for lab in labs if lab in self.offsets}}
        return out

    def with_fit(self, side: str, shape: np.ndarray, offsets: dict, model_name: str | None = None) -> "Subject":
        """A copy with one side's stage I result (shape (S,), {label: (3,)} offsets) for model `model_name`."""
        sh = dict(self.shape)
        sh[side] = np.asarray(shape, float).copy()
        off = dict(self.offsets)
        off.update({lab: np.asarray(v, float).copy() for lab, v in offsets.items()})
        fm = dict(self.fit_model)
        if model_name is not None:
            fm[side] = str(model_name)
        else:
            fm.pop(side, None)
        fl = dict(self.fit_layout)
        fl[side] = self.layout_digest(side)
        return replace(self, shape=sh, offsets=off, fit_model=fm, fit_layout=fl)

    def layout_digest(self, side: str) -> str:
        """A short hash of one hand's markers (label, vertex, offset): a stage I fit is stale when it changes."""
        import hashlib

        rows = sorted((lab, int(m["vertex"]), round(float(m["offset"]), 9)) for lab, m in self.markers.items()
                      if m["side"] == side)
        return hashlib.sha1(json.dumps(rows).encode()).hexdigest()[:16]


def subject_file(path: str | Path) -> Path:
    """The subject.json of a subject folder (or the file itself)."""
    path = Path(path)
    return path / "subject.json" if path.is_dir() or path.suffix != ".json" else path


def _resolve(folder: Path, p) -> str:
    q = Path(str(p)).expanduser()
    return str(q if q.is_absolute() else folder / q)


def read_subject(path: str | Path) -> Subject:
    """Read and validate subjects/<id>/subject.json (path: the folder or the file)."""
    from articap.capture.layout import layout_from_dict, load_layout

    f = subject_file(path)
    src = str(f)
    try:
        spec = json.loads(f.read_text(), object_pairs_hook=_unique_keys)
    except _DuplicateKey as e:
        raise LayoutError(f"{src}: key {e.args[0]!r} appears twice in one object (JSON keeps only the last)") from None
    except FileNotFoundError:
        raise LayoutError(f"{src}: no subject.json (a subject folder needs one: "
                          '{"model": "open", "markers": {...}} or "layout": "<file>")') from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LayoutError(f"{src}: not valid JSON ({e})") from None
    if not isinstance(spec, dict):
        raise LayoutError(f"{src}: expected a JSON object at the top")
    folder = f.parent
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
    if not markers:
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
    return Subject(f, model, markers, shape, offsets, spec, dict(fit_model), layout_model, dict(fit_layout))


class _DuplicateKey(Exception):
    pass


def _unique_keys(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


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
    """A subject for `folder` (not yet written) with an inline marker layout."""
    f = subject_file(folder)
    raw = {"model": model, "markers": {lab: {"side": m["side"], "vertex": int(m["vertex"]), "offset": float(m["offset"])}
                                       for lab, m in markers.items()}}
    return Subject(f, model, {lab: dict(v) for lab, v in raw["markers"].items()}, raw=raw)
