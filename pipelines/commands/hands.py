"""`articap hands SUBJECT_DIR CAPTURE --out DIR [--model open|PATH]`: fit the hand model to the hand markers.

Runs stage I (shape and marker offsets) when the subject has no fitted shape for a hand yet and stores
it in subject.json right away (with the model and a digest of the layout it belongs to: a stored fit is
reused only with both unchanged, else --refit), then stage II on every frame. Writes DIR/hands.npz (per
side <side>_rot, _pose, _trans, _shape, _joints, _valid, _fitting_err metres) and DIR/<capture
stem>.mano.npy (ARCTIC's pickled dict; fitting_err in millimetres there, as in ARCTIC's files), both
atomically, and prints each hand's marker RMS, valid frames and the runs of invalid ones. A hand none of
whose markers is ever seen is skipped; Vicon "<subject>:<label>" labels match the layout's.
"""
from __future__ import annotations

POOR_FIT_RMS = 0.003  # metres: a good fit's marker RMS is near the capture's noise (~0.3-1 mm)

HELP = "fit hand models to a capture's hand markers (stage I once per subject, then every frame)"


def add_arguments(parser) -> None:
    parser.add_argument("subject", metavar="SUBJECT_DIR", help="subject folder holding subject.json")
    parser.add_argument("capture", metavar="CAPTURE", help="capture file (.c3d, .mcap)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--model", default=None, metavar="open|PATH",
                        help="hand model: 'open' or a MANO file/folder (default: the subject's)")
    parser.add_argument("--refit", action="store_true", help="run stage I again even if the subject has a shape")
    parser.add_argument("--smooth", type=_sweeps, default=0, metavar="N", help="temporal smoothing sweeps (default 0)")


def _sweeps(text: str) -> int:
    import argparse

    try:
        n = int(text)
    except ValueError:
        n = -1
    if not 0 <= n <= 100:
        raise argparse.ArgumentTypeError(f"expected a whole number 0..100, got {text!r}")
    return n


def run(args) -> int:
    result = run_hands(args.subject, args.capture, args.out, model=args.model, refit=args.refit,
                       smooth=args.smooth)
    for side, fit in result["fits"].items():
        n = len(fit.valid)
        info = result["stage1"].get(side)
        if info is not None:
            extra = f"; stage I on {len(info['frames'])} frames, rms {info['rms'] * 1e3:.2f} mm, {info['seconds']:.1f} s"
        else:
            extra = "; stage I skipped: shape and marker offsets from subject.json (--refit to fit them again)"
        print(f"{side} hand: marker RMS {fit.marker_rms * 1e3:.2f} mm, valid frames {int(fit.valid.sum())}/{n}{extra}")
        if not fit.valid.all():
            print(f"{side} hand: invalid frames (fewer than {result['min_markers']} markers seen; NaN in the outputs): "
                  f"{_runs(~fit.valid)}")
    for side in result["absent"]:
        print(f"{side} hand: none of its markers is seen in the capture; not fitted")
    for path in result["written"]:
        print(f"wrote {path}")
    return 0


def _runs(mask, most: int = 8) -> str:
    """'3, 40-79, 100-119' for the True runs of a (T,) bool mask (row numbers), the first `most` of them."""
    import numpy as np

    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    runs = [f"{a}" if b - a == 1 else f"{a}-{b - 1}" for a, b in zip(edges[::2], edges[1::2])]
    return ", ".join(runs[:most]) + (f", ... ({len(runs)} runs)" if len(runs) > most else "")


def _check_out(out) -> None:
    """Fail before any fitting when the output folder cannot be made or written."""
    import os

    from articap.errors import ArticapError

    if out.exists() and not out.is_dir():
        raise ArticapError(f"{out}: --out must be a folder, this is an existing file")
    p = out
    while not p.exists():
        p = p.parent
    if not p.is_dir():
        raise ArticapError(f"{out}: cannot make this folder, {p} is a file")
    if not os.access(p, os.W_OK | os.X_OK):
        raise ArticapError(f"{out}: cannot write there ({p} is not writable)")


