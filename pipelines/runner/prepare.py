"""What a dataset does once per object and once per subject, before their sequences: the object's axis
calibration (calib.json, unless rigid, declared or already there) and the subject's stage I (stored in
subject.json), each through its verb's operation; a raw calibration or range-of-motion capture is labelled first
(articap.pipelines.operations.label.label_if_raw)."""
from __future__ import annotations

import contextlib
import time
from pathlib import Path

from articap.errors import ArticapError
from articap.pipelines.runner.dataset import Dataset, DatasetError, subject_calibration

# -- once per object and per subject ----------------------------------------------------------------

def prepare_object(dataset: Dataset, name: str, *, force: bool = False, capture=None, rest_frame=None,
                   topic=None) -> dict:
    """Calibrate an object's axis when it needs one (articap.pipelines.operations.calibrate) -> {"object",
    "status", "reason", "seconds", "calibration" (None when nothing ran), "frames"}. capture : instead of
    the one articap.toml names."""
    from articap.capture.formats import read_markers
    from articap.pipelines.files.project import load_calibration, load_object, save_calibration

    if name not in dataset.objects:
        raise DatasetError(f"{dataset.root}: no object {name!r} (the dataset has {', '.join(dataset.objects) or 'none'})")
    ent = dataset.objects[name]
    t0 = time.perf_counter()
    obj = load_object(ent.folder, meshes=False)   # whether calib.json is current: the markers, not the meshes
    row = {"object": name, "status": "up to date", "seconds": 0.0, "calibration": None, "frames": 0}
    if obj.is_rigid:
        return {**row, "reason": "rigid: no axis to calibrate"}
    if not force:
        with contextlib.suppress(ArticapError):
            if load_calibration(ent.folder, obj) is not None:
                return {**row, "reason": "has its calibration"}
    obj = load_object(ent.folder)
    capture = ent.calibration if capture is None else Path(capture)
    if capture is None:
        raise DatasetError(f"{dataset.root}: object {name} has no calib.json and no calibration capture "
                           f"([objects.{name}] calibration = \"captures/<subject>/{name}_calib.c3d\")")
    from articap.pipelines.operations.calibrate import calibrate

    stream = read_markers(capture, topic=topic)
    cal = calibrate(obj, stream, rest_frame=rest_frame, max_rms_mm=dataset.settings["calibration_max_rms_mm"],
                    allow_missing=dataset.settings["allow_missing_markers"], folder=ent.folder)
    save_calibration(ent.folder, cal)
    return {**row, "status": "done", "seconds": time.perf_counter() - t0, "calibration": cal,
            "frames": stream.n_frames, "reason": f"axis from {capture.name}, RMS {cal.rms_mm:.3f} mm"}


def prepare_subject(dataset: Dataset, name: str, *, force: bool = False) -> dict:
    """Stage I of a subject's hands when not stored yet (articap.pipelines.operations.hands.stage_one),
    stored in subject.json after each hand -> {"subject", "status", "reason", "seconds"}."""
    from articap.pipelines.files.project import read_subject

    ent = dataset.subjects[name]
    t0 = time.perf_counter()
    subject = read_subject(ent.folder, hands_optional=True)
    body = _prepare_body(dataset, name, subject, force=force)
    if body is not None:
        subject = read_subject(ent.folder, hands_optional=True)
    row = _prepare_hands(dataset, name, subject, force=force, t0=t0)
    if body is not None:
        row = {**row, "status": "done", "reason": f"{row['reason']}; {body}", "seconds": time.perf_counter() - t0}
    return row


def _prepare_body(dataset: Dataset, name: str, subject, *, force: bool) -> str | None:
    """Stage I of the subject's body (articap.pipelines.operations.body) when subject.json has a body entry
    without a fit for its model and layout, stored in subject.json -> what was done, or None."""
    from articap.capture.formats import read_markers
    from articap.pipelines.files.project import write_subject
    from articap.pipelines.operations.body import stage_one

    if subject.body is None:
        return None
    if not force and subject.body.shape is not None and subject.body.fit_layout == subject.body.layout_digest():
        return None   # recorded for this layout; stage II checks the model again
    capture = subject_calibration(dataset, name)
    try:
        fitted, info = stage_one(subject, read_markers(capture), refit=force)
    except ArticapError as e:
        raise DatasetError(f"subject {name}: {e}") from None
    if info is None:
        return None
    write_subject(fitted)
    return f"body stage I on {capture.name}: {info['frames']} frames rms {info['rms_mm']:.2f} mm"


def _prepare_hands(dataset: Dataset, name: str, subject, *, force: bool, t0: float) -> dict:
    """prepare_subject's hands: stage I of the hands lacking a fit."""
    from articap.capture.formats import read_markers
    from articap.pipelines.files.project import write_subject
    from articap.pipelines.operations.hands import (
        NoHandMarkers,
        hand_models,
        has_usable_fit,
        open_fits_stored,
        stage_one,
    )

    if not subject.markers:
        return {"subject": name, "status": "up to date", "seconds": 0.0,
                "reason": "subject.json has no hand markers: its sequences are object-only"}
    sides = {m["side"] for m in subject.markers.values()}
    if not force and open_fits_stored(subject, sorted(sides)):   # known from subject.json: no hand model built
        stale = set()
    else:
        stale = {s for s, m in hand_models(subject, sorted(sides)).items() if not has_usable_fit(subject, s, m.name)}
    if not force and not stale:
        return {"subject": name, "status": "up to date", "reason": "stage I stored in subject.json", "seconds": 0.0}
    from articap.pipelines.operations.label import label_if_raw

    capture = subject_calibration(dataset, name)
    stream, _ = label_if_raw(read_markers(capture), None, subject, wanted=list(subject.markers))   # a raw ROM take
    try:   # a stored fit of another layout or model is stale: the runner fits it again
        _, info = stage_one(subject, stream, refit=force or stale, on_fit=write_subject,
                            allow_missing=dataset.settings["allow_missing_markers"])
    except NoHandMarkers as e:
        raise DatasetError(f"subject {name}: stage I: {e}") from None
    if not info:   # the hands still lacking a fit are not in this capture: their sequences will say so
        return {"subject": name, "status": "up to date", "seconds": 0.0,
                "reason": f"{capture.name} sees no hand that lacks a stage I fit"}
    what = ", ".join(f"{s} {i['frames']} frames rms {i['rms_mm']:.2f} mm" for s, i in info.items())
    return {"subject": name, "status": "done", "reason": f"stage I on {capture.name}: {what}",
            "seconds": time.perf_counter() - t0}
