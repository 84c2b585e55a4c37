"""The hands verb: stage I (shape and marker offsets, once per subject) and stage II (every frame's pose),
with every check, warning and refusal of `articap hands` and of the pipeline's stage1 and hands stages.

`stage_one(subject, stream)` -> the subject with its new fits; `stage_two(subject, stream)` -> {side: HandFit}.
Both take a loaded Subject and a MarkerStream and touch no file: `articap hands` and the dataset runner
write subject.json, hands.npz and <capture>.mano.npy (articap.pipelines.files.solutions).

Refusals (LayoutError, one line naming subject.json or the capture): a MoSh++ / SOMA layout (MANO vertex ids)
on the open hand; a layout vertex the model does not have; a stored stage I fit for another model or layout;
a hand in the take lacking some of its labels (unless allow_missing); no hand marker seen at all
(NoHandMarkers: the runner makes an object-only sequence of it). Warnings: stage I on fewer frames than
it wants, and a marker RMS far above marker noise.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import replace

from articap.capture.layout import SIDES, check_labels, match_labels
from articap.errors import ArticapError, LayoutError

from .markers import MISSING_HINT

POOR_FIT_RMS = 0.003  # metres: a good fit's marker RMS is near the capture's noise (~0.3-1 mm)

#: a left_fix argument not given: the function decides the left-hand shapedirs fix itself (decide_left_fix)
DECIDE = "decide"


class NoHandMarkers(LayoutError):
    """The capture sees none of the subject's hand markers."""


def hand_labelled(stream, markers: dict):
    """The stream with Vicon "<subject>:<label>" labels renamed to the layout's labels where unambiguous."""
    back = {stream.labels[i]: lab for lab, i in match_labels(list(markers), stream.labels).items()
            if stream.labels[i] != lab}
    return stream.replace(labels=tuple(back.get(s, s) for s in stream.labels)) if back else stream


def decide_left_fix(subject, model=None):
    """The left-hand shapedirs fix for a subject's hands (a LeftShapedirsFix: subject.json's
    "fix_left_shapedirs", else the comparison with the subject's right model, else the heuristic with its
    warning; articap.solvers.model_files), None when the subject has no left-hand markers or its left model is
    not a MANO file. Deciding reads the model files: a run decides once and hands the result on (left_fix= of
    hand_models, stage_one, stage_two and left_fix_record)."""
    from articap.solvers.hand_models import left_shapedirs_fix

    if not any(m["side"] == "left" for m in subject.markers.values()):
        return None
    return left_shapedirs_fix(subject.model if model is None else model, fix_left_shapedirs=subject.fix_left_shapedirs)


def hand_models(subject, sides=SIDES, model=None, *, left_fix=DECIDE) -> dict:
    """{side: LBSModel} in ARCTIC's convention (flat_hand_mean=False: poses relative to the mean hand), from
    `model` (a spec as --model takes it) or the subject's own; a layout the model cannot carry is refused.
    A MANO left hand gets the shapedirs fix `left_fix` holds (decide_left_fix's result for this subject and
    model), decided here when not given."""
    from articap.solvers.hand_layout import layout_markers
    from articap.solvers.hand_models import load_hand_model

    spec = subject.model if model is None else model
    if left_fix is DECIDE:
        left_fix = decide_left_fix(subject, model) if "left" in sides else None
    models = {}
    for side in sides:
        fix = left_fix.applied if side == "left" and left_fix is not None else None   # decided once, above
        models[side] = m = load_hand_model(spec, side, flat_hand_mean=False, fix_left_shapedirs=fix)
        if subject.layout_model is not None and m.name == "open":
            # a MoSh++ / SOMA layout's ids index MANO's (or SMPL-X's) mesh: on the open hand they are other places
            raise LayoutError(f"{subject.path}: its layout {subject.raw.get('layout')!r} holds {subject.layout_model} "
                              "vertex ids, which are not the open hand's: give a MANO model (subject.json \"model\" "
                              "or --model PATH) or inline \"markers\" on the open hand")
        try:
            layout_markers(m, {lab: mk for lab, mk in subject.markers.items() if mk["side"] == side})
        except LayoutError as e:
            raise LayoutError(f"{subject.path}: {e}") from None
    return models


def left_fix_record(subject, model=None, *, left_fix=DECIDE) -> dict | None:
    """sequence.json's "left_shapedirs_fix" for a subject's hands ({"applied", "why"}), None when the subject
    has no left-hand markers or its left model is not a MANO file. left_fix : decide_left_fix's result, when
    decided already."""
    fix = decide_left_fix(subject, model) if left_fix is DECIDE else left_fix
    return None if fix is None else fix.to_dict()