def run_hands(subject_dir, capture, out, *, model=None, refit: bool = False, smooth: int = 0) -> dict:
    """The command as a function: returns {"fits": {side: HandFit}, "stage1": {side: info or None},
    "absent": [sides of the subject with no marker seen], "subject": Subject (updated), "written": [paths]}.

    subject.json is rewritten (atomically) right after each hand's stage I, so a later failure keeps it."""
    import time
    import warnings
    from dataclasses import replace
    from pathlib import Path

    import numpy as np

    from articap.capture.formats import read_markers
    from articap.capture.formats.atomic import atomic_path
    from articap.errors import ArticapError, LayoutError
    from articap.pipelines.subject import read_subject, write_subject
    from articap.solvers.hand_fit import SIDES, fit_sequence, fit_shape, hand_observations, hand_rig, seen_labels
    from articap.solvers.hand_layout import layout_markers
    from articap.solvers.hand_models import load_hand_model
    from articap.solvers.marker_solve import FitConfig
    from articap.solvers.stage_one import ShapeConfig

    subject = read_subject(subject_dir)
    out = Path(out)
    _check_out(out)
    spec = model if model is not None else subject.model
    sides = [s for s in SIDES if any(m["side"] == s for m in subject.markers.values())]
    models = {}
    for side in sides:
        # ARCTIC's convention: poses relative to the mean hand (MANO's hands_mean, the open hand's relaxed pose)
        models[side] = load_hand_model(spec, side, flat_hand_mean=False)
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
    stream = _layout_labels(read_markers(capture), subject.markers)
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
    arrays = {}
    for side, fit in fits.items():
        arrays.update({f"{side}_rot": fit.rot, f"{side}_pose": fit.pose, f"{side}_trans": fit.trans,
                       f"{side}_shape": fit.shape, f"{side}_joints": fit.joints, f"{side}_valid": fit.valid,
                       f"{side}_fitting_err": fit.fitting_err})
    npz = out / "hands.npz"
    mano = out / f"{Path(capture).stem}.mano.npy"
    try:
        # both written before either is renamed into place: a failure leaves the old pair, never a mixed one
        with atomic_path(npz) as tmp_npz, atomic_path(mano) as tmp_mano:
            with open(tmp_npz, "wb") as fh:
                np.savez(fh, **arrays)
            with open(tmp_mano, "wb") as fh:
                np.save(fh, np.array({side: fit.to_arctic() for side, fit in fits.items()}, dtype=object),
                        allow_pickle=True)
    except OSError as e:  # disk full, permissions: no half file is left (atomic), say which
        raise ArticapError(f"{out}: cannot write the outputs ({e.strerror or e})") from None
    written += [npz, mano]
    return {"fits": fits, "stage1": stage1, "absent": absent, "subject": subject, "written": written,
            "min_markers": cfg.min_markers}


def _layout_labels(stream, markers: dict):
    """The stream with Vicon-style "<subject>:<label>" labels renamed to the layout's labels where the part
    after the last ':' is a layout label (and unique), so prefixed captures fit as they are."""
    from articap.capture.layout import match_labels

    back = {stream.labels[i]: lab for lab, i in match_labels(list(markers), stream.labels).items()
            if stream.labels[i] != lab}
    return stream.replace(labels=tuple(back.get(s, s) for s in stream.labels)) if back else stream


def _check_fit_model(subject, side: str, model, override) -> None:
    """A stored stage I fit is reused only with the model and the layout it was fitted for (a MANO shape on
    the open hand, or an offset fitted for another vertex, would be silently wrong)."""
    from articap.errors import ArticapError, LayoutError
    from articap.solvers.hand_models import load_hand_model

    digest = subject.fit_layout.get(side)
    if digest is not None and digest != subject.layout_digest(side):
        raise LayoutError(f"{subject.path}: the {side} hand's markers (vertex ids, offsets or labels) changed since its "
                          "stored stage I fit; add --refit to fit it again for this layout")
    stored = subject.fit_model.get(side)
    if stored is None:  # written before fit_model was recorded: fitted with the subject's own model
        if override is None:
            return
        try:
            stored = load_hand_model(subject.model, side).name
        except ArticapError:
            stored = f"the subject's model ({subject.model!r})"
    if stored != model.name:
        raise LayoutError(f"{subject.path}: the {side} hand's stored stage I fit is for model {stored}, this run uses "
                          f"{model.name}; add --refit to fit it (and store it) for {model.name}")
