"""The dataset pipeline's stages as pure functions: arrays and settings in, arrays and statistics out.

No file is read or written here (articap.pipelines.runner does that), so a stage runs alike in a test, a
process pool or a Dask worker. Per object once: `calibrate`; per subject once: `stage_one`; per sequence:
`check_markers` (read) -> `clean_markers` -> `solve_object_stage` -> `fit_hands_stage`; contact, export and
report are the functions behind `articap contact` and the report and export modules.
"""
from __future__ import annotations

import time

import numpy as np

from articap.capture.layout import SIDES, match_labels
from articap.errors import LayoutError, MarkerDataError


def _source(stream) -> str:
    return stream.meta.get("source", "capture")


def measured(stream):
    """The stream with only measured samples: filled ones dropped (solvers fit what the cameras saw;
    a cleaned stream's fills are for display and the gap report)."""
    if not stream.filled.any():
        return stream
    pos = np.where(stream.visible[..., None], stream.positions, np.nan)
    return stream.replace(positions=pos, filled=np.zeros_like(stream.filled))


def hand_labelled(stream, markers: dict):
    """The stream with Vicon "<subject>:<label>" labels renamed to the layout's labels where unambiguous."""
    back = {stream.labels[i]: lab for lab, i in match_labels(list(markers), stream.labels).items()
            if stream.labels[i] != lab}
    return stream.replace(labels=tuple(back.get(s, s) for s in stream.labels)) if back else stream


def check_markers(stream, obj, subject, *, allow_missing: bool = False) -> dict:
    """The read stage: which of the object's and the subject's markers the capture holds.
    A capture holding neither is the wrong capture: MarkerDataError naming it. A marker of object.json, or
    of a hand in the take, that the capture lacks is a LayoutError listing it with the closest capture labels
    (articap.capture.layout.check_labels), or with allow_missing a warning; a hand none of whose labels
    is there is not in this take (one-handed trials)."""
    import warnings

    from articap.capture.layout import check_labels

    src = _source(stream)
    hint = "set allow_missing_markers = true (articap.toml [settings] or --set) to go on without them"
    hand_cols = match_labels(list(subject.markers), stream.labels)
    in_take = {subject.markers[lab]["side"] for lab in hand_cols}
    lacking = check_labels(obj.marker_labels, stream.labels, where=src, owner=f"object {obj.name} (object.json)",
                           allow_missing=allow_missing, hint=hint)
    lacking += check_labels([lab for lab, m in subject.markers.items() if m["side"] in in_take], stream.labels,
                            where=src, owner=f"subject {subject.folder.name} (subject.json)",
                            allow_missing=allow_missing, hint=hint)
    if lacking and len(lacking) < len(obj.marker_labels) + len(subject.markers):
        warnings.warn(f"{src}: markers {lacking} are not in the capture; solving without them")
    seen = stream.visible.any(axis=0)
    obj_seen = [lab for lab, i in match_labels(obj.marker_labels, stream.labels, subject=obj.name).items() if seen[i]]
    hand_seen = [lab for lab, i in hand_cols.items() if seen[i]]
    if not obj_seen and not hand_seen:
        raise MarkerDataError(f"{src}: none of object {obj.name}'s {len(obj.marker_labels)} markers nor of the "
                              f"subject's {len(subject.markers)} hand markers is seen in it (it has "
                              f"{', '.join(stream.labels[:4])}{', ...' if stream.n_markers > 4 else ''}); "
                              "is it this sequence's capture?")
    return {"frames": stream.n_frames, "rate": stream.rate, "first_frame": stream.first_frame,
            "markers": stream.n_markers, "seen_fraction": float(stream.visible.mean()) if stream.visible.size else 0.0,
            "object_markers": f"{len(obj_seen)}/{len(obj.marker_labels)}",
            "hand_markers": f"{len(hand_seen)}/{len(subject.markers)}",
            "hands": sorted({subject.markers[lab]["side"] for lab in hand_seen})}


def clean_markers(stream, *, max_gap_s: float):
    """The clean stage: spikes, swaps and short gaps (articap.capture.clean) -> (stream, report)."""
    from articap.capture.clean import clean

    return clean(stream, max_gap=max_gap_s)


