"""The label verb: a raw capture's anonymous trajectories (Vicon's `*12`, Qualisys' unnamed, Motive's
`Unlabeled 1234`, MCAP point clouds) become the object's and the hands' markers, with every check, warning
and refusal of `articap label` and of the pipeline's label stage.

`label_capture(stream, obj, calib, subject)` -> (labelled MarkerStream, report dict); it touches no file.
Candidates are the anonymous columns and those already named as one of our markers (kept where the geometry
agrees, a swap fixed where it does not); columns named as anything else (another subject's markers, a body)
are never taken. The labelled stream holds our markers under our labels, then the other named columns as
they were, then what is left of the anonymous ones (the samples nobody could claim: ghosts, markers left
out), so nothing the capture saw is dropped.
"""
from __future__ import annotations

import warnings

import numpy as np

from articap.capture.anonymous import anonymous_columns
from articap.errors import ArticapError, MarkerDataError

REPORT_FILE = "labels.json"


def needs_labelling(stream) -> bool:
    """A capture with unlabelled trajectories (the label stage runs on it by itself)."""
    return len(anonymous_columns(stream)) > 0


def entities(obj, calib, subject, *, left_fix=None, body=False):
    """The labeller's view of the take: (RigidPart per object part, Hinge or none, HandEntity per hand and one for
    the subject's body when subject.json has one and `body`: off by default, it labels both ways, twice the time)."""
    from articap.solvers.hand_fit import hand_rig
    from articap.solvers.label_hands import hand_entity
    from articap.solvers.labelling import Hinge, RigidPart

    from .hands import DECIDE, hand_models

    parts = [] if obj is None else [
        RigidPart(f"{obj.name}:{p}", tuple(obj.labels_of(p)), obj.marker_positions[obj.part_mask(p)])
        for p in ("base", "moving") if obj.part_mask(p).any()]
    hinges = []
    if obj is not None and not obj.is_rigid and len(parts) == 2:
        axis = (calib.axis_point, calib.axis_direction) if calib is not None else obj.axis
        if axis is not None:
            d = np.asarray(axis[1], float)
            seen = np.asarray(calib.angles, float) if calib is not None else np.zeros(0)
            seen = seen[np.isfinite(seen)]
            # the calibration's range, widened by 20 degrees each way (the full turn when unknown)
            span = (float(seen.min()) - 0.35, float(seen.max()) + 0.35) if len(seen) else (-np.pi, np.pi)
            hinges.append(Hinge(parts[0].name, parts[1].name, np.asarray(axis[0], float), d / np.linalg.norm(d),
                                span))
    hands = []
    if subject is not None and subject.markers:
        sides = sorted({m["side"] for m in subject.markers.values()})
        models = hand_models(subject, sides, left_fix=DECIDE if left_fix is None else left_fix)
        fitted = subject.fitted()
        unfitted = [s for s in sides if s not in fitted]
        if unfitted:
            warnings.warn(f"{subject.path}: the {' and '.join(unfitted)} hand has no stage I fit: labelling "
                          "predicts its markers from the layout's mean shape (fit stage I on a labelled capture first)")
        for side in sides:
            prev = fitted.get(side, {})
            rig = hand_rig(models[side], subject.markers, side, shape=prev.get("shape"), offsets=prev.get("offsets"))
            hands.append(hand_entity(rig, f"hand:{side}", fitted=side in fitted))
    if subject is not None and subject.body is not None and subject.body.markers and body:
        hands.append(body_entity(subject))
    return parts, hinges, hands


def body_entity(subject):
    """The labeller's view of the subject's body: its rig (articap.solvers.body_fit) with the shape and marker
    offsets of its stage I (the layout's mean shape, with a warning, before one)."""
    from articap.solvers.label_hands import BODY_SETTINGS, rig_entity

    from .body import _rig

    fitted = subject.body.shape is not None
    _, brig = _rig(subject, fitted=fitted)
    if not fitted or not subject.body.has_fit(brig.model.name):
        if fitted:
            _, brig = _rig(subject, fitted=False)
        warnings.warn(f"{subject.path}: the body has no stage I fit for this model and layout: labelling predicts "
                      "its markers from the layout's mean shape (fit stage I on a labelled capture first)")
    return rig_entity(brig.rig, "body", BODY_SETTINGS)


