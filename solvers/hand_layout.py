"""Default hand marker layout (23 markers a hand, in the spirit of the GRAB / ARCTIC hand marker sets)
and the marker arrays a fitter needs (vertex ids, offsets, rest positions).

A marker sits on a model vertex, `offset` metres out along that vertex's rest normal: its centre for
a 1.5 mm radius marker on a 0.5 mm base is 2 mm above the skin. Labels are "<R|L>_<site>":

  WRR, WRU      wrist, back of the hand, radial and ulnar sides
  DOR1..DOR3    back of the hand over the index, middle and ring/pinky metacarpals
  THM1..THM3    thumb: metacarpal, proximal phalanx, nail (distal phalanx)
  THM1R..THM3R  thumb: the same three segments on their radial side (away from the index finger)
  IDX1..IDX3, MID1..MID3, RNG1..RNG3, PNK1..PNK3
                finger: proximal phalanx, middle phalanx, nail (distal phalanx), on the back

Why two markers on each thumb segment: with one marker a segment, a segment's twist about the line
from its joint to its marker is unobserved, and the thumb's joints are far from that line (the thumb
nail faces sideways): on ARCTIC poses the thumb IP joint (15) came out 3-14 mm off with 20 markers.
A second marker off the nail line fixes each thumb segment's orientation (IP joint ~1.5 mm); the
fingers flex mostly about one axis, which their single markers and the pose prior determine.

The sites are found from the model's geometry (joints from J_regressor, the back of the hand along +y
in MANO's rest frame), so the same layout places itself on the open hand and on MANO alike. MoSh++ /
SOMA layouts (vertex ids on MANO) load in articap.capture.layout; `layout_markers` checks their ids here.
"""
from __future__ import annotations

import numpy as np

from articap.capture.layout import MARKER_RADIUS
from articap.errors import LayoutError

from .lbs import LBSModel, shaped_rest, vertex_normals

MARKER_BASE = 0.0005  # metres: the base plate between skin and sphere
HAND_MARKER_OFFSET = MARKER_RADIUS + MARKER_BASE  # metres from the skin to a hand marker's centre
MAX_OFFSET = 0.05  # metres: a marker further than this from the skin is a typo (mm for m), not a marker

_DORSAL = np.array([0.0, 1.0, 0.0])
# thumb nail faces partly radial (+z on both sides in MANO's frame)
_THUMB_DORSAL = np.array([0.0, 0.5, np.sqrt(3) / 2])

# digit name, MANO joints (1, 2, 3), fingertip joint index (16..20)
_DIGITS = (("THM", (13, 14, 15), 16), ("IDX", (1, 2, 3), 17), ("MID", (4, 5, 6), 18),
           ("RNG", (10, 11, 12), 19), ("PNK", (7, 8, 9), 20))


def _pick(v, n, candidates, target, direction):
    """The candidate vertex on the `direction` side nearest to the line through target along direction."""
    rel = v[candidates] - target
    height = rel @ direction
    lateral = np.linalg.norm(rel - height[:, None] * direction, axis=1)
    facing = n[candidates] @ direction
    score = lateral - 0.5 * height + 0.01 * (facing < 0.3)  # near the line, high on that side, facing it
    return int(candidates[np.argmin(score)])


