"""`articap label CAPTURE --object OBJECT_DIR [--subject SUBJECT_DIR [--body]] --out LABELLED`: a raw capture's
anonymous trajectories become the object's and the hands' markers, and with --body the subject's body markers
(articap.pipelines.operations.label)."""
from __future__ import annotations

HELP = ("label a raw capture: unlabelled trajectories, swaps and ghosts become the object's and the hands' "
        "markers; writes the labelled capture (C3D or MCAP) and its report <LABELLED>.labels.json")


def add_arguments(parser) -> None:
    parser.add_argument("capture", metavar="CAPTURE", help="raw capture (.c3d, .mcap or ARCTIC .npy)")
    parser.add_argument("--object", required=True, metavar="OBJECT_DIR",
                        help="object folder with object.json (and calib.json for an articulated object)")
    parser.add_argument("--subject", default=None, metavar="SUBJECT_DIR",
                        help="subject folder with subject.json (its stage I fit predicts the hands' markers)")
    parser.add_argument("--out", required=True, metavar="LABELLED",
                        help="labelled capture to write (.c3d or .mcap), or a folder: then <capture name> in the "
                             "capture's format")
    parser.add_argument("--topic", default=None, help="MCAP topic to read when the file has several marker topics")
    parser.add_argument("--body", action="store_true",
                        help="label the subject's body markers too (subject.json's body, predicted by its stage I "
                             "fit); the frames are then labelled forward and backward in time, twice the time")


def run(args) -> int:
    from articap.pipelines.operations.label import label_file, summary_lines

    result = label_file(args.capture, args.object, out=args.out, subject_dir=args.subject, topic=args.topic,
                        body=args.body)
    print("\n".join(summary_lines(result["report"])))
    print("\n".join(f"wrote {p}" for p in result["written"]))
    return 0
