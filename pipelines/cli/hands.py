"""`articap hands SUBJECT_DIR CAPTURE --out DIR [--model open|PATH]`: fit the hand model to the hand markers.

Runs stage I (shape and marker offsets) when the subject has no fitted shape for a hand yet and stores
it in subject.json right away (with the model and a digest of the layout it belongs to: a stored fit is
reused only with both unchanged, else --refit), then stage II on every frame. Writes DIR/hands.npz (per
side <side>_rot, _pose, _trans, _shape, _joints, _valid, _fitting_err metres; _bridged, _uncertainty_mm for the
runs of frames with too few markers the sequence estimate bridged, at most --bridge-s long) and DIR/<capture
stem>.mano.npy (ARCTIC's pickled dict; fitting_err in millimetres there, as in ARCTIC's files; at the
capture's rate unless --rate), both atomically, with the capture's provenance in hands.npz (one DIR holds
one capture: another's, by the file's sha256, is refused), and prints each hand's marker RMS, valid frames and the runs of invalid ones. A hand none of
whose markers is ever seen is skipped; Vicon "<subject>:<label>" labels match the layout's.
"""
from __future__ import annotations

from pathlib import Path

from articap.pipelines.cli._options import frame_rate, out_folder

HELP = "fit hand models to a capture's hand markers (stage I once per subject, then every frame)"


def add_arguments(parser) -> None:
    parser.add_argument("subject", metavar="SUBJECT_DIR", help="subject folder holding subject.json")
    parser.add_argument("capture", metavar="CAPTURE", help="capture file (.c3d, .mcap)")
    parser.add_argument("--out", required=True, type=out_folder, metavar="DIR", help="output folder")
    parser.add_argument("--model", default=None, metavar="open|PATH",
                        help="hand model: 'open' or a MANO file/folder (default: the subject's)")
    parser.add_argument("--refit", action="store_true", help="run stage I again even if the subject has a shape")
    parser.add_argument("--smooth", type=_sweeps, default=0, metavar="N",
                        help="temporal smoothing sweeps of the per-frame fit (default 0; with --per-frame)")
    parser.add_argument("--per-frame", action="store_true",
                        help="keep the tracked per-frame poses (default: the sequence estimate of every frame at once "
                             "under a motion prior learnt from the capture)")
    parser.add_argument("--bridge-s", type=float, default=0.25, metavar="S",
                        help="longest run of frames with too few markers of a hand that the sequence estimate bridges, "
                             "seconds (default 0.25); bridged frames are flagged in hands.npz, longer runs stay invalid")
    parser.add_argument("--allow-missing", action="store_true",
                        help="fit without the subject.json markers the capture lacks (default: an error naming them)")
    parser.add_argument("--rate", type=frame_rate, default=None, metavar="HZ",
                        help="frame rate of the ARCTIC .mano.npy (default: the capture's; 30 is ARCTIC's release "
                             "rate); rotations resampled by slerp. hands.npz keeps every capture frame")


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
    import numpy as np

    from articap.pipelines.files.provenance import format_frames
    from articap.solvers.marker_solve import FitConfig

    result = run_hands(args.subject, args.capture, args.out, model=args.model, refit=args.refit,
                       smooth=args.smooth, allow_missing=args.allow_missing, export_rate=args.rate,
                       sequence=not args.per_frame, bridge_s=args.bridge_s)
    first = result["stream"].first_frame
    for side, fit in result["fits"].items():
        n = len(fit.valid)
        info = result["stage1"].get(side)
        if info is not None:
            extra = f"; stage I on {info['frames']} frames, rms {info['rms_mm']:.2f} mm, {info['seconds']:.1f} s"
        else:
            extra = "; stage I skipped: shape and marker offsets from subject.json (--refit to fit them again)"
        print(f"{side} hand: marker RMS {fit.marker_rms * 1e3:.2f} mm, valid frames {int(fit.valid.sum())}/{n}{extra}")
        bridged = fit.bridged if fit.bridged is not None else np.zeros(n, bool)
        if bridged.any():
            print(f"{side} hand: bridged frames (too few markers, estimated by the sequence; uncertainty up to "
                  f"{np.nanmax(fit.uncertainty_mm):.2f} mm): {format_frames(bridged, first)}")
        if not (fit.valid | bridged).all():
            print(f"{side} hand: invalid frames (fewer than {FitConfig().min_markers} markers seen; NaN in the "
                  f"outputs): {format_frames(~(fit.valid | bridged), first)}")
    fix = result.get("left_fix")
    if fix is not None:   # a MANO left hand: which shape basis it was fitted with
        print(f"left hand: shapedirs x rows {'negated' if fix['applied'] else 'kept'} ({fix['why']})")
    for side in result["absent"]:
        print(f"{side} hand: none of its markers is seen in the capture; not fitted")
    for path in result["written"]:
        print(f"wrote {path}")
    return 0


