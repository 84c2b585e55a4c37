"""Running one sequence of a dataset: `run_sequence` runs the STAGES (articap.pipelines.runner.stages) into
DATASET/out/<subject>/<sequence>/, each only when its inputs (content hashes), settings or the articap version
changed since the manifest recorded it (articap.pipelines.runner.manifest), or when forced; `rerun_stage`
regenerates one stage and those after it. One run of a sequence at a time (a lock a kill releases); every
artifact is written under a temporary name and renamed, and temporaries a killed run left behind are
removed when the folder is next run. A sequence's log (log.txt) gets one line per stage and every warning;
the warnings are also kept in the manifest and said to the caller. Settings given for one sequence alone
(`articap contact --threshold-mm`) are kept in its settings.json and honoured by later runs.
"""
from __future__ import annotations

import contextlib
import functools
import time
import traceback
import warnings
from pathlib import Path

from articap.errors import ArticapError
from articap.pipelines.files.folders import writable_folder
from articap.pipelines.runner.dataset import Dataset, DatasetError
from articap.pipelines.runner.manifest import Manifest, files_digest
from articap.pipelines.runner.progress import progress_bar
from articap.pipelines.runner.stages import (
    FITS,
    STAGE_TABLE,
    STAGES,
    check_force,
    object_files,
    remove_temporaries,
    stage_settings,
    subject_files,
)

LOG = "log.txt"
LOCK = ".lock"   # held while a run works in the folder (sequence_lock)
PINNED = "settings.json"   # settings given for this sequence alone (articap contact --threshold-mm)


# -- per sequence ---------------------------------------------------------------------------------

class _Sequence:
    """What the stages of one sequence share: its entry, folder, manifest and lazily read inputs."""

    def __init__(self, dataset: Dataset, key: str):
        from articap.pipelines.files.project import read_subject

        self.dataset = dataset
        self.entry = dataset.sequence(key)
        self.folder = dataset.out_dir(self.entry)
        self.pinned = {k: v for k, v in read_pinned(self.folder).items() if k not in dataset.run_settings}
        self.settings = {**dataset.settings, **self.pinned}
        self.object_dir = dataset.objects[self.entry.object].folder
        if self.entry.has_no_subject:   # an object-only take: a subject without hand markers, and no file
            from articap.pipelines.files.subject import Subject

            self.subject_dir = None
            self.subject = Subject(self.folder / "(no subject)" / "subject.json", "open", {})
        else:
            self.subject_dir = dataset.subjects[self.entry.subject].folder
            self.subject = read_subject(self.subject_dir, hands_optional=True)
        self.manifest = Manifest(self.folder, key)
        self.progress = None   # bars: None = when stderr is a terminal
        self._solved = None
        self.previous = None   # the manifest entry of the stage running, as it was before (_run_stage)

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
    def left_fix(self):
        """The subject's left-hand shapedirs fix (operations.hands.decide_left_fix), decided once a run when a
        stage first needs it: the read stage records it in sequence.json, the hands stage fits with it."""
        from articap.pipelines.operations.hands import decide_left_fix

        return decide_left_fix(self.subject)

    @functools.cached_property
    def object_digest(self) -> str:
        """One hash of the object's files: a stage's input, hashed once per run (no mesh parsed for it)."""
        from articap.pipelines.files.project import load_object

        return files_digest(object_files(self.object_dir, load_object(self.object_dir, meshes=False)))

    @functools.cached_property
    def subject_digest(self) -> str:
        return "no subject" if self.subject_dir is None else files_digest(subject_files(self.subject))

    @functools.cached_property
    def capture_digest(self) -> str:
        return self.manifest.digest(self.entry.capture)

    @functools.cached_property
    def stream(self):
        """The capture as read (by the read and clean stages; the later ones load markers.npz), without the
        per-sample residuals: markers.npz does not keep them, so the clean stage need not carry a copy."""
        from articap.capture.formats import read_markers

        stream = read_markers(self.entry.capture)
        return stream if stream.residual is None else stream.replace(residual=None)

    @property
    def solved(self):
        """The solved-sequence folder opened once for the stages after the fits (contact, export, report): its
        tracks and posed hands are loaded once. Reopened when a stage before them wrote the folder again."""
        from articap.pipelines.files.sequence_folder import read_sequence

        if self._solved is None:
            from dataclasses import replace

            seq = read_sequence(self.folder)
            same = seq.object_dir is not None and seq.object_dir.resolve() == Path(self.object_dir).resolve()
            self._solved = replace(seq, loaded_object=self.obj) if same else seq
        return self._solved

    def log(self, message: str) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.path(LOG), "a", encoding="utf-8") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}\n")

