"""A body layout for marker names nobody has placed: the static-frame bootstrap (as `new-object` does for an
object's markers), and its use to correct a layout's clearly misplaced markers.

`bootstrap_layout(model, stream, known_layout, unknown_labels)`: the body is fitted to the markers whose
place is known (articap.solvers.body_fit.fit_body: stage I shape and offsets, stage II pose), then each
unknown marker is let free on the surface: over the fitted frames it takes the vertex whose marker (the
rest vertex plus `offset` along its rest normal, skinned as the rig skins a marker) is nearest to it, by the median distance over the frames
(discrete over every vertex: 13 380 on the open body, 5-10 mm apart on the trunk; stage I's latent offsets
place it finer once it is pinned). A labelled static trial is the intended input; any capture whose body
the known markers determine will do.

`refine_layout(model, stream, layout)`: the layout is fitted, the markers whose median residual is clearly
off (above `threshold` and three times the median of all) are taken as unknown, and bootstrapped from the
others; returns the new layout and both fits' per-marker figures.
"""
from __future__ import annotations

import numpy as np

from articap.capture.layout import MOSHPP_SKIN_DISTANCE, match_labels
from articap.capture.stream import MarkerStream
from articap.errors import LayoutError

from .body_fit import BODY_FIT, BODY_SHAPE, fit_body
from .lbs import LBSModel, forward_points
from .marker_rig import rest_normals
from .marker_solve import FitConfig
from .stage_one import ShapeConfig

__all__ = ["bootstrap_layout", "refine_layout", "refine_once", "per_marker_median"]


def _columns(stream: MarkerStream, labels, what: str) -> dict:
    found = match_labels(list(labels), stream.labels, where=stream.meta.get("source", "capture"))
    lacking = [s for s in labels if s not in found]
    if lacking:
        raise LayoutError(f"{stream.meta.get('source', 'capture')}: {what} marker {lacking[0]} is not in the capture"
                          + (f" (and {len(lacking) - 1} more)" if len(lacking) > 1 else ""))
    return found


def per_marker_median(fit) -> dict:
    """{label: median over the valid frames of the marker's residual distance, metres} (NaN if never seen)."""
    r = np.linalg.norm(fit.residual[fit.valid], axis=-1)
    out = {}
    for k, lab in enumerate(fit.labels):
        x = r[:, k][np.isfinite(r[:, k])]
        out[lab] = float(np.median(x)) if len(x) else float("nan")
    return out


def bootstrap_layout(model: LBSModel, stream: MarkerStream, known_layout: dict, unknown_labels, *,
                     offset: float = MOSHPP_SKIN_DISTANCE, frames: int = 30, cfg: FitConfig = BODY_FIT,
                     shape_cfg: ShapeConfig = BODY_SHAPE) -> tuple[dict, dict]:
    """Place `unknown_labels` on the surface of `model` from a labelled trial (see the module docstring).

    known_layout : {label: {"vertex", "offset"}} of the markers whose place is known (enough to determine
        the body's pose: cfg.min_markers of them seen per frame)
    offset : metres, the new markers' distance from the skin; frames : how many of the fitted frames
        (evenly spread over the valid ones) vote
    returns ({label: {"vertex", "offset"}} the known layout plus the new markers,
             {label: median distance, metres, of the new marker to its placed position over those frames})
    LayoutError (one line naming the marker) when an unknown label is not in the capture, is also in the
    known layout, or is seen in none of the fitted frames.
    """
    unknown = list(dict.fromkeys(unknown_labels))
    twice = [s for s in unknown if s in known_layout]
    if twice:
        raise LayoutError(f"bootstrap: marker {twice[0]} is both known and unknown")
    if not unknown:
        return {k: dict(v) for k, v in known_layout.items()}, {}
    cols = _columns(stream, unknown, "unknown")
    fit, _, _ = fit_body(model, known_layout, stream, cfg=cfg, shape_cfg=shape_cfg)
    valid = np.flatnonzero(fit.valid)
    if not len(valid):
        raise LayoutError(f"{stream.meta.get('source', 'capture')}: bootstrap: no frame sees {cfg.min_markers} of the "
                          "known markers; the body cannot be fitted to place the others")
    pick = valid[np.unique(np.linspace(0, len(valid) - 1, min(frames, len(valid))).round().astype(int))]
    # a marker over every vertex, as the rig models one: the rest vertex plus `offset` along its rest normal,
    # skinned with the vertex's weights (F, N, 3)
    rest = np.asarray(model.v_template) + offset * rest_normals(model, np.arange(model.n_vertices))
    cand = forward_points(model, fit.pose[pick], fit.shape, fit.trans[pick], rest, np.asarray(model.weights),
                          point_shapedirs=np.asarray(model.shapedirs))
    obs = stream.positions[pick][:, [cols[s] for s in unknown]]                    # (F, U, 3)
    never = [s for k, s in enumerate(unknown) if not np.isfinite(obs[:, k]).all(-1).any()]
    if never:
        raise LayoutError(f"{stream.meta.get('source', 'capture')}: bootstrap: marker {never[0]} is not seen in "
                          "any frame the known markers fit")
    # per marker (F, N, 3) at a time: 10 MB on the open body, where (F, U, N, 3) at once would be 200 MB
    cost = np.stack([np.nanmedian(np.linalg.norm(cand - obs[:, k, None], axis=-1), axis=0)
                     for k in range(len(unknown))])                                # (U, N)
    best = np.argmin(cost, axis=1)
    out = {k: dict(v) for k, v in known_layout.items()}
    out.update({s: {"vertex": int(best[k]), "offset": float(offset)} for k, s in enumerate(unknown)})
    return out, {s: float(cost[k, best[k]]) for k, s in enumerate(unknown)}