def label_if_raw(stream, obj=None, subject=None, *, wanted=()):
    """A capture that stage I or the calibration reads, labelled first when it is raw: it has unlabelled trajectories
    and lacks some of the `wanted` labels by name (a capture whose markers are all named is read as it is, its
    stray anonymous trajectories ignored) -> (stream, label report or None). The hands are predicted from the
    layout's mean shape here (stage I is what this capture is for)."""
    from articap.capture.layout import match_labels

    wanted = list(wanted)
    if not needs_labelling(stream) or len(match_labels(wanted, stream.labels)) == len(wanted):
        return stream, None
    from articap.solvers.label_assign import LabelConfig

    with warnings.catch_warnings():   # no stage I fit yet: expected, this capture is the one it is made from
        warnings.filterwarnings("ignore", message=".*has no stage I fit.*")
        # the mean shape's labels are 2-3 % wrong: trajectory identity would lock their mistakes in
        return label_capture(stream, obj, None, subject, config=LabelConfig(identity=False))


def label_capture(stream, obj, calib=None, subject=None, *, config=None, left_fix=None, body=False):
    """Label a capture (module docstring) -> (MarkerStream, report dict: articap.solvers.label_report). obj None:
    the subject's hands alone (a range-of-motion capture). body : the subject's body markers labelled too (entities;
    forward and backward in time, RigSettings.both_ways)."""
    from articap.capture.layout import match_labels
    from articap.solvers.label_assign import LabelConfig
    from articap.solvers.label_report import label_report
    from articap.solvers.labelling import label_points

    src = stream.meta.get("source", "capture")
    if obj is None and (subject is None or not subject.markers):
        raise MarkerDataError(f"{src}: neither an object nor a subject's hand markers: nothing to label it by")
    if obj is not None and not obj.has_markers:
        raise MarkerDataError(f"{src}: object {obj.name} has no markers in object.json: nothing to label it by")
    parts, hinges, hands = entities(obj, calib, subject, left_fix=left_fix, body=body)
    ours = [lab for e in (*parts, *hands) for lab in e.labels]
    named = match_labels(ours, stream.labels, subject=None if obj is None else obj.name)
    anon = anonymous_columns(stream)
    cand = np.array(sorted(set(anon.tolist()) | set(named.values())), int)
    if not len(cand):
        raise MarkerDataError(f"{src}: no unlabelled trajectory and none of the object's or subject's markers: "
                              "nothing to label")
    pos = np.where(stream.visible[:, cand, None], stream.positions[:, cand], np.nan)
    where = {int(c): i for i, c in enumerate(cand)}
    prior = np.full((stream.n_frames, len(ours)), -1, int)
    for k, lab in enumerate(ours):
        if lab in named:
            i = where[named[lab]]
            prior[stream.visible[:, named[lab]], k] = i
    lab = label_points(pos, parts, hinges, hands, prior=prior, cfg=config or LabelConfig())
    report = label_report(lab, [stream.labels[c] for c in cand], prior, rate=stream.rate)
    out = _labelled_stream(stream, lab, pos, cand, ours)
    if not report["totals"]["labelled"]:
        what = [] if obj is None else [f"object {obj.name}'s {len(obj.marker_labels)} markers"]
        what += [f"the subject's {len(subject.markers)} hand markers"] if hands else []
        raise MarkerDataError(f"{src}: labelling found none of {' nor of '.join(what)} in any frame: is it this "
                              "take's " + ("object (and subject)?" if obj is not None else "subject?"))
    lost = [p for p, n in report["parts"].items() if n == 0]
    if lost:
        warnings.warn(f"{src}: part {', '.join(lost)} was found in no frame (too few of its markers seen, or "
                      "its markers' geometry differs from object.json's)")
    return out, report


