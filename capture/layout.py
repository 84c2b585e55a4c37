"""Marker layouts: which entity (object part, hand, body) each marker label belongs to, and where on it.

A `Layout` is a tuple of `LayoutEntry`, one per label.  Entities are strings:

  ``object:<name>``  a marker on an articulated object; `part` is ``base`` or ``moving`` and `position`
                     is its centre in the object's canonical frame (metres, articulation 0)
  ``hand:left``, ``hand:right``, ``body``
                     a marker on a body/hand model; `vertex` is the model vertex id it sits over and
                     `offset` its distance from the skin along the vertex normal (metres)

`load_layout(path)` reads any of four JSON shapes, recognised by their keys:

  (a) articap's own layout::

        {"markers": {"box_b1": {"entity": "object:box", "part": "base", "position": [x, y, z]},
                     "R_idx3": {"entity": "hand:right", "vertex": 123, "offset": 0.0095}, ...}}

      (`offset` is required: hand markers are ~2 mm off the skin, body markers ~9.5 mm, no default fits both)
  (b) an object.json (see pipelines/project_files.py): ``{"name", "parts", "markers": {label: {"part", "position"}}}``
      -> entity ``object:<name>`` (name defaults to the folder's name); the marker entries are parsed by
      `object_markers`, the same function the object.json reader uses
  (c) a subject.json: ``{"model": ..., "markers": {label: {"side": "left"|"right", "vertex", "offset"}}}``
      -> entity ``hand:<side>``
  (d) a MoSh++ / SOMA marker layout, as those tools write it::

        {"surface_model_type": "smplx",              # optional; MoSh++ assumes smplx when absent
         "markersets": [{"type": "body", "distance_from_skin": 0.0095, "marker_radius": 0.0095,
                         "indices": {"C7": 3832, ...}}, ...]}

      Mapping to entities (MoSh++ itself only tells marker sets apart by substrings of `type`:
      "finger" sets drive the finger pose, "face" sets the expression):
        * surface_model_type ``mano*``: every set is on one hand, ``hand:left`` or ``hand:right``; the side
          comes from a ``left``/``right`` word in the set's `type` (``finger_left``, ``hand_right``...) or,
          failing that, from ``load_layout(path, side=...)``.
        * any body model (smpl, smplh, smplx...): every set, ``finger`` and ``face`` ones included, is on
          ``body``, because its vertex ids index the body model's mesh, not a MANO hand; the set's `type`
          is kept as `LayoutEntry.kind` so a fitter can pick the finger markers
          (``layout.labels_for("body", kind="finger")``).
      `distance_from_skin` becomes each marker's `offset` (MOSHPP_SKIN_DISTANCE, 0.0095 m, when absent: MoSh++'s own default).

Capture labels are matched to layout labels exactly, or else by the part after the last ``:`` (Vicon
writes ``Subject:Label``) when that is unambiguous.
"""
from __future__ import annotations

import json
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from articap.capture.stream import label_twins
from articap.errors import LayoutError

#: the parts of an articulated object, the sides of the hands: the one definition of each
PARTS = ("base", "moving")
SIDES = ("left", "right")
HAND_ENTITIES = tuple(f"hand:{s}" for s in SIDES)
MOSHPP_SKIN_DISTANCE = 0.0095  # metres; MoSh++'s default distance_from_skin (MoSh++ layouts only)
MARKER_RADIUS = 0.0015  # metres: the 3 mm markers of the simulated objects and the default hand layout


@dataclass(frozen=True, eq=False)
class LayoutEntry:
    """One marker of a layout.

    label    : str, the marker label as written in captures
    entity   : str, ``object:<name>`` | ``hand:left`` | ``hand:right`` | ``body``
    part     : str or None, ``base`` | ``moving`` for object markers, else None
    position : (3,) float64 metres in the object's canonical frame, or None for model markers
    vertex   : int or None, model vertex id for hand/body markers
    offset   : float or None, metres from the skin along the vertex normal, for hand/body markers
    kind     : str or None, the MoSh++ marker-set type (``body``, ``finger``, ``face``...) when known
    """

    label: str
    entity: str
    part: str | None = None
    position: np.ndarray | None = None
    vertex: int | None = None
    offset: float | None = None
    kind: str | None = None

    @property
    def is_object(self) -> bool:
        return self.entity.startswith("object:")


