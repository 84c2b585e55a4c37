"""One sequence's stages and what they read and write in its folder: STAGES run in order by
articap.pipelines.runner.sequence, each a function of the run's context (its entry, folder, settings and
inputs) calling the verb's operation (articap.pipelines.operations) and writing its artifacts; `STAGE_TABLE`
says what each reads (settings, inputs by content hash) so the manifest can tell when it is up to date."""
from __future__ import annotations

import contextlib
import warnings
from pathlib import Path

import numpy as np

from articap.pipelines.runner.dataset import DatasetError
from articap.pipelines.runner.manifest import files_digest
from articap.pipelines.runner.progress import progress_bar

STAGES = ("read", "label", "clean", "object", "hands", "body", "contact", "export", "report")
ONCE = ("calibrate", "stage1")        # per object, per subject
FITS = ("read", "label", "clean", "object", "hands", "body")   # the stages that write what the later ones open
MARKERS = "markers.npz"
LABELLED = "labelled.npz"   # the label stage's capture (a raw capture's trajectories named), what clean reads
CLEAN_REPORT = "clean.json"


# -- files of the per-sequence folder -------------------------------------------------------------

def remove_temporaries(folder) -> list[Path]:
    """Delete the temporaries of atomic_path a killed run left in folder and below."""
    from articap.capture.formats.atomic import TEMPORARY_GLOB

    folder = Path(folder)
    gone = sorted(folder.rglob(TEMPORARY_GLOB)) if folder.is_dir() else []
    for p in gone:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    return gone


def save_markers(path, stream) -> Path:
    """markers.npz: a cleaned MarkerStream (positions m, visible, filled, labels, rate, first_frame, source)."""
    from articap.capture.formats.atomic import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, positions=stream.positions, visible=stream.visible, filled=stream.filled,
                 labels=np.array(stream.labels, dtype=str), rate=np.float64(stream.rate),
                 first_frame=np.int64(stream.first_frame), source=np.array(str(stream.meta.get("source", ""))))
    return Path(path)


def load_markers(path):
    from articap.capture.stream import MarkerStream

    with np.load(path, allow_pickle=False) as z:
        return MarkerStream(z["positions"], visible=z["visible"], filled=z["filled"],
                            labels=tuple(str(s) for s in z["labels"]), rate=float(z["rate"]),
                            first_frame=int(z["first_frame"]), meta={"source": str(z["source"])})


def load_measured(path):
    """markers.npz with its measured samples only (fills NaN, `filled` all False: what the fits see,
    articap.pipelines.operations.markers.measured), made on the arrays just loaded, so a fit stage holds one
    copy of a long capture's positions, not two."""
    stream = load_markers(path)
    if stream.filled.any():
        stream.positions[~stream.visible] = np.nan
        stream.filled[:] = False
    return stream


def object_files(folder, obj) -> list[Path]:
    """What an object's solve depends on: object.json, calib.json and the part meshes (obj: its loaded object;
    a pose-only part has none)."""
    folder = Path(folder)
    meshes = [folder / f for p in obj.meshes if (f := obj.mesh_files.get(p, f"{p}.obj")) is not None]
    return [folder / "object.json", folder / "calib.json", *meshes]


def subject_files(subject) -> list[Path]:
    """What a subject's fits depend on: subject.json (stage I is stored there) and model files it names."""
    files = [subject.path]
    specs = list(subject.model.values()) if isinstance(subject.model, dict) else [subject.model]
    if subject.body is not None:
        specs.append(subject.body.model)
    for spec in specs:
        p = Path(str(spec))
        if str(spec).lower() != "open" and p.exists():
            files += sorted(q for q in p.iterdir() if q.is_file()) if p.is_dir() else [p]
    return files

def stage_settings(ctx, keys) -> dict:
    return {k: ctx.settings[k] for k in keys}


def _read(ctx):
    from articap.pipelines.files.sequence_folder import write_sequence
    from articap.pipelines.operations.hands import left_fix_record
    from articap.pipelines.operations.markers import check_markers

    stream = ctx.stream
    stats = check_markers(stream, ctx.obj, ctx.subject)
    # the hands stage fits the left hand with this same decision (ctx.left_fix, decided once a run)
    path = write_sequence(ctx.folder, name=ctx.entry.name, rate=stream.rate, first_frame=stream.first_frame,
                          frames=stream.n_frames, object_dir=ctx.object_dir, subject_dir=ctx.subject_dir,
                          left_shapedirs_fix=left_fix_record(ctx.subject, left_fix=ctx.left_fix))
    return [path], stats


