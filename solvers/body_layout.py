"""Body marker layouts by name, as SMPL-X vertex ids, and their carry-over to another body model.

SMPLX_GRAB: the 67-marker MoSh++ body set of GRAB (SMPL-X vertex ids, as GRAB-derived public code
publishes them in MoSh++'s markerset JSON, distance_from_skin 9.5 mm). SMPLX_PLUGIN_GAIT: the Vicon
Plug-in Gait full body (39 markers) on SMPL-X: the ids MoSh++ solved for a 50-marker Vicon set in a
public AMASS release (markers_latent_vids) where that set names the same landmark (ASI = its FWT, PSI =
BWT, WRA = WTS, WRB = WPS), and GRAB's FIN. Labs place markers differently; stage I's latent offsets
absorb a few centimetres. `smplx_layout(name)` gives either as a MoSh++ / SOMA layout dict
(articap.capture.layout.layout_from_dict loads it).

`carry_layout` moves a vertex-id layout from one rest mesh (e.g. SMPL-X's, Y up) onto a body model
(e.g. the open body, Z up): the rest meshes are aligned (axis change, then a similarity: scale by
stature, then iterative closest points with scale), and each marker takes the target vertex nearest to
its aligned source vertex.
"""
from __future__ import annotations

import numpy as np

from articap.capture.layout import MOSHPP_SKIN_DISTANCE
from articap.errors import LayoutError

from .lbs import LBSModel

SMPLX_GRAB = {
    "C7": 3832, "CLAV": 5533, "LANK": 5882, "LFWT": 3486, "LBAK": 3336, "LBCEP": 4029, "LBSH": 4137,
    "LBUM": 5694, "LBUST": 3228, "LCHEECK": 2081, "LELB": 4302, "LELBIN": 4363, "LFIN": 4788, "LFRM2": 4379,
    "LFTHI": 3504, "LFTHIIN": 3998, "LHEE": 8846, "LIWR": 4726, "LKNE": 3682, "LKNI": 3688, "LMT1": 5890,
    "LMT5": 5901, "LNWST": 3260, "LOWR": 4722, "LBWT": 5697, "LRSTBEEF": 5838, "LSHO": 4481, "LTHI": 4088,
    "LTHMB": 4839, "LTIB": 3745, "LTOE": 5787, "MBLLY": 5942, "RANK": 8576, "RFWT": 6248, "RBAK": 6127,
    "RBCEP": 6776, "RBSH": 7192, "RBUM": 8388, "RBUSTLO": 8157, "RCHEECK": 8786, "RELB": 7040, "RELBIN": 7099,
    "RFIN": 7524, "RFRM2": 7115, "RFRM2IN": 7303, "RFTHI": 6265, "RFTHIIN": 6746, "RHEE": 8634, "RKNE": 6443,
    "RKNI": 6449, "RMT1": 8584, "RMT5": 8595, "RNWST": 6023, "ROWR": 7458, "RBWT": 8391, "RRSTBEEF": 8532,
    "RSHO": 6627, "RTHI": 6832, "RTHMB": 7575, "RTIB": 6503, "RTOE": 8481, "STRN": 5531, "T8": 5487,
    "LFHD": 707, "LBHD": 2026, "RFHD": 2198, "RBHD": 3066,
}

SMPLX_PLUGIN_GAIT = {
    "LFHD": 1974, "RFHD": 2609, "LBHD": 2041, "RBHD": 989, "C7": 6607, "T10": 5496, "CLAV": 5656,
    "STRN": 5449, "RBAK": 6813,
    "LSHO": 3413, "LUPA": 4023, "LELB": 4351, "LFRM": 4585, "LWRA": 4540, "LWRB": 4558, "LFIN": 4788,
    "RSHO": 6629, "RUPA": 7228, "RELB": 7114, "RFRM": 6950, "RWRA": 7368, "RWRB": 7594, "RFIN": 7524,
    "LASI": 3295, "RASI": 6048, "LPSI": 5517, "RPSI": 7137,
    "LTHI": 3578, "LKNE": 3641, "LTIB": 3752, "LANK": 5761, "LHEE": 8846, "LTOE": 5801,
    "RTHI": 6855, "RKNE": 6400, "RTIB": 6464, "RANK": 8576, "RHEE": 8635, "RTOE": 8480,
}
SMPLX_LAYOUTS = {"grab": SMPLX_GRAB, "plugin-gait": SMPLX_PLUGIN_GAIT}
_Y_UP_TO_Z_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # Rx(+90 deg): SMPL-X's frame to Vicon's