def _labelled_stream(stream, lab, pos, cand, ours):
    """Our markers under our labels, the other named columns as they were, the unclaimed anonymous samples."""
    mine = lab.positions(pos)
    left = pos.copy()
    t, k = np.nonzero(lab.column >= 0)
    left[t, lab.column[t, k]] = np.nan
    keep = np.isfinite(left[..., 0]).any(0)
    other = np.setdiff1d(np.arange(stream.n_markers), cand)
    other_pos = np.where(stream.visible[:, other, None], stream.positions[:, other], np.nan)
    positions = np.concatenate([mine, other_pos, left[:, keep]], axis=1)
    labels = (*ours, *(stream.labels[i] for i in other), *(stream.labels[cand[i]] for i in np.flatnonzero(keep)))
    taken = set(ours)
    clash = [s for s in labels[len(ours):] if s in taken]
    if clash:   # a column named like one of ours that labelling did not take (e.g. a prefixed twin)
        raise ArticapError(f"{stream.meta.get('source', 'capture')}: columns {clash} would be written twice")
    from articap.capture.stream import MarkerStream

    return MarkerStream(positions, labels=labels, rate=stream.rate, first_frame=stream.first_frame,
                        meta={**stream.meta, "labelled": True})


def summary_lines(report: dict, *, most: int = 8) -> list[str]:
    """The label report as printed lines: the totals, the parts found, the markers with the most left out."""
    tot, T = report["totals"], report["frames"]
    lines = [f"labelled {tot['labelled']} samples over {T} frames: {tot['kept']} kept from the input's labels, "
             f"{tot['swaps_fixed']} swaps fixed, {tot['pieces_joined']} pieces joined, {tot['left_out']} samples "
             "left out"]
    for part, n in report["parts"].items():
        lines.append(f"  {part}: found in {n}/{T} frames")
    worst = sorted(report["markers"].items(), key=lambda kv: -sum(kv[1]["left_out"].values()))[:most]
    for label, m in worst:
        if not m["left_out"]:
            break
        why = ", ".join(f"{n} {reason}" for reason, n in m["left_out"].items())
        lines.append(f"  {label}: {m['labelled']} labelled, left out {why}")
    return lines


def output_path(capture, out):
    """Where `articap label CAPTURE --out OUT` writes: OUT itself when it names a .c3d or .mcap file, else a file
    in folder OUT named after the capture, in the capture's format (C3D for a format articap does not write)."""
    from pathlib import Path

    capture, out = Path(capture), Path(out)
    if out.suffix.lower() in (".c3d", ".mcap"):
        return out
    if out.suffix:
        raise ArticapError(f"--out {out}: articap writes labelled captures as .c3d or .mcap (or give a folder)")
    ext = capture.suffix.lower() if capture.suffix.lower() in (".c3d", ".mcap") else ".c3d"
    return out / f"{capture.stem}{ext}"


def label_file(capture, object_dir, *, out, subject_dir=None, topic=None, body=False) -> dict:
    """`articap label`: read the capture, object.json (+ calib.json) and subject.json, label, write the labelled
    capture and its report (<out>.labels.json) -> {"written": [paths], "report", "stream", "path"}. body : the
    subject's body markers too (subject.json's "body", its stage I fit predicting them)."""
    import json
    from pathlib import Path

    from articap.capture.formats import read_markers, write_markers
    from articap.capture.formats.atomic import write_text
    from articap.pipelines.files.project import load_calibration, load_object, read_subject

    obj = load_object(object_dir, meshes=False)
    calib = load_calibration(object_dir, obj) if not obj.is_rigid else None
    subject = read_subject(subject_dir, hands_optional=True) if subject_dir is not None else None
    if body and (subject is None or subject.body is None or not subject.body.markers):
        raise ArticapError(f"--body: {subject_dir or 'no --subject'}: subject.json has no body markers to label")
    stream = read_markers(capture, topic=topic)
    path = output_path(capture, out)
    if path.resolve() == Path(capture).resolve():
        raise ArticapError(f"--out {path}: is the capture itself; write the labelled capture beside it")
    labelled, report = label_capture(stream, obj, calib, subject, body=body)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_markers(labelled.replace(meta={**labelled.meta, "source": str(capture)}), path)
    rep = path.with_name(path.name + ".labels.json")
    write_text(rep, json.dumps(report, indent=1) + "\n")
    return {"written": [path, rep], "report": report, "stream": labelled, "path": path}