def _label(ctx):
    """labelled.npz and labels.json when the capture has unlabelled trajectories or the `label` setting asks;
    else nothing (an older labelling must not linger) and clean reads the capture itself."""
    import json

    from articap.capture.formats.atomic import write_text
    from articap.pipelines.files.project import load_calibration
    from articap.pipelines.operations.label import REPORT_FILE, label_capture, needs_labelling, summary_lines

    stream = ctx.stream
    if not (ctx.settings["label"] or needs_labelling(stream)):
        for name in (LABELLED, REPORT_FILE):
            ctx.path(name).unlink(missing_ok=True)
        return [], {"label": "not needed: every trajectory is named"}
    calib = None if ctx.obj.is_rigid else load_calibration(ctx.object_dir, ctx.obj)
    labelled, report = label_capture(stream, ctx.obj, calib, ctx.subject if ctx.subject.markers else None,
                                     left_fix=ctx.left_fix)
    write_text(ctx.path(REPORT_FILE), json.dumps(report, indent=1) + "\n")
    for line in summary_lines(report):
        ctx.log(f"label: {line.strip()}")
    return [save_markers(ctx.path(LABELLED), labelled), ctx.path(REPORT_FILE)], {
        k: v for k, v in report["totals"].items()}


def _clean(ctx):
    import json

    from articap.capture.formats.atomic import write_text
    from articap.pipelines.operations.markers import clean_markers

    raw = load_markers(ctx.path(LABELLED)) if ctx.path(LABELLED).is_file() else ctx.stream
    ctx.__dict__.pop("stream", None)   # not kept for the later stages (a long capture's largest input)
    stream, report = clean_markers(raw, max_gap_s=ctx.settings["max_gap_s"])
    write_text(ctx.path(CLEAN_REPORT), json.dumps(report.to_dict(), indent=1) + "\n")
    return [save_markers(ctx.path(MARKERS), stream), ctx.path(CLEAN_REPORT)], report.counts()


def _provenance(ctx, stream, entity: str) -> dict:
    from articap.pipelines.files.provenance import capture_provenance

    return capture_provenance(stream, ctx.entry.capture, entity=entity, digest=ctx.capture_digest)


def _export_rate(ctx) -> float | None:
    return ctx.settings["export_rate"] or None


def _object(ctx):
    from articap.pipelines.files.project import load_calibration
    from articap.pipelines.files.solutions import save_solution
    from articap.pipelines.operations.object import solve

    cal = load_calibration(ctx.object_dir, ctx.obj)
    stream = load_measured(ctx.path(MARKERS))
    sol, stats = solve(ctx.obj, cal, stream, outlier_mm=ctx.settings["outlier_mm"], folder=ctx.object_dir,
                       allow_missing=ctx.settings["allow_missing_markers"],
                       sequence=ctx.settings["object_sequence"], bridge_s=ctx.settings["bridge_s"])
    written = save_solution(ctx.folder, ctx.entry.name, sol, cal, export_rate=_export_rate(ctx), owned=True,
                            provenance=_provenance(ctx, stream, f"object:{ctx.obj.name}"))
    return list(written), stats


def _hands(ctx):
    from articap.pipelines.files.solutions import save_hands
    from articap.pipelines.operations.hands import NoHandMarkers, stage_two

    stream = load_measured(ctx.path(MARKERS))
    if not ctx.subject.markers:
        for p in (ctx.path("hands.npz"), ctx.path(f"{ctx.entry.name}.mano.npy")):
            p.unlink(missing_ok=True)
        whose = "the sequence names no subject" if ctx.subject_dir is None else f"{ctx.subject.path} has no hand markers"
        warnings.warn(f"hands skipped: {whose} (an object-only sequence)")
        return [], {"hands": "the subject has no hand markers"}
    try:
        fits, stats = stage_two(ctx.subject, stream, smooth=ctx.settings["hand_smooth"],
                                sequence=ctx.settings["hand_sequence"], bridge_s=ctx.settings["bridge_s"],
                                allow_missing=ctx.settings["allow_missing_markers"], left_fix=ctx.left_fix)
    except NoHandMarkers as e:   # an object-only take: said, not failed
        for p in (ctx.path("hands.npz"), ctx.path(f"{ctx.entry.name}.mano.npy")):
            p.unlink(missing_ok=True)   # an older fit must not linger
        warnings.warn(f"hands skipped: {e}")
        return [], {"hands": "none of the subject's hand markers is seen"}
    prov = _provenance(ctx, stream, f"subject:{ctx.subject.folder.name}")
    return list(save_hands(ctx.folder, ctx.entry.name, fits, provenance=prov, export_rate=_export_rate(ctx))), stats


