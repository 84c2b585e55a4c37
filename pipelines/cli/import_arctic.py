"""`articap import-arctic SEQ.object.npy SEQ.mano.npy --object OBJECT_DIR --subject SUBJECT_DIR --out DIR`:
ARCTIC's released files -> a solved-sequence folder. The files are read and the folder written here, around
the verb's operation (articap.pipelines.operations.import_arctic)."""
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
    result = import_files(args.files, object_dir=args.object_dir, subject_dir=args.subject_dir, out=args.out,
                          rate=args.rate)
    for line in result["summary"]:
        print(line)
    for path in result["written"]:
        print(f"wrote {path}")
    return 0


def _classify(files):
    from pathlib import Path

    from articap.errors import ArticapError
    from articap.pipelines.operations.import_arctic import MANO_SUFFIX, OBJECT_SUFFIX

    found = {}
    for f in files:
        name = Path(f).name
        kind = "object" if name.endswith(OBJECT_SUFFIX) else "mano" if name.endswith(MANO_SUFFIX) else None
        if kind is None:
            raise ArticapError(f"{f}: cannot tell ARCTIC's object rows from its MANO parameters: name the file "
                               f"<sequence>{OBJECT_SUFFIX} or <sequence>{MANO_SUFFIX}")
        if kind in found:
            raise ArticapError(f"{f}: a second {kind}.npy ({found[kind]} is the first); give one sequence's files")
        found[kind] = Path(f)
    if len(files) > 2:
        raise ArticapError("give at most two files: <sequence>.object.npy and <sequence>.mano.npy")
    return found.get("object"), found.get("mano")


def _folder(path, flag: str, needed_by=None):
    """The folder given with `flag`, which must exist; None when not given and no file needs it."""
    from pathlib import Path

    from articap.errors import ArticapError

    if path is None:
        if needed_by is None:
            return None
        what = "OBJECT_DIR" if flag == "--object" else "SUBJECT_DIR"
        raise ArticapError(f"{needed_by}: {flag} {what} is needed with this file")
    p = Path(path)
    if not p.is_dir():
        raise ArticapError(f"{p}: the {flag} folder {'is not a folder' if p.exists() else 'does not exist'}")
    return p


def import_files(files, *, object_dir=None, subject_dir=None, out, rate: float = 30.0) -> dict:
    """The command as a function: the files read, the output folder checked (before any work), the operation,
    object.npz / hands.npz written together and sequence.json -> {"written": [paths], "summary": [lines],
    "frames": T, "name": str}."""
    import warnings
    from pathlib import Path

    import numpy as np

    from articap.capture.formats.arctic import read_mano, read_object_rows
    from articap.capture.formats.atomic import atomic_paths
    from articap.errors import ArticapError
    from articap.pipelines.files.folders import writable_folder
    from articap.pipelines.files.project import load_calibration, load_object, read_subject_left_fix, read_subject_model
    from articap.pipelines.files.sequence_folder import (
        HANDS_NPZ,
        KEEP,
        OBJECT_NPZ,
        check_sequence_output,
        update_sequence,
    )
    from articap.pipelines.files.solutions import check_output, write_hands_npz
    from articap.pipelines.operations.import_arctic import MANO_SUFFIX, OBJECT_SUFFIX, import_arctic

    if not (np.isfinite(rate) and rate > 0):
        raise ArticapError(f"--rate must be a positive number (Hz), got {rate}")
    object_npy, mano_npy = _classify(list(files))
    out = Path(out)
    writable_folder(out, create=False)
    names = {}
    for p, suffix in ((object_npy, OBJECT_SUFFIX), (mano_npy, MANO_SUFFIX)):
        if p is not None:
            names[p] = p.name[: -len(suffix)] or p.name
    name = next(iter(names.values()))
    if len(set(names.values())) > 1:
        warnings.warn(f"{mano_npy}: named for sequence {names[mano_npy]}, the object file for {name}; using {name}")
    # a folder given without its file is still recorded in sequence.json (and must exist)
    obj_dir = _folder(object_dir, "--object", object_npy)
    subj_dir = _folder(subject_dir, "--subject", mano_npy)
    inputs, lengths = {}, set()
    if object_npy is not None:
        obj = load_object(obj_dir)
        inputs.update(rows=read_object_rows(object_npy), obj=obj, calibration=load_calibration(obj_dir, obj))
        lengths.add(len(inputs["rows"]))
    if mano_npy is not None:
        mano = read_mano(mano_npy)
        inputs.update(mano=mano, model=read_subject_model(subj_dir),
                      fix_left_shapedirs=read_subject_left_fix(subj_dir) if "left" in mano else None)
        lengths |= {len(h["rot"]) for h in mano.values()}
    # another capture's folder is refused before any work (the operation refuses files of unequal lengths)
    check_output(out, name)
    check_sequence_output(out, name, lengths.pop() if len(lengths) == 1 else None)
    result = import_arctic(name, **inputs, sources={"object": object_npy, "mano": mano_npy, "subject": subj_dir})
    frames, left_fix = result["frames"], result["left_fix"]

    files = {}
    if result["object"] is not None:
        files[out / OBJECT_NPZ] = lambda fh: np.savez(fh, **result["object"])
    if result["hands"]:
        files[out / HANDS_NPZ] = lambda fh: write_hands_npz(fh, result["hands"])
    targets = list(files)
    with atomic_paths(*targets) as tmps:
        for tmp, write in zip(tmps, files.values()):
            with open(tmp, "wb") as fh:
                write(fh)
    seq = update_sequence(out, name=name, rate=rate, first_frame=0, frames=frames,
                          object_dir=KEEP if obj_dir is None else obj_dir,
                          subject_dir=KEEP if subj_dir is None else subj_dir,
                          hand_model="subject" if subj_dir is not None else KEEP,
                          left_shapedirs_fix=KEEP if mano_npy is None else None if left_fix is None else left_fix.to_dict())
    return {"written": [*targets, seq], "summary": result["summary"], "frames": frames, "name": name}