def run_sequence(dataset: Dataset, key: str, *, force=(), progress: bool | None = None, echo=None) -> dict:
    """Run one sequence's stages -> {"sequence", "status": "done" | "up to date" | "failed", "reason",
    "seconds", "stages": {stage: "ran" | "up to date"}, "report": path or None, "recording": the
    <sequence>.rrd when the folder holds one (export_rrd), "warnings": n, "warning_lines": ["<stage>: <message>", ...]}.
    echo(line, warning) is called as each stage finishes (warning False: "  <stage>: ran") and for each
    warning a stage raises (warning True: "<key>: <stage>: <message>"); None says nothing.
    A user error (ArticapError) fails the sequence with its one line; a bug too, with its traceback in
    the log. Nothing is raised: one failing sequence must not stop a batch."""
    t0 = time.perf_counter()
    row = {"sequence": key, "status": "failed", "reason": "", "seconds": 0.0, "stages": {}, "report": None,
           "recording": None, "warnings": 0, "warning_lines": []}
    say = echo or (lambda line, warning: None)
    force = check_force(force)
    ctx = None
    try:
        ctx = _Sequence(dataset, key)
        ctx.progress = progress
        writable_folder(ctx.folder)
        with sequence_lock(ctx.folder, key):
            remove_temporaries(ctx.folder)
            bar = progress_bar(len(STAGES), key, progress)
            for stage in STAGES:
                bar.set_postfix_str(stage)
                row["stages"][stage], caught = _run_stage(ctx, stage, stage in force)
                row["warnings"] += len(caught)
                row["warning_lines"] += [f"{stage}: {m}" for m in caught]
                for m in caught:
                    say(f"{key}: {stage}: {m}", True)
                say(f"  {stage}: {row['stages'][stage]}", False)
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
            with contextlib.suppress(OSError):
                ctx.log(traceback.format_exc())
    row["seconds"] = time.perf_counter() - t0
    if ctx is not None:
        with contextlib.suppress(OSError):   # an unwritable folder already said so in the row's reason
            ctx.log(f"sequence {row['status']}: {row['reason']} ({row['seconds']:.1f} s)")
        if ctx.path("report.html").is_file():
            row["report"] = str(ctx.path("report.html"))
        if ctx.path(f"{ctx.entry.name}.rrd").is_file():   # this run's or an earlier one's (export_rrd)
            row["recording"] = str(ctx.path(f"{ctx.entry.name}.rrd"))
    return row


@contextlib.contextmanager
def sequence_lock(folder: Path, key: str):
    """One run of a sequence at a time: a second one exits with a line naming the process that holds it.
    The lock is the kernel's (flock): a killed run releases it."""
    try:
        import fcntl
    except ImportError:   # no flock on this system: no lock
        yield
        return
    import os

    path = folder / LOCK
    fh = open(path, "a+", encoding="utf-8")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            other = fh.read().strip() or "another process"
            raise DatasetError(f"{folder}: {key} is being run by process {other}; wait for it to finish "
                               "(or stop it), then run again") from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        yield
    finally:
        fh.close()


