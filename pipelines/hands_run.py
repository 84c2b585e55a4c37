"""`articap hands` as a function: stage I (shape, marker offsets) when the subject has no usable fit for a
hand, stored in subject.json right away, then stage II on every frame, and the outputs written.

Outputs: OUT/hands.npz (per side <side>_rot, _pose, _trans, _shape, _joints, _valid, _fitting_err metres)
and OUT/<capture stem>.mano.npy (ARCTIC's pickled dict; fitting_err in millimetres there, as in ARCTIC's
files), both atomically, then OUT/sequence.json (articap.pipelines.sequences: keeps the object an object run
of the same capture put there; another capture's sequence.json is refused before any fitting). A stored fit is reused only with the model and the layout it was fitted for.
A MANO left hand's shapedirs fix (subject.json "fix_left_shapedirs", else compared with the right model) is
recorded in sequence.json ("left_shapedirs_fix") and in the result ("left_fix").
"""
from __future__ import annotations

import os
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from articap.capture.formats import read_markers
from articap.capture.formats.atomic import atomic_paths
from articap.capture.layout import SIDES, check_labels, match_labels
from articap.errors import ArticapError, LayoutError
from articap.solvers.hand_layout import layout_markers
from articap.solvers.hand_models import left_shapedirs_fix, load_hand_model
from articap.solvers.marker_solve import FitConfig
from articap.solvers.stage_one import ShapeConfig

from .project_files import read_subject, write_subject
from .provenance import capture_provenance, check_same_capture, file_sha256
from .sequences import KEEP, check_sequence_output, update_sequence
from .stages import hand_labelled

POOR_FIT_RMS = 0.003  # metres: a good fit's marker RMS is near the capture's noise (~0.3-1 mm)