def has_usable_fit(subject, side: str, model_name: str) -> bool:
    """Whether subject.json holds a stage I fit of `side` for this layout and model."""
    return subject.has_fit(side) and subject.fit_layout.get(side) in (None, subject.layout_digest(side)) \
        and subject.fit_model.get(side, model_name) == model_name


def open_fits_stored(subject, sides) -> bool:
    """Whether subject.json alone shows a current stage I fit of every side: fitted on the open hand (which
    needs no file) for exactly this layout, as recorded. Then hand_models would accept the layout (stage I
    did, for the same markers) and has_usable_fit hold, without building a model; False: ask them."""
    def on_open(side):
        spec = subject.model.get(side) if isinstance(subject.model, dict) else subject.model
        return isinstance(spec, str) and spec.strip().lower() == "open"

    return subject.layout_model is None and all(
        on_open(s) and subject.has_fit(s) and subject.fit_model.get(s) == "open"
        and subject.fit_layout.get(s) == subject.layout_digest(s) for s in sides)


def sides_in_take(subject, stream, *, allow_missing: bool = False) -> list[str]:
    """The hands the capture sees (a hand none of whose labels is there is not in this take: one-handed
    trials). A hand in the take must have all its labels, or the fit silently drops fingers: LayoutError
    listing the missing ones with the closest capture labels, or with allow_missing a warning."""
    from articap.solvers.hand_fit import seen_labels

    src = stream.meta.get("source", "capture")
    found = match_labels(list(subject.markers), stream.labels)
    in_take = {m["side"] for lab, m in subject.markers.items() if lab in found}
    wanted = [lab for lab, m in subject.markers.items() if m["side"] in in_take or not in_take]
    lacking = check_labels(wanted, stream.labels, where=src, owner=f"subject {subject.folder.name} (subject.json)",
                           allow_missing=allow_missing, hint=MISSING_HINT)
    if lacking and len(lacking) < len(wanted):
        warnings.warn(f"{src}: markers {lacking} are not in the capture; fitting without them")
    seen = seen_labels(hand_labelled(stream, subject.markers)) & set(subject.markers)
    if not seen:
        some = ", ".join(sorted(subject.markers)[:3])
        raise NoHandMarkers(f"{src}: none of the subject's {len(subject.markers)} hand markers ({some}, ...) is seen "
                            f"in the capture (it has {', '.join(stream.labels[:3])}{', ...' if stream.n_markers > 3 else ''})")
    return [s for s in SIDES if any(m["side"] == s and lab in seen for lab, m in subject.markers.items())]


def stage_one(subject, stream, *, model=None, refit=False, cfg=None, allow_missing: bool = False,
              on_fit=None, left_fix=DECIDE) -> tuple[object, dict]:
    """Stage I of the hands the capture sees that have no stored fit -> (Subject with the fits, {side:
    {"frames", "rms_mm", "seconds"}}). A stored fit for another model or layout is refused (fit it again
    with refit: True for every hand, or a collection of sides). on_fit(subject) is called after each hand's
    fit, so a caller can store it before the next one fails. left_fix : the left-hand shapedirs fix, when
    decided already (decide_left_fix)."""
    from articap.solvers.hand_fit import fit_shape, hand_observations, hand_rig
    from articap.solvers.marker_solve import FitConfig
    from articap.solvers.stage_one import ShapeConfig

    from .markers import measured

    cfg = FitConfig() if cfg is None else cfg
    src = stream.meta.get("source", "capture")
    with warnings.catch_warnings():   # stage II says which markers are missing, once
        warnings.simplefilter("ignore")
        sides = sides_in_take(subject, stream, allow_missing=allow_missing)
    stream = measured(hand_labelled(stream, subject.markers))
    models = hand_models(subject, sides, model, left_fix=left_fix)
    info = {}
    for side in sides:
        again = refit is True or (refit is not False and side in refit)
        if subject.has_fit(side) and not again:
            _check_fit_model(subject, side, models[side])
            continue
        rig = hand_rig(models[side], subject.markers, side)
        t0 = time.perf_counter()
        try:
            rig, i = fit_shape(rig, [hand_observations(stream, rig)], cfg, rates=stream.rate)
        except ArticapError as e:
            raise type(e)(f"{src}: {side} hand: {e}") from None
        subject = subject.with_fit(side, rig.shape, rig.offsets_by_label(), models[side].name)
        info[side] = {"frames": len(i["frames"]), "rms_mm": float(i["rms"]) * 1e3,
                      "seconds": time.perf_counter() - t0}
        if on_fit is not None:
            on_fit(subject)
        wanted = ShapeConfig().min_frames
        if len(i["frames"]) < wanted:
            warnings.warn(f"{src}: {side} hand: stage I had only {len(i['frames'])} usable frames ({wanted} wanted); "
                          f"the shape stored in {subject.path} is weak, fit it again on a longer capture with --refit "
                          "(in a dataset: --force stage1)")
    return subject, info