def _run_stage(ctx, stage: str, forced: bool) -> tuple[str, list[str]]:
    """Run a stage unless it is up to date -> ("ran" | "up to date", the messages of the warnings it raised)."""
    keys, inputs_of, fn = STAGE_TABLE[stage]
    inputs, settings = inputs_of(ctx), stage_settings(ctx, keys)
    if not forced and ctx.manifest.current(stage, inputs, settings):
        return "up to date", []
    ctx.obj   # loaded (its warnings said, its errors raised) before the stage, as when every run loaded it
    ctx.previous = ctx.manifest.stages.get(stage)   # what the stage last ran on (the export compares)
    ctx.manifest.drop(stage)   # from here until recorded, the stage is not done
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            outputs, stats = fn(ctx)
            if stage in FITS:
                ctx._solved = None   # the folder the later stages open changed
        finally:
            release_heap()
            said = list(dict.fromkeys(str(w.message) for w in caught))   # each once
            for m in said:
                ctx.log(f"{stage}: warning: {m}")
    seconds = time.perf_counter() - t0
    ctx.manifest.record(stage, inputs, settings, seconds, stats, outputs, warnings=said)
    ctx.log(f"{stage}: ran in {seconds:.2f} s; {_brief(stats)}")
    return "ran", said


@functools.cache
def _malloc_trim():
    import ctypes

    try:
        return ctypes.CDLL("libc.so.6").malloc_trim   # glibc
    except (OSError, AttributeError):
        return None


def release_heap() -> None:
    """Give the memory a stage freed back to the system. glibc keeps freed blocks below its mmap threshold in
    the heap, so without this the stages after the contact stage would go on holding its peak, which on a long
    capture grows with its length. Nothing where the C library is not glibc."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def _brief(stats: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in stats.items() if not isinstance(v, (dict, list))) or "-"


def rerun_stage(dataset: Dataset, key: str, stage: str, *, pin: dict | None = None, echo=None) -> dict:
    """Run one stage of a sequence again from the artifacts already there (`articap contact --dataset DATASET SEQ`:
    new labels from the cached fits), then the stages after it as the pipeline would (the report shows the
    new labels), and record them -> the stage's manifest entry. pin : settings given for this sequence
    (e.g. {"contact_threshold_mm": 2.0}) kept in its settings.json, so later runs of the pipeline or the
    batch honour them until they are given again (a value equal to articap.toml's removes the pin).
    The stages before it must have run: a one-line error says to run the pipeline first."""
    ctx = _Sequence(dataset.with_settings(pin) if pin else dataset, key)
    before = STAGES[:STAGES.index(stage)]
    missing = [s for s in before if s not in ctx.manifest.stages]
    if missing:
        raise DatasetError(f"{ctx.folder}: stage {missing[0]} has not run for {key}; run "
                           f"`articap pipeline {dataset.root} {key}` first")
    writable_folder(ctx.folder)
    say = echo or (lambda line, warning: None)
    with sequence_lock(ctx.folder, key):
        remove_temporaries(ctx.folder)
        for s in STAGES[STAGES.index(stage):]:
            status, caught = _run_stage(ctx, s, s == stage)
            for m in caught:
                say(f"{key}: {s}: {m}", True)
        if pin:   # it ran with them: keep them for the runs to come
            pin_settings(ctx.folder, {k: v for k, v in pin.items() if v != dataset.settings[k]},
                         drop=[k for k, v in pin.items() if v == dataset.settings[k]])
    return ctx.manifest.stages[stage]


def read_pinned(folder: Path) -> dict:
    """The settings pinned for one sequence (its settings.json), {} when none; a damaged file is an error."""
    import json

    from articap.pipelines.runner.dataset import SETTINGS

    path = Path(folder) / PINNED
    if not path.is_file():
        return {}
    try:
        spec = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError, OSError) as e:
        raise DatasetError(f"{path}: not readable JSON ({e}); delete it to follow articap.toml's settings") from None
    if not isinstance(spec, dict) or not set(spec) <= set(SETTINGS):
        raise DatasetError(f"{path}: expected {{setting: value}} of articap.toml's settings, got {spec!r}")
    return spec


def pin_settings(folder: Path, values: dict, drop=()) -> None:
    """Keep `values` for this sequence (settings.json beside its outputs), and forget the `drop` keys."""
    import json

    from articap.capture.formats.atomic import write_text

    spec = {**{k: v for k, v in read_pinned(folder).items() if k not in drop}, **values}
    path = Path(folder) / PINNED
    if spec:
        write_text(path, json.dumps(spec, indent=1) + "\n")
    else:
        path.unlink(missing_ok=True)
