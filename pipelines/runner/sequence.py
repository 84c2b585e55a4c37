"""Running the pipeline on a dataset: the file side of the stages (articap.pipelines.operations.stages).

Per object once, `prepare_object`: its axis calibration (calib.json), unless it is rigid, declares its axis,
or has a calibration already. Per subject once, `prepare_subject`: stage I (shape and marker offsets per
hand) stored in subject.json. Per sequence, `run_sequence` runs STAGES into DATASET/out/<subject>/<sequence>/,
each stage only when its inputs (content hashes), settings or the articap version changed since the
manifest recorded it (articap.pipelines.runner.manifest), or when forced. Every artifact is written under a
temporary name and renamed; temporaries a killed run left behind are removed when the folder is next
run. A sequence's log (log.txt) gets one line per stage and every warning.
"""
from __future__ import annotations

import contextlib
import functools
import sys
import time
import traceback
import warnings
from pathlib import Path

import numpy as np

from articap.errors import ArticapError
from articap.pipelines.runner.dataset import Dataset, DatasetError, subject_calibration
from articap.pipelines.runner.manifest import Manifest, files_digest

STAGES = ("read", "clean", "object", "hands", "contact", "export", "report")
ONCE = ("calibrate", "stage1")        # per object, per subject
FITS = ("read", "clean", "object", "hands")   # the stages that write what the later ones open
LOG = "log.txt"
MARKERS = "markers.npz"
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


def object_files(folder, obj) -> list[Path]:
    """What an object's solve depends on: object.json, calib.json and the part meshes (obj: its loaded object)."""
    folder = Path(folder)
    meshes = [folder / obj.mesh_files.get(p, f"{p}.obj") for p in obj.meshes]
    return [folder / "object.json", folder / "calib.json", *meshes]


def subject_files(subject) -> list[Path]:
    """What a subject's fits depend on: subject.json (stage I is stored there) and model files it names."""
    files = [subject.path]
    specs = subject.model.values() if isinstance(subject.model, dict) else [subject.model]
    for spec in specs:
        p = Path(str(spec))
        if str(spec).lower() != "open" and p.exists():
            files += sorted(q for q in p.iterdir() if q.is_file()) if p.is_dir() else [p]
    return files


# -- once per object and per subject ----------------------------------------------------------------

def prepare_object(dataset: Dataset, name: str, *, force: bool = False, capture=None, rest_frame=None,
                   topic=None) -> dict:
    """Calibrate an object's axis when it needs one (articap.pipelines.operations.calibrate) -> {"object",
    "status", "reason", "seconds", "calibration" (None when nothing ran), "frames"}. capture : instead of
    the one articap.toml names."""
    from articap.capture.formats import read_markers
    from articap.pipelines.files.project import load_calibration, load_object, save_calibration

    if name not in dataset.objects:
        raise DatasetError(f"{dataset.root}: no object {name!r} (the dataset has {', '.join(dataset.objects) or 'none'})")
    ent = dataset.objects[name]
    t0 = time.perf_counter()
    obj = load_object(ent.folder, meshes=False)   # whether calib.json is current: the markers, not the meshes
    row = {"object": name, "status": "up to date", "seconds": 0.0, "calibration": None, "frames": 0}
    if obj.is_rigid:
        return {**row, "reason": "rigid: no axis to calibrate"}
    if not force:
        with contextlib.suppress(ArticapError):
            if load_calibration(ent.folder, obj) is not None:
                return {**row, "reason": "has its calibration"}
    obj = load_object(ent.folder)
    capture = ent.calibration if capture is None else Path(capture)
    if capture is None:
        raise DatasetError(f"{dataset.root}: object {name} has no calib.json and no calibration capture "
                           f"([objects.{name}] calibration = \"captures/<subject>/{name}_calib.c3d\")")
    from articap.pipelines.operations.calibrate import calibrate

    stream = read_markers(capture, topic=topic)
    cal = calibrate(obj, stream, rest_frame=rest_frame, max_rms_mm=dataset.settings["calibration_max_rms_mm"],
                    allow_missing=dataset.settings["allow_missing_markers"], folder=ent.folder)
    save_calibration(ent.folder, cal)
    return {**row, "status": "done", "seconds": time.perf_counter() - t0, "calibration": cal,
            "frames": stream.n_frames, "reason": f"axis from {capture.name}, RMS {cal.rms_mm:.3f} mm"}