@dataclass(frozen=True, eq=False)
class LayoutMatch:
    """How a layout meets one capture.

    mapping : dict layout label -> capture label, for every layout label found in the capture
    unknown : tuple of capture labels the layout does not know (reported, not fatal)
    missing : tuple of layout labels absent from the capture, of entities that were not needed
    needed  : tuple of the entities that were required to be complete
    """

    mapping: dict
    unknown: tuple
    missing: tuple
    needed: tuple


@dataclass(frozen=True, eq=False)
class Layout:
    """A marker layout: entries in file order, unique labels.

    entries : tuple of LayoutEntry
    source  : str, where it came from (file path), used in error messages
    meta    : dict, e.g. {"format": "native" | "object" | "subject" | "moshpp", "surface_model": "smplx"}
    """

    entries: tuple
    source: str = "marker layout"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        entries = tuple(self.entries)
        seen = set()
        for e in entries:
            if not isinstance(e, LayoutEntry):
                raise LayoutError(f"{self.source}: layout entries must be LayoutEntry, got {type(e).__name__}")
            if e.label in seen:
                raise LayoutError(f"{self.source}: marker {e.label} appears more than once")
            seen.add(e.label)
            _check_entity(e.entity, self.source, e.label)
        object.__setattr__(self, "entries", entries)
        object.__setattr__(self, "meta", dict(self.meta))

    # -- queries ---------------------------------------------------------------
    @property
    def labels(self) -> tuple:
        return tuple(e.label for e in self.entries)

    def __len__(self) -> int:
        return len(self.entries)

    def entry(self, label: str) -> LayoutEntry:
        for e in self.entries:
            if e.label == label:
                return e
        raise LayoutError(f"{self.source}: no marker {label} in the layout")

    def entities(self) -> tuple:
        """Entities in order of first appearance, e.g. ('object:box', 'hand:right')."""
        return tuple(dict.fromkeys(e.entity for e in self.entries))

    def entries_for(self, entity: str, *, part: str | None = None, kind: str | None = None) -> tuple:
        """Entries of `entity`, optionally only those on `part` or whose MoSh++ set type contains `kind`."""
        if entity not in self.entities():
            raise LayoutError(f"{self.source}: no entity {entity!r} in the layout (it has {list(self.entities())})")
        return tuple(e for e in self.entries if e.entity == entity
                     and (part is None or e.part == part)
                     and (kind is None or (e.kind is not None and kind in e.kind)))

    def labels_for(self, entity: str, *, part: str | None = None, kind: str | None = None) -> tuple:
        """Labels of `entity` in layout order (see `entries_for` for the filters)."""
        return tuple(e.label for e in self.entries_for(entity, part=part, kind=kind))

    def positions(self, entity: str) -> np.ndarray:
        """(M, 3) float64 metres: canonical positions of an object's markers, in `labels_for` order."""
        es = self.entries_for(entity)
        if not es[0].is_object:
            raise LayoutError(f"{self.source}: {entity} markers have model vertices, not canonical positions")
        return np.array([e.position for e in es], dtype=np.float64).reshape(-1, 3)

    def vertices(self, entity: str) -> np.ndarray:
        """(M,) int64 model vertex ids of a hand/body entity's markers, in `labels_for` order."""
        es = self.entries_for(entity)
        if es[0].is_object:
            raise LayoutError(f"{self.source}: {entity} markers have canonical positions, not model vertices")
        return np.array([e.vertex for e in es], dtype=np.int64)

    def offsets(self, entity: str) -> np.ndarray:
        """(M,) float64 metres from the skin of a hand/body entity's markers, in `labels_for` order."""
        es = self.entries_for(entity)
        if es[0].is_object:
            raise LayoutError(f"{self.source}: {entity} markers have canonical positions, not skin offsets")
        return np.array([e.offset for e in es], dtype=np.float64)

    # -- against a capture -----------------------------------------------------
    def check(self, stream, needed: Iterable[str] | None = None, *, warn: bool = True) -> LayoutMatch:
        """Match this layout's labels to a MarkerStream's.

        needed : entities whose every marker must be in the capture (default: all of them); a missing
                 one raises LayoutError naming the labels.  Capture labels the layout does not know are
                 returned in `unknown` and, with `warn`, reported in one warning.
        """
        needed = self.entities() if needed is None else tuple(dict.fromkeys(needed))
        for ent in needed:
            self.entries_for(ent)  # unknown entity -> LayoutError
        where = stream.meta.get("source", "capture")
        mapping = {lab: stream.labels[i] for lab, i in match_labels(self.labels, stream.labels, where=where).items()}
        lacking = [e.label for e in self.entries if e.entity in needed and e.label not in mapping]
        if lacking:
            ents = sorted({self.entry(s).entity for s in lacking})
            raise LayoutError(f"{where}: the capture lacks markers {lacking} that {', '.join(ents)} "
                              f"need (layout {self.source})")
        used = set(mapping.values())
        unknown = tuple(s for s in stream.labels if s not in used)
        missing = tuple(s for s in self.labels if s not in mapping)
        if unknown and warn:
            warnings.warn(f"{where}: {len(unknown)} markers not in layout {self.source}: {list(unknown)}",
                          stacklevel=2)
        return LayoutMatch(mapping=mapping, unknown=unknown, missing=missing, needed=needed)

    def select(self, stream, entity: str):
        """The MarkerStream of `entity`'s markers, in layout order and renamed to the layout's labels."""
        match = self.check(stream, needed=[entity], warn=False)
        labels = self.labels_for(entity)
        sub = stream.select([match.mapping[s] for s in labels])
        return sub.replace(labels=labels)