def solve_object_stage(obj, calib, stream, *, outlier_mm: float):
    """The object stage -> (ObjectSolution, stats). No solvable frame at all is a MarkerDataError saying why."""
    from articap.solvers.object_solve import solve_object, stream_positions

    pos, missing = stream_positions(obj, measured(stream))
    sol = solve_object(obj, pos, calib=calib, outlier_mm=outlier_mm)
    if not sol.valid.any():
        raise MarkerDataError(f"{_source(stream)}: object {obj.name}: none of the {len(pos)} frames could be solved "
                              "(fewer than 3 base markers fit object.json in every frame)")
    return sol, {**sol.summary(), "missing_markers": missing}


def hand_models(subject, sides=SIDES) -> dict:
    """The subject's hand model per side, in ARCTIC's convention (flat_hand_mean=False); the left one with
    subject.json's "fix_left_shapedirs" when given (else decided by comparing with the right model)."""
    from articap.solvers.hand_models import load_hand_model

    return {s: load_hand_model(subject.model, s, flat_hand_mean=False,
                               fix_left_shapedirs=subject.fix_left_shapedirs if s == "left" else None) for s in sides}


def left_fix_record(subject) -> dict | None:
    """sequence.json's "left_shapedirs_fix" for a subject's hands ({"applied", "why"}), None when the subject
    has no left-hand markers or its left model is not a MANO file."""
    from articap.solvers.hand_models import left_shapedirs_fix

    if not any(m["side"] == "left" for m in subject.markers.values()):
        return None
    fix = left_shapedirs_fix(subject.model, fix_left_shapedirs=subject.fix_left_shapedirs)
    return None if fix is None else fix.to_dict()


def _sides_seen(stream, markers: dict) -> list[str]:
    from articap.solvers.hand_fit import seen_labels

    seen = seen_labels(stream)
    return [s for s in SIDES if any(m["side"] == s and lab in seen for lab, m in markers.items())]


def has_usable_fit(subject, side: str, model_name: str) -> bool:
    """Whether subject.json holds a stage I fit of `side` for this layout and model."""
    return subject.has_fit(side) and subject.fit_layout.get(side) in (None, subject.layout_digest(side)) \
        and subject.fit_model.get(side, model_name) == model_name


def stage_one(subject, stream, *, refit: bool = False) -> tuple[object, dict]:
    """Stage I of a subject (shape and marker offsets per hand) on one capture -> (Subject with the fits,
    {side: {"frames", "rms_mm", "seconds"}}). Sides with a usable stored fit (same layout) are kept unless
    refit; a side none of whose markers the capture sees is left unfitted."""
    from articap.solvers.hand_fit import fit_shape, hand_observations, hand_rig
    from articap.solvers.marker_solve import FitConfig

    stream = measured(hand_labelled(stream, subject.markers))
    models = hand_models(subject)
    info = {}
    for side in _sides_seen(stream, subject.markers):
        if not refit and has_usable_fit(subject, side, models[side].name):
            continue
        rig = hand_rig(models[side], subject.markers, side)
        t0 = time.perf_counter()
        rig, i = fit_shape(rig, [hand_observations(stream, rig)], FitConfig())
        subject = subject.with_fit(side, rig.shape, rig.offsets_by_label(), models[side].name)
        info[side] = {"frames": len(i["frames"]), "rms_mm": float(i["rms"]) * 1e3,
                      "seconds": time.perf_counter() - t0}
    return subject, info


def fit_hands_stage(subject, stream, *, smooth: int = 0) -> tuple[dict, dict]:
    """Stage II of every hand the capture sees, with the subject's stored stage I -> ({side: HandFit}, stats).
    A seen hand without a stage I fit is a LayoutError (stage_one runs first)."""
    from dataclasses import replace

    from articap.solvers.hand_fit import fit_sequence, hand_observations, hand_rig
    from articap.solvers.marker_solve import FitConfig

    stream = measured(hand_labelled(stream, subject.markers))
    sides = _sides_seen(stream, subject.markers)
    fitted = subject.fitted()
    cfg = replace(FitConfig(), smooth_passes=int(smooth))
    fits, stats = {}, {}
    for side, model in hand_models(subject, sides).items():
        if side not in fitted:
            raise LayoutError(f"{subject.path}: the {side} hand has no stage I fit; run stage I first")
        rig = hand_rig(model, subject.markers, side, shape=fitted[side]["shape"], offsets=fitted[side]["offsets"])
        fit = fit_sequence(rig, hand_observations(stream, rig), cfg, side)
        fits[side] = fit
        stats[side] = {"valid": int(fit.valid.sum()), "frames": len(fit.valid),
                       "marker_rms_mm": float(fit.marker_rms) * 1e3}
    return fits, stats