def prepare_subject(dataset: Dataset, name: str, *, force: bool = False) -> dict:
    """Stage I of a subject's hands when not stored yet (articap.pipelines.operations.hands.stage_one),
    stored in subject.json after each hand -> {"subject", "status", "reason", "seconds"}."""
    from articap.capture.formats import read_markers
    from articap.pipelines.files.project import read_subject, write_subject
    from articap.pipelines.operations.hands import (
        NoHandMarkers,
        hand_models,
        has_usable_fit,
        open_fits_stored,
        stage_one,
    )

    ent = dataset.subjects[name]
    t0 = time.perf_counter()
    subject = read_subject(ent.folder)
    sides = {m["side"] for m in subject.markers.values()}
    if not force and open_fits_stored(subject, sorted(sides)):   # known from subject.json: no hand model built
        stale = set()
    else:
        stale = {s for s, m in hand_models(subject, sorted(sides)).items() if not has_usable_fit(subject, s, m.name)}
    if not force and not stale:
        return {"subject": name, "status": "up to date", "reason": "stage I stored in subject.json", "seconds": 0.0}
    capture = subject_calibration(dataset, name)
    try:   # a stored fit of another layout or model is stale: the runner fits it again
        _, info = stage_one(subject, read_markers(capture), refit=force or stale, on_fit=write_subject,
                            allow_missing=dataset.settings["allow_missing_markers"])
    except NoHandMarkers as e:
        raise DatasetError(f"subject {name}: stage I: {e}") from None
    if not info:   # the hands still lacking a fit are not in this capture: their sequences will say so
        return {"subject": name, "status": "up to date", "seconds": 0.0,
                "reason": f"{capture.name} sees no hand that lacks a stage I fit"}
    what = ", ".join(f"{s} {i['frames']} frames rms {i['rms_mm']:.2f} mm" for s, i in info.items())
    return {"subject": name, "status": "done", "reason": f"stage I on {capture.name}: {what}",
            "seconds": time.perf_counter() - t0}


# -- per sequence ---------------------------------------------------------------------------------

class _Sequence:
    """What the stages of one sequence share: its entry, folder, manifest and lazily read inputs."""

    def __init__(self, dataset: Dataset, key: str):
        from articap.pipelines.files.project import read_subject

        self.dataset = dataset
        self.entry = dataset.sequence(key)
        self.settings = dataset.settings
        self.folder = dataset.out_dir(self.entry)
        self.object_dir = dataset.objects[self.entry.object].folder
        self.subject_dir = dataset.subjects[self.entry.subject].folder
        self.subject = read_subject(self.subject_dir)
        self.manifest = Manifest(self.folder, key)
        self.progress = None   # bars: None = when stderr is a terminal
        self._solved = None

    def path(self, name: str) -> Path:
        return self.folder / name

    def digest(self, name: str) -> str | None:
        """Content hash of an artifact of this folder (None when absent)."""
        p = self.path(name)
        return self.manifest.digest(p) if p.is_file() else None

    @functools.cached_property
    def obj(self):
        """The object with its meshes, loaded when a stage runs (_run_stage): checking what is up to date
        needs only content hashes."""
        from articap.pipelines.files.project import load_object

        return load_object(self.object_dir)

    @functools.cached_property
    def object_digest(self) -> str:
        """One hash of the object's files: a stage's input, hashed once per run (no mesh parsed for it)."""
        from articap.pipelines.files.project import load_object

        return files_digest(object_files(self.object_dir, load_object(self.object_dir, meshes=False)))

    @functools.cached_property
    def subject_digest(self) -> str:
        return files_digest(subject_files(self.subject))

    @functools.cached_property
    def capture_digest(self) -> str:
        return self.manifest.digest(self.entry.capture)

    @functools.cached_property
    def stream(self):
        """The capture as read (by the read and clean stages, which lets it go: the later ones load
        markers.npz)."""
        from articap.capture.formats import read_markers

        return read_markers(self.entry.capture)

    @property
    def solved(self):
        """The solved-sequence folder opened once for the stages after the fits (contact, export, report): its
        tracks and posed hands are loaded once. Reopened when a stage before them wrote the folder again."""
        from articap.pipelines.files.sequence_folder import read_sequence

        if self._solved is None:
            self._solved = read_sequence(self.folder)
        return self._solved

    def log(self, message: str) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.path(LOG), "a", encoding="utf-8") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}\n")