def run_hands(subject_dir, capture, out, *, model=None, refit: bool = False, smooth: int = 0,
              allow_missing: bool = False, export_rate: float | None = None) -> dict:
    """The command as a function: returns {"fits": {side: HandFit}, "stage1": {side: info or None},
    "absent": [sides of the subject with no marker seen], "subject": Subject (updated), "stream",
    "written": [paths]}.

    allow_missing : fit without subject.json markers the capture lacks (else an error naming them, with the
    closest capture labels) ; export_rate : Hz of the .mano.npy (None: the capture's).
    subject.json is rewritten (atomically) right after each hand's stage I, so a later failure keeps it."""
    # looked up at each call, not at import (tests stand in for the solvers)
    from articap.solvers.hand_fit import fit_sequence, fit_shape, hand_observations, hand_rig, seen_labels

    subject = read_subject(subject_dir)
    out = Path(out)
    _check_out(out)
    stem = Path(capture).stem
    check_sequence_output(out, stem)   # another capture's folder: refuse before any fitting
    spec = model if model is not None else subject.model
    sides = [s for s in SIDES if any(m["side"] == s for m in subject.markers.values())]
    models = {}
    # None: no MANO left hand (the open hand has no shapedirs fix)
    left_fix = left_shapedirs_fix(spec, fix_left_shapedirs=subject.fix_left_shapedirs) if "left" in sides else None
    for side in sides:
        # ARCTIC's convention: poses relative to the mean hand (MANO's hands_mean, the open hand's relaxed pose)
        models[side] = load_hand_model(spec, side, flat_hand_mean=False,
                                       fix_left_shapedirs=left_fix.applied if side == "left" and left_fix else None)
        if subject.layout_model is not None and models[side].name == "open":
            # a MoSh++ / SOMA layout's ids index MANO's (or SMPL-X's) mesh: on the open hand they are other places
            raise LayoutError(f"{subject.path}: its layout {subject.raw.get('layout')!r} holds {subject.layout_model} "
                              "vertex ids, which are not the open hand's: give a MANO model (subject.json \"model\" "
                              "or --model PATH) or inline \"markers\" on the open hand")
        own = {lab: m for lab, m in subject.markers.items() if m["side"] == side}
        try:
            layout_markers(models[side], own)
        except LayoutError as e:
            raise LayoutError(f"{subject.path}: {e}") from None
    if export_rate is not None and not export_rate > 0:
        raise ArticapError(f"--rate must be > 0 Hz, got {export_rate:g}")
    raw = read_markers(capture)
    # a hand with none of its labels in the capture is not in this take (one-handed trials): skipped and
    # reported below; a hand with some of them must have all, or the fit silently drops fingers
    found = match_labels(list(subject.markers), raw.labels)
    in_take = {m["side"] for lab, m in subject.markers.items() if lab in found}
    check_labels([lab for lab, m in subject.markers.items() if m["side"] in in_take or not in_take], raw.labels,
                 where=str(capture), owner=f"subject {subject.folder.name} (subject.json)", allow_missing=allow_missing)
    stream = hand_labelled(raw, subject.markers)
    check_sequence_output(out, stem, stream.n_frames)
    prov = capture_provenance(stream, capture, entity=f"subject:{subject.folder.name}", digest=file_sha256(capture))
    check_same_capture(out, prov, stem=stem)   # another capture's object.npz or hands.npz: before any fitting
    present = seen_labels(stream) & set(subject.markers)
    if not present:
        some = ", ".join(sorted(subject.markers)[:3])
        raise LayoutError(f"{capture}: none of the subject's {len(subject.markers)} hand markers ({some}, ...) "
                          f"is seen in the capture (it has {', '.join(stream.labels[:3])}"
                          f"{', ...' if stream.n_markers > 3 else ''})")
    fitted = {} if refit else subject.fitted()
    cfg = replace(FitConfig(), smooth_passes=int(smooth))
    fits, stage1, absent, written = {}, {}, [], []
    for side in sides:
        own = [lab for lab, m in subject.markers.items() if m["side"] == side]
        if not set(own) & present:
            absent.append(side)
            continue
        prev = fitted.get(side) or {}
        if prev.get("shape") is not None:
            _check_fit_model(subject, side, models[side], model)
        try:
            rig = hand_rig(models[side], subject.markers, side, shape=prev.get("shape"), offsets=prev.get("offsets"))
        except ArticapError as e:  # e.g. a stored shape of the wrong length for this model
            raise type(e)(f"{subject.path}: {e}") from None
        obs = hand_observations(stream, rig)
        info = None
        if prev.get("shape") is None:
            t0 = time.perf_counter()
            try:
                rig, info = fit_shape(rig, [obs], cfg)
            except ArticapError as e:
                raise type(e)(f"{capture}: {side} hand: {e}") from None
            info["seconds"] = time.perf_counter() - t0
            subject = subject.with_fit(side, rig.shape, rig.offsets_by_label(), models[side].name)
            if subject.path not in written:
                written.append(subject.path)
            write_subject(subject)  # now: stage II of this or the other hand failing must not lose it
            wanted = ShapeConfig().n_frames
            if len(info["frames"]) < wanted:
                warnings.warn(f"{capture}: {side} hand: stage I had only {len(info['frames'])} usable frames "
                              f"({wanted} wanted); the shape stored in {subject.path} is weak, fit it again on a "
                              "longer capture with --refit")
        fits[side] = fit_sequence(rig, obs, cfg, side)
        stage1[side] = info
        if fits[side].marker_rms > POOR_FIT_RMS:
            why = ("the stored stage I fit may be another person's (--refit)" if info is None else
                   "check the layout's vertex ids and offsets")
            warnings.warn(f"{capture}: {side} hand: marker RMS {fits[side].marker_rms * 1e3:.1f} mm is far above "
                          f"marker noise; {why}, and that the capture's labels are this subject's")
    npz, mano = save_hands(out, stem, fits, provenance=prov, export_rate=export_rate)
    written += [npz, mano]
    left_fix = left_fix if "left" in fits else None   # what hands.npz's left hand was fitted with
    written.append(update_sequence(out, name=stem, rate=stream.rate, first_frame=stream.first_frame,
                                   frames=stream.n_frames, subject_dir=subject.path.parent,
                                   hand_model="subject" if model is None else model, object_dir=KEEP,
                                   left_shapedirs_fix=None if left_fix is None else left_fix.to_dict()))
    return {"fits": fits, "stage1": stage1, "absent": absent, "subject": subject, "written": written,
            "min_markers": cfg.min_markers, "stream": stream, "left_fix": left_fix}


