"""The body operation: stage I (shape and marker offsets, once per subject, stored in subject.json's "body")
and stage II (every frame's pose), with every check and refusal of the pipeline's stage1 and body stages.

`skip_reason(subject, stream)` says in one line why a sequence has no body (None: it has one);
`stage_one(subject, stream)` -> (subject with the body's fit, info); `stage_two(subject, stream)` -> (BodyFit,
stats). They touch no file: the runner writes subject.json and body.npz (articap.pipelines.files.body_file).
Refusals (LayoutError / ModelError, one line naming subject.json or the capture): a body model that cannot
be had, a layout vertex the model lacks, a stored stage I fit of another model or layout. Warnings: a marker
RMS far above marker noise, stage I on fewer frames than it wants.
"""
from __future__ import annotations

import time
import warnings

import numpy as np

from articap.capture.layout import match_labels
from articap.errors import ArticapError, LayoutError

POOR_FIT_RMS = 0.005   # metres: skin markers move over bone by a few mm; above this the layout or labels are wrong


def body_labelled(stream, markers: dict):
    """The stream with Vicon "<subject>:<label>" labels renamed to the body layout's where unambiguous."""
    back = {stream.labels[i]: lab for lab, i in match_labels(list(markers), stream.labels).items()
            if stream.labels[i] != lab}
    return stream.replace(labels=tuple(back.get(s, s) for s in stream.labels)) if back else stream


def skip_reason(subject, stream) -> str | None:
    """Why this sequence gets no body, in one line (no body entry in subject.json, none of its markers seen);
    None when the body stage runs."""
    from articap.solvers.rig_fit import seen_labels

    if subject.body is None:
        return f"{subject.path.name if subject.path else 'the subject'} has no body markers"
    seen = seen_labels(body_labelled(stream, subject.body.markers)) & set(subject.body.markers)
    if not seen:
        return f"none of the subject's {len(subject.body.markers)} body markers is seen in the capture"
    return None


def _rig(subject, *, fitted: bool):
    from articap.solvers.body_fit import body_rig
    from articap.solvers.body_models import load_body_model

    b = subject.body
    try:
        model = load_body_model(b.model)
        brig = body_rig(model, b.markers, shape=b.shape if fitted else None, offsets=b.offsets if fitted else None)
    except ArticapError as e:
        raise type(e)(f"{subject.path}: body: {e}") from None
    return model, brig


def stage_one(subject, stream, *, refit: bool = False) -> tuple[object, dict | None]:
    """Stage I of the body when subject.json holds no fit for its model and layout (or refit) -> (Subject with
    the fit, {"frames", "rms_mm", "seconds"} or None when nothing ran)."""
    from articap.solvers.body_fit import BODY_SHAPE, fit_body_shape
    from articap.solvers.rig_fit import observations

    from .markers import measured

    src = stream.meta.get("source", "capture")
    why = skip_reason(subject, stream)
    if why is not None:
        raise LayoutError(f"{src}: body stage I: {why}")
    model, brig = _rig(subject, fitted=False)
    if subject.body.has_fit(model.name) and not refit:
        return subject, None
    t0 = time.perf_counter()
    obs = observations(measured(body_labelled(stream, subject.body.markers)), brig.rig)
    try:
        brig, info = fit_body_shape(brig, [obs])
    except ArticapError as e:
        raise type(e)(f"{src}: {e}") from None
    from dataclasses import replace

    subject = replace(subject, body=subject.body.with_fit(brig.shape, brig.offsets_by_label(), model.name))
    if len(info["frames"]) < BODY_SHAPE.n_frames:
        warnings.warn(f"{src}: body stage I had only {len(info['frames'])} usable frames ({BODY_SHAPE.n_frames} "
                      "wanted); the body shape stored is weak")
    return subject, {"frames": len(info["frames"]), "rms_mm": info["rms"] * 1e3, "seconds": time.perf_counter() - t0}


def hand_joints(path) -> dict:
    """{side: (T, 21, 3) metres} the fitted hands' joints of a hands.npz (NaN where a hand is invalid); {} when
    the file is absent."""
    from pathlib import Path

    from articap.pipelines.files.npz import read_npz

    z = read_npz(Path(path), None, absent_ok=True)
    if z is None:
        return {}
    out = {}
    for side in ("left", "right"):
        if f"{side}_joints" in z:
            j = np.array(z[f"{side}_joints"], float)
            if j.ndim != 3 or j.shape[1:] != (21, 3):
                raise LayoutError(f"{path}: {side}_joints must be (T, 21, 3), got {j.shape}")
            if f"{side}_valid" in z:
                j[~np.asarray(z[f"{side}_valid"], bool)] = np.nan
            out[side] = j
    return out


def stage_two(subject, stream, *, hands: dict | None = None, coupling: float | None = None, sequence: bool = True):
    """Stage II of the body with the subject's stored stage I -> (BodyFit, {"valid", "frames", "marker_rms_mm",
    "model", "hands_coupled", "sequence"}). A body without a stage I fit for its model and layout is refused.
    hands : {side: (T, 21, 3) metres} the hands' fitted joints (hand_joints of hands.npz): the body's wrists and
    fingers are coupled to them (articap.solvers.body_fit); coupling : metres (HAND_COUPLING when None);
    sequence : the sequence estimate of every frame at once after tracking (False: per frame, as tracked)."""
    from dataclasses import replace

    from articap.solvers.body_fit import BODY_FIT, fit_body_sequence
    from articap.solvers.rig_fit import observations

    from .markers import measured

    src = stream.meta.get("source", "capture")
    why = skip_reason(subject, stream)
    if why is not None:
        raise LayoutError(f"{src}: body: {why}")
    model, brig = _rig(subject, fitted=True)
    if not subject.body.has_fit(model.name):
        raise LayoutError(f"{subject.path}: the body has no stage I fit for model {model.name} and this layout; "
                          "run stage I first (in a dataset: --force stage1)")
    from articap.solvers.body_fit import HAND_COUPLING

    hands = {k: v for k, v in (hands or {}).items() if np.isfinite(v).any()}
    if hands and any(len(v) != stream.n_frames for v in hands.values()):
        raise LayoutError(f"{src}: the hands' fit holds {len(next(iter(hands.values())))} frames, the capture "
                          f"{stream.n_frames}; solve the hands again")
    fit = fit_body_sequence(brig, observations(measured(body_labelled(stream, subject.body.markers)), brig.rig),
                            replace(BODY_FIT, sequence=bool(sequence)), hand_joints=hands,
                            coupling=HAND_COUPLING if coupling is None else coupling)
    if fit.marker_rms > POOR_FIT_RMS:
        warnings.warn(f"{src}: body: marker RMS {fit.marker_rms * 1e3:.1f} mm is far above marker noise; check the "
                      "body layout's vertex ids and that the capture's labels are this subject's")
    return fit, {"valid": int(fit.valid.sum()), "frames": len(fit.valid), "marker_rms_mm": fit.marker_rms * 1e3,
                 "model": model.name, "hands_coupled": sorted(hands), "sequence": bool(sequence)}