def smplx_layout(name: str, *, distance_from_skin: float = MOSHPP_SKIN_DISTANCE) -> dict:
    """A MoSh++ / SOMA layout dict ({"surface_model_type": "smplx", "markersets": [...]}) of SMPLX_LAYOUTS."""
    if name not in SMPLX_LAYOUTS:
        raise LayoutError(f"body layout {name!r}: known SMPL-X layouts are {', '.join(SMPLX_LAYOUTS)}")
    return {"surface_model_type": "smplx",
            "markersets": [{"type": "body", "distance_from_skin": float(distance_from_skin),
                            "indices": dict(SMPLX_LAYOUTS[name])}]}


def fit_similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Scale s, rotation R, translation t with target ~= s * source @ R.T + t (Umeyama); (N, 3) each."""
    ms, mt = source.mean(0), target.mean(0)
    a, b = source - ms, target - mt
    U, S, Vt = np.linalg.svd(b.T @ a / len(a))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (a ** 2).sum(1).mean())
    return s, R, mt - s * ms @ R.T


def align_rest_meshes(source: np.ndarray, target: np.ndarray, *, source_up: str = "y", iterations: int = 30,
                      sample: int = 4000, trim: float = 0.9) -> np.ndarray:
    """The source rest vertices (N, 3) moved onto the target's (M, 3), metres: axis change (source_up "y":
    Y up, facing +Z, as SMPL-X; "z": as the open body), scale and offset by stature and centre, then
    trimmed iterative closest points with scale (the best `trim` fraction of `sample` source vertices)."""
    from scipy.spatial import cKDTree

    src = np.asarray(source, dtype=np.float64)
    tgt = np.asarray(target, dtype=np.float64)
    if source_up == "y":
        src = src @ _Y_UP_TO_Z_UP.T
    elif source_up != "z":
        raise LayoutError(f"carry layout: source_up must be 'y' or 'z', got {source_up!r}")
    s = np.ptp(tgt[:, 2]) / max(np.ptp(src[:, 2]), 1e-9)
    centre = lambda p: 0.5 * (p.min(0) + p.max(0))
    src = (src - centre(src)) * s + centre(tgt)
    tree = cKDTree(tgt)
    rows = np.linspace(0, len(src) - 1, min(sample, len(src))).astype(int)
    for _ in range(iterations):
        d, nn = tree.query(src[rows])
        ok = d <= np.quantile(d, trim)
        s, R, t = fit_similarity(src[rows][ok], tgt[nn[ok]])
        src = s * src @ R.T + t
    return src


def carry_layout(markers: dict, source_vertices: np.ndarray, model: LBSModel, *, source_up: str = "y",
                 offset: float = MOSHPP_SKIN_DISTANCE) -> tuple[dict, dict]:
    """A vertex-id layout on another rest mesh carried onto `model`.

    markers : {label: source vertex id} (e.g. SMPLX_GRAB) ; source_vertices : (N, 3) the source's rest mesh,
    metres (SMPL-X's v_template: source_up "y")
    returns ({label: {"vertex": model vertex id, "offset": offset}} for articap.solvers.marker_rig.make_rig,
             {label: distance in metres between the aligned source vertex and the chosen one})
    """
    from scipy.spatial import cKDTree

    src = np.asarray(source_vertices, dtype=np.float64)
    for label, vid in markers.items():
        if not (isinstance(vid, (int, np.integer)) and 0 <= int(vid) < len(src)):
            raise LayoutError(f"marker {label}: vertex id {vid!r} is outside the source mesh (0..{len(src) - 1})")
    aligned = align_rest_meshes(src, model.v_template, source_up=source_up)
    labels = list(markers)
    d, nn = cKDTree(model.v_template).query(aligned[[int(markers[k]) for k in labels]])
    return ({k: {"vertex": int(i), "offset": float(offset)} for k, i in zip(labels, nn)},
            {k: float(x) for k, x in zip(labels, d)})