def combine(layouts: Iterable[Layout]) -> Layout:
    """One layout from several (e.g. an object.json per object and a subject.json); labels must not repeat."""
    layouts = list(layouts)
    entries, owner = [], {}
    for lay in layouts:
        for e in lay.entries:
            if e.label in owner:
                raise LayoutError(f"marker {e.label} is in both {owner[e.label]} and {lay.source}")
            owner[e.label] = lay.source
            entries.append(e)
    return Layout(entries=tuple(entries), source=" + ".join(lay.source for lay in layouts),
                  meta={"format": "combined", "parts": [lay.meta for lay in layouts]})


# -- reading -------------------------------------------------------------------
def load_layout(path, *, side: str | None = None) -> Layout:
    """Read a marker layout JSON (articap, object.json, subject.json or MoSh++/SOMA; see the module doc).

    path : a .json file, or an object/subject folder holding object.json or subject.json

    side : "left" | "right", only for a MoSh++ MANO layout whose marker sets do not say which hand.
    Errors (LayoutError) name the file and the marker.
    """
    path = Path(path)
    if path.is_dir():  # an object or subject folder
        found = [path / n for n in ("object.json", "subject.json") if (path / n).is_file()]
        if len(found) != 1:
            raise LayoutError(f"{path}: a folder needs exactly one of object.json, subject.json to be a layout")
        path = found[0]
    src = str(path)
    try:
        spec = json.loads(path.read_text())
    except FileNotFoundError:
        raise LayoutError(f"{src}: no such layout file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LayoutError(f"{src}: not valid JSON ({e})") from None
    return layout_from_dict(spec, source=src, side=side, folder_name=path.parent.name)


def layout_from_dict(spec, *, source: str = "marker layout", side: str | None = None,
                     folder_name: str = "") -> Layout:
    """The parsing half of `load_layout`, for a dict already in memory."""
    if not isinstance(spec, dict):
        raise LayoutError(f"{source}: expected a JSON object at the top, got {type(spec).__name__}")
    if "markersets" in spec:
        return _from_moshpp(spec, source, side)
    markers = spec.get("markers")
    if not isinstance(markers, dict):
        raise LayoutError(f"{source}: expected 'markers' (an object label -> marker) or 'markersets' (MoSh++)")
    if "parts" in spec:
        return _from_object(spec, markers, source, folder_name)
    if "model" in spec or any(isinstance(m, dict) and "side" in m and "entity" not in m for m in markers.values()):
        return _from_subject(markers, source)
    return _from_native(markers, source)


def _from_native(markers: dict, src: str) -> Layout:
    entries = []
    for label, m in markers.items():
        label = _label(label, src)
        if not isinstance(m, dict):
            raise LayoutError(f"{src}: marker {label} must be an object with an 'entity'")
        if "entity" not in m:
            raise LayoutError(f"{src}: marker {label} has no 'entity' (object:<name>, hand:left, hand:right or body)")
        entity = m["entity"]
        _check_entity(entity, src, label)
        if entity.startswith("object:"):
            entries.append(LayoutEntry(label, entity, part=_part(m, src, label, PARTS),
                                       position=marker_position(m, src, label)))
        else:
            entries.append(LayoutEntry(label, entity, vertex=_vertex(m.get("vertex"), src, label),
                                       offset=_offset(m, "offset", src, f"marker {label}", required=True)))
    return Layout(tuple(entries), source=src, meta={"format": "native"})


def _from_object(spec: dict, markers: dict, src: str, folder_name: str) -> Layout:
    name = str(spec.get("name") or folder_name).strip()
    if not name:
        raise LayoutError(f"{src}: the object has no 'name'")
    parts = object_parts(spec["parts"], src)
    entries = tuple(LayoutEntry(label, f"object:{name}", part=part, position=pos)
                    for label, part, pos in object_markers(markers, parts, src))
    return Layout(entries, source=src, meta={"format": "object", "object": name})


def object_parts(parts, src) -> dict:
    """object.json's "parts" checked: a dict part -> mesh file with 'base' and optionally 'moving'."""
    if not isinstance(parts, dict) or "base" not in parts or set(parts) - set(PARTS):
        got = sorted(parts) if isinstance(parts, dict) else type(parts).__name__
        raise LayoutError(f"{src}: parts must be 'base' and optionally 'moving', got {got}")
    return parts


def object_markers(markers: dict, parts, src) -> list[tuple[str, str, np.ndarray]]:
    """object.json's "markers" {label: {"part", "position"}} -> [(label, part, position (3,) metres)] in
    file order; the one parser of object marker entries (`load_layout` and the object.json reader).

    parts : the object's parts (a marker must be on one of them). Errors (LayoutError) name src and the label.
    """
    out = []
    for label, m in markers.items():
        label = _label(label, src)
        if not isinstance(m, dict):
            raise LayoutError(f"{src}: marker {label} must be an object with 'part' and 'position'")
        out.append((label, _part(m, src, label, sorted(parts)), marker_position(m, src, label)))
    return out


def _from_subject(markers: dict, src: str) -> Layout:
    entries = []
    for label, m in markers.items():
        label = _label(label, src)
        if not isinstance(m, dict):
            raise LayoutError(f"{src}: marker {label} must be an object with 'side', 'vertex' and 'offset'")
        s = m.get("side")
        if s not in SIDES:
            raise LayoutError(f"{src}: marker {label} needs 'side' left or right, got {s!r}")
        entries.append(LayoutEntry(label, f"hand:{s}", vertex=_vertex(m.get("vertex"), src, label),
                                   offset=_offset(m, "offset", src, f"marker {label}", required=True)))
    return Layout(tuple(entries), source=src, meta={"format": "subject"})


def _from_moshpp(spec: dict, src: str, side: str | None) -> Layout:
    model = spec.get("surface_model_type", "smplx")
    if not isinstance(model, str) or not model:
        raise LayoutError(f"{src}: surface_model_type must be a model name, got {model!r}")
    if side is not None and side not in SIDES:
        raise LayoutError(f"side must be 'left' or 'right', got {side!r}")
    sets = spec["markersets"]
    if not isinstance(sets, list) or not sets:
        raise LayoutError(f"{src}: 'markersets' must be a non-empty list")
    entries, owner, radius = [], {}, {}
    for k, ms in enumerate(sets):
        if not isinstance(ms, dict) or not isinstance(ms.get("indices"), dict):
            raise LayoutError(f"{src}: markersets[{k}] needs 'indices' (an object label -> vertex id)")
        kind = str(ms.get("type", "body"))
        offset = _offset(ms, "distance_from_skin", src, f"marker set {kind!r}")
        if "marker_radius" in ms:
            radius[kind] = _offset(ms, "marker_radius", src, f"marker set {kind!r}")
        if model.lower().startswith("mano"):
            words = set(re.split(r"[^a-z]+", kind.lower()))
            s = "left" if "left" in words else "right" if "right" in words else side
            if s is None:
                raise LayoutError(f"{src}: MANO marker set {kind!r} does not say which hand; "
                                  "pass side='left' or side='right'")
            entity = f"hand:{s}"
        else:
            entity = "body"
        for label, vid in ms["indices"].items():
            label = _label(label, src)
            if label in owner:
                raise LayoutError(f"{src}: marker {label} is in two marker sets ({owner[label]!r} and {kind!r})")
            owner[label] = kind
            if isinstance(vid, list):
                raise LayoutError(f"{src}: marker {label} has a list of candidate vertices {vid[:4]}; "
                                  "merged (superset) layouts are not supported, give one vertex per marker")
            entries.append(LayoutEntry(label, entity, vertex=_vertex(vid, src, label), offset=offset, kind=kind))
    return Layout(tuple(entries), source=src,
                  meta={"format": "moshpp", "surface_model": model, "marker_radius": radius})


class DuplicateKeyError(LayoutError):
    """A JSON object with a key twice; `keys` lists the repeated keys in the order they repeat."""

    def __init__(self, keys):
        self.keys = list(keys)
        super().__init__(f"key {self.keys[0]!r} appears twice in one object (JSON keeps only the last)")


def unique_keys(pairs) -> dict:
    """`json.loads(..., object_pairs_hook=unique_keys)`: a dict, or DuplicateKeyError when a key repeats in
    one object (plain JSON would keep only the last one, silently: a marker label written twice)."""
    out, repeated = {}, []
    for k, v in pairs:
        if k in out and k not in repeated:
            repeated.append(k)
        out[k] = v
    if repeated:
        raise DuplicateKeyError(repeated)
    return out


# -- field checks ----------------------------------------------------------------
def _check_entity(entity, src, label) -> None:
    ok = isinstance(entity, str) and (entity in HAND_ENTITIES or entity == "body"
                                      or (entity.startswith("object:") and entity[7:].strip() != ""))
    if not ok:
        raise LayoutError(f"{src}: marker {label} has entity {entity!r}; expected object:<name>, "
                          "hand:left, hand:right or body")


def _label(label, src) -> str:
    label = str(label)
    if not label.strip():
        raise LayoutError(f"{src}: empty marker label")
    return label


def _part(m: dict, src, label, allowed) -> str:
    part = m.get("part")
    if part not in allowed:
        raise LayoutError(f"{src}: marker {label} must name a part among {list(allowed)}, got {part!r}")
    return part


def marker_position(m: dict, src, label) -> np.ndarray:
    """A marker entry's 'position' as a read-only (3,) float array (metres); anything else is a LayoutError."""
    try:
        pos = np.asarray(m.get("position", []), dtype=np.float64)
    except (TypeError, ValueError):
        pos = np.zeros(0)
    if pos.shape != (3,) or not np.isfinite(pos).all():
        raise LayoutError(f"{src}: marker {label} needs a finite 3D position in metres, got {m.get('position')!r}")
    pos.setflags(write=False)
    return pos


def _vertex(vid, src, label) -> int:
    if isinstance(vid, bool) or not isinstance(vid, int):
        raise LayoutError(f"{src}: marker {label} needs an integer model 'vertex' id, got {vid!r}")
    if vid < 0:
        raise LayoutError(f"{src}: marker {label} has a negative vertex id {vid}")
    return int(vid)


def _offset(m: dict, key, src, what, required: bool = False) -> float:
    if required and key not in m:
        raise LayoutError(f"{src}: {what} needs {key!r}, metres from the skin to the marker centre")
    val = m.get(key, MOSHPP_SKIN_DISTANCE)
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val) or val < 0:
        raise LayoutError(f"{src}: {what} needs a finite non-negative {key!r} in metres, got {val!r}")
    return float(val)