def save_hands(out_dir, stem: str, fits: dict, *, provenance: dict | None = None,
               export_rate: float | None = None) -> tuple[Path, Path]:
    """Write OUT/hands.npz (per side <side>_rot, _pose, _trans, _shape, _joints, _valid, _fitting_err metres;
    capture = stem; the provenance keys when given) and OUT/<stem>.mano.npy (ARCTIC's pickled dict,
    fitting_err in mm), both or neither. fits : {side: HandFit}. export_rate : Hz of the .mano.npy
    (articap.pipelines.arctic_rate, slerp), needing provenance["rate"]; None keeps the capture's rate."""
    out = Path(out_dir)
    arrays = {}
    for side, fit in fits.items():
        arrays.update({f"{side}_rot": fit.rot, f"{side}_pose": fit.pose, f"{side}_trans": fit.trans,
                       f"{side}_shape": fit.shape, f"{side}_joints": fit.joints, f"{side}_valid": fit.valid,
                       f"{side}_fitting_err": fit.fitting_err})
    arctic = {side: fit.to_arctic() for side, fit in fits.items()}
    if export_rate is not None:
        from .arctic_rate import resample_mano

        if provenance is None:
            raise ArticapError(f"{out}: resampling to {export_rate:g} Hz needs the capture's rate (provenance)")
        arctic = resample_mano(arctic, float(provenance["rate"]), export_rate)
    npz = out / "hands.npz"
    mano = out / f"{stem}.mano.npy"
    try:
        # both written before either is renamed into place: a failure leaves the old pair, never a mixed one
        with atomic_paths(npz, mano) as (tmp_npz, tmp_mano):
            with open(tmp_npz, "wb") as fh:
                np.savez(fh, capture=np.array(stem), **arrays, **(provenance or {}))
            with open(tmp_mano, "wb") as fh:
                np.save(fh, np.array(arctic, dtype=object), allow_pickle=True)
    except OSError as e:  # disk full, permissions: no half file is left (atomic), say which
        raise ArticapError(f"{out}: cannot write the outputs ({e.strerror or e})") from None
    return npz, mano


def _check_out(out) -> None:
    """Fail before any fitting when the output folder cannot be made or written."""
    if out.exists() and not out.is_dir():
        raise ArticapError(f"{out}: --out must be a folder, this is an existing file")
    p = out
    while not p.exists():
        p = p.parent
    if not p.is_dir():
        raise ArticapError(f"{out}: cannot make this folder, {p} is a file")
    if not os.access(p, os.W_OK | os.X_OK):
        raise ArticapError(f"{out}: cannot write there ({p} is not writable)")


def _check_fit_model(subject, side: str, model, override) -> None:
    """A stored stage I fit is reused only with the model and the layout it was fitted for (a MANO shape on
    the open hand, or an offset fitted for another vertex, would be silently wrong)."""
    digest = subject.fit_layout.get(side)
    if digest is not None and digest != subject.layout_digest(side):
        raise LayoutError(f"{subject.path}: the {side} hand's markers (vertex ids, offsets or labels) changed since its "
                          "stored stage I fit; add --refit to fit it again for this layout")
    stored = subject.fit_model.get(side)
    if stored is None:  # written before fit_model was recorded: fitted with the subject's own model
        if override is None:
            return
        try:   # only the name is wanted: the left-hand fix is not decided (nor warned about) again
            stored = load_hand_model(subject.model, side, fix_left_shapedirs=False).name
        except ArticapError:
            stored = f"the subject's model ({subject.model!r})"
    if stored != model.name:
        raise LayoutError(f"{subject.path}: the {side} hand's stored stage I fit is for model {stored}, this run uses "
                          f"{model.name}; add --refit to fit it (and store it) for {model.name}")