def stage_two(subject, stream, *, model=None, smooth: int = 0, allow_missing: bool = False,
              fresh=(), left_fix=DECIDE, sequence: bool = True, bridge_s: float = 0.25) -> tuple[dict, dict]:
    """Stage II of every hand the capture sees, with the subject's stored stage I -> ({side: HandFit},
    {side: {"valid", "frames", "marker_rms_mm"}}). A seen hand without a usable stage I fit is refused.
    fresh : the sides whose stage I was fitted on this very capture (a poor fit then is the layout's fault).
    left_fix : the left-hand shapedirs fix, when decided already (decide_left_fix).
    sequence : the sequence estimate of every frame at once after tracking (False: per frame, as tracked).
    bridge_s : with sequence, the longest run of frames with too few markers that the estimate bridges, seconds
        (flagged bridged, not valid; longer runs stay invalid)."""
    from articap.solvers.hand_fit import fit_sequence, hand_observations, hand_rig
    from articap.solvers.marker_solve import FitConfig

    from .markers import measured

    src = stream.meta.get("source", "capture")
    sides = sides_in_take(subject, stream, allow_missing=allow_missing)
    stream = measured(hand_labelled(stream, subject.markers))
    fitted = subject.fitted()
    bridge = int(float(bridge_s) * stream.rate + 1e-9) if sequence and bridge_s > 0 else 0   # whole frames
    cfg = replace(FitConfig(), smooth_passes=int(smooth), sequence=bool(sequence), bridge=bridge)
    fits, stats = {}, {}
    for side, m in hand_models(subject, sides, model, left_fix=left_fix).items():
        if side not in fitted:
            raise LayoutError(f"{subject.path}: the {side} hand has no stage I fit; run stage I first")
        _check_fit_model(subject, side, m)
        try:
            rig = hand_rig(m, subject.markers, side, shape=fitted[side]["shape"], offsets=fitted[side]["offsets"])
        except ArticapError as e:  # e.g. a stored shape of the wrong length for this model
            raise type(e)(f"{subject.path}: {e}") from None
        fits[side] = fit = fit_sequence(rig, hand_observations(stream, rig), cfg, side)
        stats[side] = {"valid": int(fit.valid.sum()), "frames": len(fit.valid),
                       "marker_rms_mm": float(fit.marker_rms) * 1e3,
                       "bridged": 0 if fit.bridged is None else int(fit.bridged.sum())}
        if fit.marker_rms > POOR_FIT_RMS:
            why = ("check the layout's vertex ids and offsets" if side in fresh else
                   "the stored stage I fit may be another person's (--refit)")
            warnings.warn(f"{src}: {side} hand: marker RMS {fit.marker_rms * 1e3:.1f} mm is far above marker noise; "
                          f"{why}, and that the capture's labels are this subject's")
    return fits, stats


def _check_fit_model(subject, side: str, model) -> None:
    """A stored stage I fit is used only with the model and the layout it was fitted for (a MANO shape on
    the open hand, or an offset fitted for another vertex, would be silently wrong)."""
    from articap.solvers.hand_models import load_hand_model

    digest = subject.fit_layout.get(side)
    if digest is not None and digest != subject.layout_digest(side):
        raise LayoutError(f"{subject.path}: the {side} hand's markers (vertex ids, offsets or labels) changed since its "
                          "stored stage I fit; add --refit to fit it again for this layout")
    stored = subject.fit_model.get(side)
    if stored is None:  # written before fit_model was recorded: fitted with the subject's own model
        try:   # only the name is wanted: the left-hand fix is not decided (nor warned about) again
            stored = load_hand_model(subject.model, side, fix_left_shapedirs=False).name
        except ArticapError:
            stored = f"the subject's model ({subject.model!r})"
    if stored != model.name:
        raise LayoutError(f"{subject.path}: the {side} hand's stored stage I fit is for model {stored}, this run uses "
                          f"{model.name}; add --refit to fit it (and store it) for {model.name}")