def match_labels(wanted, labels, *, subject: str | None = None, where: str = "capture") -> dict:
    """Column of each wanted label in a capture's `labels` -> dict wanted label -> column index.

    Exact match first; else the unique capture label whose part after the last ':' is the wanted label
    (Vicon writes "Subject:marker") and that no other wanted label claims exactly; when several subjects
    carry that marker, the one of `subject`; and a wanted "Subject:marker" matches a bare "marker".
    Labels that match nothing are absent from the result (the caller decides whether that is an error).
    A wanted label that the file repeats (read as X, X~2, ...) is a LayoutError naming the columns it could
    mean, unless the other columns are wanted by their own names too.
    """
    labels = list(labels)
    exact = {s: i for i, s in enumerate(labels)}
    claimed = set(wanted) & set(exact)
    by_suffix: dict[str, list] = {}
    for i, s in enumerate(labels):
        if ":" in s and s not in claimed:
            by_suffix.setdefault(s.rsplit(":", 1)[1], []).append(i)
    out = {}
    for w in wanted:
        cands = by_suffix.get(w, [])
        if w in exact:
            out[w] = exact[w]
        elif len(cands) == 1:
            out[w] = cands[0]
        elif subject is not None and len(cands) > 1:
            mine = [i for i in cands if labels[i].rsplit(":", 1)[0] == subject]
            if len(mine) == 1:
                out[w] = mine[0]
        elif ":" in w and w.rsplit(":", 1)[1] in exact:  # "Subject:marker" asked, the capture has "marker"
            out[w] = exact[w.rsplit(":", 1)[1]]
    _refuse_ambiguous(out, labels, set(wanted), where)
    return out