def refine_layout(model: LBSModel, stream: MarkerStream, layout: dict, *, threshold: float = 0.010, rounds: int = 2,
                  cfg: FitConfig = BODY_FIT, shape_cfg: ShapeConfig = BODY_SHAPE) -> dict:
    """`rounds` of `refine_once` (a round moving nothing ends them): a fit dragged by misplaced markers can
    leave a well-placed one off in the first round; the second finds it. Returns refine_once's dict, with
    "before" the first round's, "moved" and "placed" over every round."""
    out, moved, placed = None, [], {}
    for _ in range(max(1, rounds)):
        res = refine_once(model, stream, layout if out is None else out["layout"], threshold=threshold, cfg=cfg,
                          shape_cfg=shape_cfg)
        moved += [s for s in res["moved"] if s not in moved]
        placed.update(res["placed"])
        out = res if out is None else {**res, "before": out["before"]}
        if not res["moved"]:
            break
    return {**out, "moved": moved, "placed": placed}


def refine_once(model: LBSModel, stream: MarkerStream, layout: dict, *, threshold: float = 0.010,
                cfg: FitConfig = BODY_FIT, shape_cfg: ShapeConfig = BODY_SHAPE) -> dict:
    """Bootstrap the clearly misplaced markers of `layout` from the others (see the module docstring).

    threshold : metres; a marker is re-placed when its median residual exceeds it and three times the median
        over all markers
    returns {"layout": the new layout, "moved": [labels], "before": {label: median residual, m},
             "after": {label: median residual, m}, "placed": {label: bootstrap distance, m}}
    """
    fit, _, _ = fit_body(model, layout, stream, cfg=cfg, shape_cfg=shape_cfg)
    before = per_marker_median(fit)
    typical = float(np.nanmedian(list(before.values())))
    moved = [s for s, r in before.items() if np.isfinite(r) and r > max(threshold, 3 * typical)]
    if not moved:
        return {"layout": {k: dict(v) for k, v in layout.items()}, "moved": [], "before": before, "after": before,
                "placed": {}}
    known = {k: v for k, v in layout.items() if k not in moved}
    offset = float(np.median([layout[s].get("offset", MOSHPP_SKIN_DISTANCE) for s in moved]))
    new, placed = bootstrap_layout(model, stream, known, moved, offset=offset, cfg=cfg, shape_cfg=shape_cfg)
    new = {k: new[k] for k in layout}   # the layout's own order
    fit2, _, _ = fit_body(model, new, stream, cfg=cfg, shape_cfg=shape_cfg)
    return {"layout": new, "moved": moved, "before": before, "after": per_marker_median(fit2), "placed": placed}
