"""`articap import-arctic SEQ.object.npy SEQ.mano.npy --object OBJECT_DIR --subject SUBJECT_DIR --out DIR`:
ARCTIC's released files -> a solved-sequence folder (articap.pipelines.operations.import_arctic)."""
from __future__ import annotations

from articap.pipelines.cli._options import out_folder

HELP = "import ARCTIC's <seq>.object.npy and/or <seq>.mano.npy as a solved-sequence folder"

def add_arguments(parser) -> None:
    parser.add_argument("files", nargs="+", metavar="SEQ.object.npy|SEQ.mano.npy",
                        help="ARCTIC's object pose rows and/or MANO parameters of one sequence (one or both)")
    parser.add_argument("--object", dest="object_dir", default=None, metavar="OBJECT_DIR",
                        help="object folder (object.json with the meshes; calib.json or a declared \"axis\")")
    parser.add_argument("--subject", dest="subject_dir", default=None, metavar="SUBJECT_DIR",
                        help="subject folder whose subject.json \"model\" gives the hand model (MANO files or open)")
    parser.add_argument("--out", required=True, type=out_folder, metavar="DIR", help="output folder (the solved-sequence folder)")
    parser.add_argument("--rate", type=float, default=30.0, metavar="HZ", help="frame rate of the files (default 30)")


def run(args) -> int:
    from articap.pipelines.operations.import_arctic import import_arctic

    result = import_arctic(args.files, object_dir=args.object_dir, subject_dir=args.subject_dir, out=args.out,
                           rate=args.rate)
    for line in result["summary"]:
        print(line)
    for path in result["written"]:
        print(f"wrote {path}")
    return 0