def _refuse_ambiguous(found: dict, labels: list, wanted: set, where: str) -> None:
    for w, i in found.items():
        twins = [j for j in label_twins(i, labels) if j == i or labels[j] not in wanted]
        if len(twins) > 1:
            cols = ", ".join(f"{j} ({labels[j]!r})" for j in twins)
            raise LayoutError(f"{where}: marker {w!r} is ambiguous: the file repeats its label, read as columns "
                              f"{cols}; name the column meant (e.g. {labels[twins[1]]!r})")


def _bare(label: str) -> str:
    """A label without its Vicon "Subject:" prefix, lower-cased: what a person means by the marker's name."""
    return label.rsplit(":", 1)[-1].lower()


def suggest_labels(label: str, labels, *, most: int = 3) -> list[str]:
    """The capture labels closest to a layout label it lacks, best first: the same name in another case
    or under another Vicon "Subject:" prefix, then difflib's close matches on the bare lower-cased names."""
    import difflib

    labels = list(labels)
    want = _bare(label)
    same = [s for s in labels if _bare(s) == want]
    bare = {}
    for s in labels:
        bare.setdefault(_bare(s), []).append(s)
    near = [s for b in difflib.get_close_matches(want, list(bare), n=most, cutoff=0.6) for s in bare[b]]
    return list(dict.fromkeys(same + near))[:most]