def default_hand_layout(model: LBSModel, side: str | None = None) -> dict[str, dict]:
    """23 markers for a hand model in MANO's rest frame and joint order (the open hand or MANO).

    side : "right" / "left" (default model.side); labels are prefixed "R_" / "L_"
    returns label -> {"side": side, "vertex": int, "offset": float metres}
    """
    side = side or model.side
    if side not in ("right", "left"):
        raise LayoutError(f"hand layout: side must be 'right' or 'left', got {side!r}")
    if model.n_joints != 16 or len(model.tip_vertices) != 5:
        raise LayoutError(f"hand layout: model {model.name} is not a hand in MANO's joint order")
    v = model.v_template
    n = vertex_normals(v, model.faces)
    J = np.concatenate([model.J_regressor @ v, v[model.tip_vertices]])
    pre = "R_" if side == "right" else "L_"
    out: dict[str, dict] = {}

    def add(label, vid):
        out[pre + label] = {"side": side, "vertex": vid, "offset": HAND_MARKER_OFFSET}

    # back of the hand: candidates skinned mostly to the wrist
    palm = np.flatnonzero(model.weights[:, 0] > 0.9)
    wrist, idx1, mid1, rng1, pnk1 = J[0], J[1], J[4], J[10], J[7]
    across = J[1] - J[7]
    across /= np.linalg.norm(across)
    add("WRR", _pick(v, n, palm, wrist + 0.018 * across, _DORSAL))
    add("WRU", _pick(v, n, palm, wrist - 0.018 * across, _DORSAL))
    add("DOR1", _pick(v, n, palm, wrist + 0.7 * (idx1 - wrist), _DORSAL))
    add("DOR2", _pick(v, n, palm, wrist + 0.55 * (mid1 - wrist), _DORSAL))
    add("DOR3", _pick(v, n, palm, wrist + 0.7 * (0.5 * (rng1 + pnk1) - wrist), _DORSAL))
    for name, (j1, j2, j3), tip in _DIGITS:
        up = _THUMB_DORSAL if name == "THM" else _DORSAL
        segs = ((j1, j1, j2, 0.5), (j2, j2, j3, 0.5), (j3, j3, tip, 0.55))
        for k, (bone, a, b, f) in enumerate(segs, start=1):
            cand = np.flatnonzero(model.weights[:, bone] > 0.9)
            if cand.size == 0:
                raise LayoutError(f"hand layout: model {model.name} has no vertex skinned to joint {bone}")
            target = J[a] + f * (J[b] - J[a])
            add(f"{name}{k}", _pick(v, n, cand, target, up))
            if name == "THM":  # a second marker on the radial side observes the segment's twist
                axis = J[b] - J[a]
                radial = np.cross(axis, up)
                radial *= np.sign(radial @ (J[a] - J[1])) / np.linalg.norm(radial)  # away from the index
                add(f"{name}{k}R", _pick(v, n, cand, target, radial))
    return out


def marker_rest_points(model: LBSModel, vertex_ids: np.ndarray, offsets: np.ndarray,
                       shape: np.ndarray | None = None) -> np.ndarray:
    """Rest positions of markers: shaped rest vertex + offset along its rest normal.

    vertex_ids : (N,) int ; offsets : (N,) float, metres ; shape : (S,) or None
    returns (N, 3) float, metres
    """
    v_shaped, _ = shaped_rest(model, shape)
    n = vertex_normals(v_shaped[0], model.faces)
    ids = np.asarray(vertex_ids, dtype=np.int64)
    return v_shaped[0, ids] + np.asarray(offsets, dtype=np.float64)[:, None] * n[ids]


def layout_markers(model: LBSModel, markers: dict[str, dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arrays for the markers of one hand, in the order of `markers`.

    markers : label -> {"vertex": int, "offset": float metres (default 2 mm), "side": optional}
    returns vertex ids (N,) int, offsets (N,) float metres, rest positions (N, 3) float metres
    Raises LayoutError naming the label for a vertex id outside the model or a marker of the other side.
    """
    ids, offs = [], []
    for label, m in markers.items():
        if not isinstance(m, dict) or "vertex" not in m:
            raise LayoutError(f"marker {label}: needs a 'vertex' id")
        vid = m["vertex"]
        if isinstance(vid, bool) or not isinstance(vid, (int, np.integer)):
            raise LayoutError(f"marker {label}: vertex id {vid!r} is not an integer")
        if not 0 <= int(vid) < model.n_vertices:
            raise LayoutError(f"marker {label}: vertex id {vid} is outside the model {model.name} "
                              f"(0..{model.n_vertices - 1})")
        side = m.get("side")
        if side is not None and model.side is not None and side != model.side:
            raise LayoutError(f"marker {label}: belongs to the {side} hand, the model is the {model.side} hand")
        off = m.get("offset", HAND_MARKER_OFFSET)
        if isinstance(off, bool) or not isinstance(off, (int, float, np.number)) or not np.isfinite(off):
            raise LayoutError(f"marker {label}: offset {off!r} is not a finite number")
        if not 0.0 <= off <= MAX_OFFSET:
            raise LayoutError(f"marker {label}: offset {off!r} m is outside 0..{MAX_OFFSET} m "
                              "(metres from the skin: 0.002 is a 2 mm marker centre)")
        ids.append(int(vid))
        offs.append(float(off))
    ids_a = np.array(ids, dtype=np.int64)
    offs_a = np.array(offs, dtype=np.float64)
    return ids_a, offs_a, marker_rest_points(model, ids_a, offs_a)