def _settings(ctx, keys) -> dict:
    return {k: ctx.settings[k] for k in keys}


def _read(ctx):
    from articap.pipelines.files.sequence_folder import write_sequence
    from articap.pipelines.operations.hands import left_fix_record
    from articap.pipelines.operations.markers import check_markers

    stream = ctx.stream
    stats = check_markers(stream, ctx.obj, ctx.subject)
    # the hands stage fits the left hand with this same decision (operations.hands.hand_models)
    path = write_sequence(ctx.folder, name=ctx.entry.name, rate=stream.rate, first_frame=stream.first_frame,
                          frames=stream.n_frames, object_dir=ctx.object_dir, subject_dir=ctx.subject_dir,
                          left_shapedirs_fix=left_fix_record(ctx.subject))
    return [path], stats


def _clean(ctx):
    import json

    from articap.capture.formats.atomic import write_text
    from articap.pipelines.operations.markers import clean_markers

    raw = ctx.stream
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
    stream = load_markers(ctx.path(MARKERS))
    sol, stats = solve(ctx.obj, cal, stream, outlier_mm=ctx.settings["outlier_mm"], folder=ctx.object_dir,
                       allow_missing=ctx.settings["allow_missing_markers"])
    written = save_solution(ctx.folder, ctx.entry.name, sol, cal, export_rate=_export_rate(ctx),
                            provenance=_provenance(ctx, stream, f"object:{ctx.obj.name}"))
    return list(written), stats


def _hands(ctx):
    from articap.pipelines.files.solutions import save_hands
    from articap.pipelines.operations.hands import NoHandMarkers, stage_two

    stream = load_markers(ctx.path(MARKERS))
    try:
        fits, stats = stage_two(ctx.subject, stream, smooth=ctx.settings["hand_smooth"],
                                allow_missing=ctx.settings["allow_missing_markers"])
    except NoHandMarkers as e:   # an object-only take: said, not failed
        for p in (ctx.path("hands.npz"), ctx.path(f"{ctx.entry.name}.mano.npy")):
            p.unlink(missing_ok=True)   # an older fit must not linger
        warnings.warn(f"hands skipped: {e}")
        return [], {"hands": "none of the subject's hand markers is seen"}
    prov = _provenance(ctx, stream, f"subject:{ctx.subject.folder.name}")
    return list(save_hands(ctx.folder, ctx.entry.name, fits, provenance=prov, export_rate=_export_rate(ctx))), stats


def _contact(ctx):
    from articap.pipelines.operations.contact import CONTACT_FILE, HEATMAP_FILES, run_contact
    from articap.solvers.contact import ContactConfig

    if not ctx.path("hands.npz").is_file():
        for name in (CONTACT_FILE, *HEATMAP_FILES):
            ctx.path(name).unlink(missing_ok=True)
        return [], {"contact": "no hands in this sequence"}
    cfg = ContactConfig(penetration_cutoff_m=ctx.settings["penetration_cutoff_mm"] / 1e3)
    with np.load(ctx.path("hands.npz")) as z:
        hands = sum(k.endswith("_valid") for k in z.files)
    bar = progress_bar(hands * ctx.solved.frames, f"{ctx.entry.key} contact", ctx.progress, unit="frame")
    try:
        result = run_contact(ctx.solved, threshold_mm=ctx.settings["contact_threshold_mm"], config=cfg,
                             progress=bar.update)
    finally:
        bar.close()
    return result["written"], result["stats"]