def _body(ctx):
    """body.npz from the subject's body markers (articap.pipelines.operations.body); a sequence without them
    says why in one warning, and an older body.npz does not linger."""
    from articap.capture.formats.arctic import SMPLX_N_JOINTS, write_smplx
    from articap.pipelines.files.body_file import BODY_FILE, body_arrays, save_body
    from articap.pipelines.operations.body import hand_joints, skip_reason, stage_two

    stream = load_measured(ctx.path(MARKERS))
    why = skip_reason(ctx.subject, stream)
    if why is not None:
        ctx.path(BODY_FILE).unlink(missing_ok=True)
        ctx.path(f"{ctx.entry.name}.smplx.npy").unlink(missing_ok=True)
        if ctx.subject.body is not None:   # a subject without a body is the usual case: no warning for it
            warnings.warn(f"body skipped: {why}")
        return [], {"body": why}
    fit, stats = stage_two(ctx.subject, stream, hands=hand_joints(ctx.path("hands.npz")),
                           sequence=ctx.settings["body_sequence"])
    prov = _provenance(ctx, stream, f"subject:{ctx.subject.folder.name}")
    arrays = body_arrays(fit, ctx.subject.body.model)
    written = [save_body(ctx.folder, arrays, provenance=prov)]
    smplx = ctx.path(f"{ctx.entry.name}.smplx.npy")
    if fit.model.startswith("smplx:") and len(fit.joint_names) == SMPLX_N_JOINTS:   # ARCTIC's layout
        written.append(write_smplx(smplx, arrays, source=str(written[0])))
    else:
        smplx.unlink(missing_ok=True)   # another model's body: an older SMPL-X file must not linger
    return written, stats


def _contact(ctx):
    from articap.pipelines.files.project import meshless_parts
    from articap.pipelines.operations.contact import CONTACT_FILE, HEATMAP_FILES, contact
    from articap.pipelines.outputs.contact_outputs import write_contact_outputs
    from articap.solvers.contact import ContactConfig

    why = None
    if not ctx.path("hands.npz").is_file():
        why = "no hands in this sequence"
    elif meshless_parts(ctx.obj):
        why = (f"object {ctx.obj.name} has no mesh for part {', '.join(meshless_parts(ctx.obj))} (a pose-only "
               "object.json: name the meshes in its \"parts\" for contact and interaction fields)")
        warnings.warn(f"contact and interaction fields skipped: {why}")
    if why is not None:
        for name in (CONTACT_FILE, *HEATMAP_FILES):
            ctx.path(name).unlink(missing_ok=True)   # labels of an earlier run must not linger
        return [], {"contact": why}
    cfg = ContactConfig(penetration_cutoff_m=ctx.settings["penetration_cutoff_mm"] / 1e3)
    with np.load(ctx.path("hands.npz")) as z:
        hands = sum(k.endswith("_valid") for k in z.files)
    bar = progress_bar(hands * ctx.solved.frames, f"{ctx.entry.key} contact", ctx.progress, unit="frame")
    try:
        run = contact(ctx.solved, threshold_mm=ctx.settings["contact_threshold_mm"], config=cfg, progress=bar.update)
        written = write_contact_outputs(ctx.folder, run)
    finally:
        bar.close()
    return written, run.stats()


