"""`articap contact SEQUENCE_DIR [--threshold-mm X] [--frames A:B]`: contact labels and interaction fields
of a solved sequence from its cached fits (object.npz, hands.npz), without refitting."""
from __future__ import annotations

HELP = "label hand-object contact and interaction fields of a solved sequence (writes contact.npz and heatmaps)"


def add_arguments(parser) -> None:
    parser.add_argument("sequence", metavar="SEQUENCE_DIR",
                        help="solved-sequence folder (sequence.json, object.npz, hands.npz)")
    parser.add_argument("--threshold-mm", type=float, default=None, metavar="MM",
                        help="a vertex outside the other mesh is in contact within this distance of its surface "
                             "(default 3, ARCTIC's)")
    parser.add_argument("--frames", default=None, metavar="A:B",
                        help="only the capture's frames A to B-1 (its own frame numbers; default all)")


def run(args) -> int:
    from articap.pipelines.contact_run import run_contact

    result = run_contact(args.sequence, threshold_mm=args.threshold_mm, frames=args.frames)
    s, cfg = result["stats"], result["config"]
    print(f"contact: {s['frames']} frames, threshold {cfg.threshold_m * 1e3:g} mm, penetration cut-off "
          f"{cfg.penetration_cutoff_m * 1e3:g} mm; labels {s['frames'] / max(s['label_seconds'], 1e-9):.0f} "
          f"frames/s, fields {s['frames'] / max(s['field_seconds'], 1e-9):.0f} frames/s")
    for side in ("left", "right"):
        if side in s:
            h = s[side]
            print(f"  {side} hand: {h['contact_frames']} of {h['valid']} valid frames in contact, "
                  f"{h['mean_vertices']:.0f} vertices on average when touching")
    for path in result["written"]:
        print(f"wrote {path}")
    return 0
