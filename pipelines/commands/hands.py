"""`articap hands SUBJECT_DIR CAPTURE --out DIR [--model open|PATH]`: fit the hand model to the hand markers.

Runs stage I (shape and marker offsets) when the subject has no fitted shape for a hand yet and stores
it in subject.json right away (with the model and a digest of the layout it belongs to: a stored fit is
reused only with both unchanged, else --refit), then stage II on every frame. Writes DIR/hands.npz (per
side <side>_rot, _pose, _trans, _shape, _joints, _valid, _fitting_err metres) and DIR/<capture
stem>.mano.npy (ARCTIC's pickled dict; fitting_err in millimetres there, as in ARCTIC's files; at the
capture's rate unless --rate), both atomically, with the capture's provenance in hands.npz (one DIR holds
one capture: another's, by the file's sha256, is refused), and prints each hand's marker RMS, valid frames and the runs of invalid ones. A hand none of
whose markers is ever seen is skipped; Vicon "<subject>:<label>" labels match the layout's.
"""
from __future__ import annotations

from articap.pipelines.commands import frame_rate, out_folder

HELP = "fit hand models to a capture's hand markers (stage I once per subject, then every frame)"


def add_arguments(parser) -> None:
    parser.add_argument("subject", metavar="SUBJECT_DIR", help="subject folder holding subject.json")
    parser.add_argument("capture", metavar="CAPTURE", help="capture file (.c3d, .mcap)")
    parser.add_argument("--out", required=True, type=out_folder, metavar="DIR", help="output folder")
    parser.add_argument("--model", default=None, metavar="open|PATH",
                        help="hand model: 'open' or a MANO file/folder (default: the subject's)")
    parser.add_argument("--refit", action="store_true", help="run stage I again even if the subject has a shape")
    parser.add_argument("--smooth", type=_sweeps, default=0, metavar="N", help="temporal smoothing sweeps (default 0)")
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
    from articap.pipelines.hands_run import run_hands
    from articap.pipelines.provenance import format_frames

    result = run_hands(args.subject, args.capture, args.out, model=args.model, refit=args.refit,
                       smooth=args.smooth, allow_missing=args.allow_missing, export_rate=args.rate)
    first = result["stream"].first_frame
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
                  f"{format_frames(~fit.valid, first)}")
    fix = result.get("left_fix")
    if fix is not None:   # a MANO left hand: which shape basis it was fitted with
        print(f"left hand: shapedirs x rows {'negated' if fix.applied else 'kept'} ({fix.why})")
    for side in result["absent"]:
        print(f"{side} hand: none of its markers is seen in the capture; not fitted")
    for path in result["written"]:
        print(f"wrote {path}")
    return 0