def _export(ctx):
    """What the settings ask for beyond the ARCTIC npy (written with the fits): the animated GLB, PLY per frame,
    the Rerun recording. An export this run does not ask for is left as it is (a GLB made once with --set
    export_glb=true stays), with a warning when what it shows changed since it was made (the fits; for the
    recording also the contact labels)."""
    import shutil

    from articap.errors import ArticapError
    from articap.pipelines.files.project import meshless_parts
    from articap.pipelines.operations.view import record
    from articap.pipelines.outputs.meshes import write_glb, write_ply_frames

    glb, meshes, rrd = ctx.path(f"{ctx.entry.name}.glb"), ctx.path("meshes"), ctx.path(f"{ctx.entry.name}.rrd")
    outputs = []
    before, now = (ctx.previous or {}).get("inputs") or {}, STAGE_TABLE["export"][1](ctx)
    # the fits changed since the exports there were made (not only which exports are asked for); the contact
    # labels are only in the recording
    stale = {k: v for k, v in before.items() if k != "contact.npz"} != {k: v for k, v in now.items() if k != "contact.npz"}
    stale_rrd = before != now
    stats = {"glb": False, "ply_frames": 0, "rrd": False}
    if (ctx.settings["export_glb"] or ctx.settings["export_ply"]) and meshless_parts(ctx.obj):
        warnings.warn(f"mesh exports skipped: object {ctx.obj.name} has no mesh for part "
                      f"{', '.join(meshless_parts(ctx.obj))} (a pose-only object.json)")
    else:
        if ctx.settings["export_glb"]:
            outputs.append(write_glb(ctx.solved, glb))
            stats["glb"] = True
        elif glb.is_file() and stale:
            warnings.warn(f"{glb}: kept from an earlier run, not made again from today's fits (export_glb is off; "
                          "--set export_glb=true to refresh it, or delete it)")
        if ctx.settings["export_ply"]:
            shutil.rmtree(meshes, ignore_errors=True)   # frames of an earlier run (other validity) must not linger
            frames = write_ply_frames(ctx.solved, meshes)
            outputs += frames
            stats["ply_frames"] = len(frames)
        elif stale and meshes.is_dir() and any(meshes.iterdir()):
            warnings.warn(f"{meshes}: PLY frames kept from an earlier run, not made again from today's fits "
                          "(export_ply is off; --set export_ply=true to refresh them, or delete the folder)")
    if ctx.settings["export_rrd"]:
        try:
            outputs.append(record(ctx.solved, rrd)["path"])
            stats["rrd"] = True
        except ArticapError as e:   # the extra not installed: said, the other stages still run
            if "articap[view]" not in str(e):
                raise
            warnings.warn(f"Rerun recording skipped: {e}")
    elif rrd.is_file() and stale_rrd:
        warnings.warn(f"{rrd}: kept from an earlier run, not made again from today's fits and contact labels "
                      "(export_rrd is off; --set export_rrd=true to refresh it, or delete it)")
    return outputs, stats


def _report(ctx):
    from articap.pipelines.outputs.report_page import write_report

    return [write_report(ctx.solved)], {}


#: stage -> (settings it reads, the artifacts and files it depends on, the function)
STAGE_TABLE = {
    # read's subject: subject.json and its model files (sequence.json records the left-hand fix they decide)
    "read": ((), lambda c: {"capture": c.capture_digest, "object": files_digest([c.object_dir / "object.json"]),
                            "subject": c.subject_digest}, _read),
    "label": (("label",), lambda c: {"capture": c.capture_digest, "object": c.object_digest,
                                     "subject": c.subject_digest}, _label),
    "clean": (("max_gap_s",), lambda c: {"capture": c.capture_digest, "labelled": c.digest(LABELLED)}, _clean),
    "object": (("outlier_mm", "export_rate", "allow_missing_markers", "object_sequence", "bridge_s"),
               lambda c: {"markers": c.digest(MARKERS), "object": c.object_digest}, _object),
    "hands": (("hand_smooth", "hand_sequence", "bridge_s", "export_rate", "allow_missing_markers"),
              lambda c: {"markers": c.digest(MARKERS), "subject": c.subject_digest}, _hands),
    "body": (("body_sequence",), lambda c: {"markers": c.digest(MARKERS), "subject": c.subject_digest,
                            "hands_fit": c.digest("hands.npz")}, _body),
    "contact": (("contact_threshold_mm", "penetration_cutoff_mm"),
                lambda c: {"sequence": c.digest("sequence.json"), "object_fit": c.digest("object.npz"),
                           "hands_fit": c.digest("hands.npz"), "object": c.object_digest,
                           "subject": c.subject_digest}, _contact),
    "export": (("export_glb", "export_ply", "export_rrd"),
               lambda c: {n: c.digest(n) for n in ("sequence.json", "object.npz", "hands.npz", MARKERS, "contact.npz")},
               _export),
    "report": ((), lambda c: {n: c.digest(n) for n in ("sequence.json", MARKERS, CLEAN_REPORT, "object.npz",
                                                      "hands.npz", "body.npz", "contact.npz")}, _report),
}


def check_force(force) -> set:
    """--force values -> a set of stage names; an unknown one is a one-line error listing the stages."""
    force = set(force or ())
    bad = sorted(force - set(STAGES) - set(ONCE) - {"all"})
    if bad:
        raise DatasetError(f"--force {bad[0]}: not a stage (stages: {', '.join(ONCE + STAGES)}, or all)")
    return set(STAGES) | set(ONCE) if "all" in force else force