def run_hands(subject_dir, capture, out, *, model=None, refit: bool = False, smooth: int = 0,
              allow_missing: bool = False, export_rate: float | None = None, sequence: bool = True,
              bridge_s: float = 0.25) -> dict:
    """The command's files around the hands operation (articap.pipelines.operations.hands): stage I where
    the subject has no usable fit, stored in subject.json after each hand (a later failure keeps it), then
    stage II; OUT/hands.npz, OUT/<capture>.mano.npy and OUT/sequence.json (keeping the object an object run
    of the same capture put there; another capture's folder is refused before any fitting).
    -> {"fits": {side: HandFit}, "stage1": {side: info or None}, "absent": [sides], "subject", "stream",
        "written": [paths]}."""
    from articap.capture.formats import read_markers
    from articap.capture.layout import SIDES
    from articap.errors import ArticapError
    from articap.pipelines.files.folders import writable_folder
    from articap.pipelines.files.project import read_subject, write_subject
    from articap.pipelines.files.provenance import capture_provenance, check_same_capture, file_sha256
    from articap.pipelines.files.sequence_folder import KEEP, check_sequence_output, update_sequence
    from articap.pipelines.files.solutions import capture_stem, save_hands
    from articap.pipelines.operations.hands import decide_left_fix, hand_models, left_fix_record, stage_one, stage_two
    from articap.solvers.marker_solve import FitConfig

    subject = read_subject(subject_dir)
    out = Path(out)
    writable_folder(out, create=False)   # before any fitting; made when the outputs are written
    stem = capture_stem(capture)
    check_sequence_output(out, stem)   # another capture's folder: refuse before any fitting
    sides = [s for s in SIDES if any(m["side"] == s for m in subject.markers.values())]
    left_fix = decide_left_fix(subject, model)   # once: every step below fits and records with it
    hand_models(subject, sides, model, left_fix=left_fix)   # the model and the layout agree, before reading the capture
    if export_rate is not None and not export_rate > 0:
        raise ArticapError(f"--rate must be > 0 Hz, got {export_rate:g}")
    stream = read_markers(capture)
    check_sequence_output(out, stem, stream.n_frames)
    prov = capture_provenance(stream, capture, entity=f"subject:{subject.folder.name}", digest=file_sha256(capture))
    check_same_capture(out, prov, stem=stem)   # another capture's object.npz or hands.npz: before any fitting
    written = []

    def store(fitted):
        write_subject(fitted)
        if fitted.path not in written:
            written.append(fitted.path)

    subject, stage1 = stage_one(subject, stream, model=model, refit=refit, cfg=FitConfig(smooth_passes=int(smooth)),
                                allow_missing=allow_missing, on_fit=store, left_fix=left_fix)
    fits, _ = stage_two(subject, stream, model=model, smooth=smooth, allow_missing=allow_missing, fresh=stage1,
                        left_fix=left_fix, sequence=sequence, bridge_s=bridge_s)
    written += save_hands(out, stem, fits, provenance=prov, export_rate=export_rate)
    # what hands.npz's left hand was fitted with
    left_fix = left_fix_record(subject, model, left_fix=left_fix) if "left" in fits else None
    written.append(update_sequence(out, name=stem, rate=stream.rate, first_frame=stream.first_frame,
                                   frames=stream.n_frames, subject_dir=subject.path.parent,
                                   hand_model="subject" if model is None else model, object_dir=KEEP,
                                   left_shapedirs_fix=left_fix))
    return {"fits": fits, "stage1": {s: stage1.get(s) for s in fits}, "subject": subject, "written": written,
            "absent": [s for s in sides if s not in fits], "stream": stream, "left_fix": left_fix}