def _export(ctx):
    """What the settings ask for beyond the ARCTIC npy (written with the fits): the animated GLB, PLY per frame.
    An export the settings no longer ask for is removed, so the folder holds what the manifest says."""
    import shutil

    from articap.pipelines.outputs.meshes import write_glb, write_ply_frames

    glb, meshes = ctx.path(f"{ctx.entry.name}.glb"), ctx.path("meshes")
    outputs = []
    if ctx.settings["export_glb"]:
        outputs.append(write_glb(ctx.solved, glb))
    else:
        glb.unlink(missing_ok=True)
    shutil.rmtree(meshes, ignore_errors=True)   # frames of an earlier run (other validity) must not linger
    if ctx.settings["export_ply"]:
        outputs += write_ply_frames(ctx.solved, meshes)
    return outputs, {"glb": bool(ctx.settings["export_glb"]), "ply_frames": len(outputs) - bool(ctx.settings["export_glb"])}


def _report(ctx):
    from articap.pipelines.outputs.report_page import write_report

    return [write_report(ctx.solved)], {}


#: stage -> (settings it reads, the artifacts and files it depends on, the function)
_STAGES = {
    # read's subject: subject.json and its model files (sequence.json records the left-hand fix they decide)
    "read": ((), lambda c: {"capture": c.capture_digest, "object": files_digest([c.object_dir / "object.json"]),
                            "subject": c.subject_digest}, _read),
    "clean": (("max_gap_s",), lambda c: {"capture": c.capture_digest}, _clean),
    "object": (("outlier_mm", "export_rate", "allow_missing_markers"), lambda c: {"markers": c.digest(MARKERS),
                                           "object": c.object_digest}, _object),
    "hands": (("hand_smooth", "export_rate", "allow_missing_markers"), lambda c: {"markers": c.digest(MARKERS),
                                           "subject": c.subject_digest}, _hands),
    "contact": (("contact_threshold_mm", "penetration_cutoff_mm"),
                lambda c: {"sequence": c.digest("sequence.json"), "object_fit": c.digest("object.npz"),
                           "hands_fit": c.digest("hands.npz"), "object": c.object_digest,
                           "subject": c.subject_digest}, _contact),
    "export": (("export_glb", "export_ply"),
               lambda c: {n: c.digest(n) for n in ("sequence.json", "object.npz", "hands.npz", MARKERS)}, _export),
    "report": ((), lambda c: {n: c.digest(n) for n in ("sequence.json", MARKERS, CLEAN_REPORT, "object.npz",
                                                      "hands.npz", "contact.npz")}, _report),
}


def check_force(force) -> set:
    """--force values -> a set of stage names; an unknown one is a one-line error listing the stages."""
    force = set(force or ())
    bad = sorted(force - set(STAGES) - set(ONCE) - {"all"})
    if bad:
        raise DatasetError(f"--force {bad[0]}: not a stage (stages: {', '.join(ONCE + STAGES)}, or all)")
    return set(STAGES) | set(ONCE) if "all" in force else force