def check_labels(wanted, labels, *, where: str, owner: str, allow_missing: bool = False,
                 hint: str = "add --allow-missing to go on without them", most: int = 6) -> list[str]:
    """The wanted labels (a layout's) that `labels` (a capture's) lacks after `match_labels`, or, unless
    allow_missing, a LayoutError listing them (the first `most`) with their closest capture labels
    (`suggest_labels`). A capture sharing no label with the layout, nor any close one, is left to the caller
    to describe (another subject's or object's capture: "none of its markers").

    where : the capture, named first in the message ; owner : whose markers, e.g. "object box (object.json)"
    """
    wanted = list(wanted)
    found = match_labels(wanted, labels, where=where)
    missing = [w for w in wanted if w not in found]
    if not missing or allow_missing:
        return missing
    near = {w: suggest_labels(w, labels) for w in missing}
    if not found and not any(near.values()):
        return missing
    text = "; ".join(f"{w} (closest: {', '.join(near[w])})" if near[w] else f"{w} (nothing close)"
                     for w in missing[:most])
    more = f"; and {len(missing) - most} more" if len(missing) > most else ""
    raise LayoutError(f"{where}: markers of {owner} absent from the capture: {text}{more}; {hint}")


def rows_digest(rows) -> str:
    """A short hash of JSON-able rows (a layout's markers): what a stored fit remembers it was fitted for."""
    import hashlib

    return hashlib.sha1(json.dumps(rows).encode()).hexdigest()[:16]


def object_markers_digest(labels, parts, positions) -> str:
    """`rows_digest` of an object's markers (label, part, position rounded to 1 micrometre): a calibration
    fitted for other markers is stale."""
    pos = np.round(np.asarray(positions, dtype=np.float64).reshape(-1, 3), 6) + 0.0   # + 0.0: no "-0.0"
    return rows_digest(sorted([str(s), str(p), [float(x) for x in q]] for s, p, q in zip(labels, parts, pos)))