def run_sequence(dataset: Dataset, key: str, *, force=(), progress: bool | None = None) -> dict:
    """Run one sequence's stages -> {"sequence", "status": "done" | "up to date" | "failed", "reason",
    "seconds", "stages": {stage: "ran" | "up to date"}, "report": path or None, "warnings": n}.
    A user error (ArticapError) fails the sequence with its one line; a bug too, with its traceback in
    the log. Nothing is raised: one failing sequence must not stop a batch."""
    t0 = time.perf_counter()
    row = {"sequence": key, "status": "failed", "reason": "", "seconds": 0.0, "stages": {}, "report": None,
           "warnings": 0}
    force = check_force(force)
    ctx = None
    try:
        ctx = _Sequence(dataset, key)
        ctx.progress = progress
        remove_temporaries(ctx.folder)
        bar = progress_bar(len(STAGES), key, progress)
        for stage in STAGES:
            bar.set_postfix_str(stage)
            row["stages"][stage], n_warn = _run_stage(ctx, stage, stage in force)
            row["warnings"] += n_warn
            bar.update()
        bar.close()
        ran = [s for s, v in row["stages"].items() if v == "ran"]
        row["status"] = "done" if ran else "up to date"
        row["reason"] = f"ran {', '.join(ran)}" if ran else "nothing changed"
    except ArticapError as e:
        row["reason"] = str(e)
    except Exception as e:  # noqa: BLE001 - a bug fails its sequence, not the batch; the traceback goes to the log
        row["reason"] = f"internal error ({type(e).__name__}: {e}); traceback in {LOG}"
        if ctx is not None:
            ctx.log(traceback.format_exc())
    row["seconds"] = time.perf_counter() - t0
    if ctx is not None:
        ctx.log(f"sequence {row['status']}: {row['reason']} ({row['seconds']:.1f} s)")
        if ctx.path("report.html").is_file():
            row["report"] = str(ctx.path("report.html"))
    return row


def _run_stage(ctx, stage: str, forced: bool) -> tuple[str, int]:
    keys, inputs_of, fn = _STAGES[stage]
    inputs, settings = inputs_of(ctx), _settings(ctx, keys)
    if not forced and ctx.manifest.current(stage, inputs, settings):
        return "up to date", 0
    ctx.obj   # loaded (its warnings said, its errors raised) before the stage, as when every run loaded it
    ctx.manifest.drop(stage)   # from here until recorded, the stage is not done
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            outputs, stats = fn(ctx)
            if stage in FITS:
                ctx._solved = None   # the folder the later stages open changed
        finally:
            for w in caught:
                ctx.log(f"{stage}: warning: {w.message}")
    seconds = time.perf_counter() - t0
    ctx.manifest.record(stage, inputs, settings, seconds, stats, outputs)
    ctx.log(f"{stage}: ran in {seconds:.2f} s; {_brief(stats)}")
    return "ran", len(caught)


def _brief(stats: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in stats.items() if not isinstance(v, (dict, list))) or "-"


def progress_bar(total: int, desc: str, enabled: bool | None, unit: str = "stage", leave: bool = False):
    """A tqdm bar on stderr when it is a terminal (enabled None) or when asked; silent otherwise."""
    on = sys.stderr.isatty() if enabled is None else enabled
    if not on:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=leave, file=sys.stderr)


class _NoBar:
    """A bar that is off: what tqdm(disable=True) does for the calls made here (nothing), without importing tqdm."""

    def update(self, n=1):
        pass

    def set_postfix_str(self, s="", refresh=True):
        pass

    def close(self):
        pass


def rerun_stage(dataset: Dataset, key: str, stage: str) -> dict:
    """Run one stage of a sequence again from the artifacts already there (`articap contact --dataset DATASET SEQ`:
    new labels from the cached fits) and record it -> the stage's statistics. The stages before it must
    have run: a one-line error says to run the pipeline first."""
    ctx = _Sequence(dataset, key)
    before = STAGES[:STAGES.index(stage)]
    missing = [s for s in before if s not in ctx.manifest.stages]
    if missing:
        raise DatasetError(f"{ctx.folder}: stage {missing[0]} has not run for {key}; run "
                           f"`articap pipeline {dataset.root} {key}` first")
    remove_temporaries(ctx.folder)
    _run_stage(ctx, stage, True)
    return ctx.manifest.stages[stage]
