"""A dataset folder and its articap.toml: objects, subjects, sequences and the settings of every stage.

    DATASET/articap.toml
    DATASET/objects/<object>/object.json        (+ meshes; calib.json is written by calibration)
    DATASET/subjects/<subject>/subject.json     (+ model files; stage I results are stored here)
    DATASET/captures/<subject>/<sequence>.c3d | .mcap
    DATASET/out/<subject>/<sequence>/           one solved-sequence folder per sequence (written)

articap.toml:
    [dataset]  name = "lab2026"
    [settings] defaults of every stage (SETTINGS below); a run overrides them with --set key=value
    [objects.<name>]  folder = "objects/<name>" (default), calibration = "captures/s01/<name>_calib.c3d"
                      (optional when calib.json or a declared axis exists, or the object is rigid)
    [subjects.<name>] folder = "subjects/<name>" (default), calibration = the capture stage I fits from
                      (default: the subject's first sequence whose capture exists)
    [[sequences]]     subject, name, object, capture (paths relative to the dataset folder); an entry
                      naming no subject is an object-only take, its folder out/<name>/

A capture under captures/<subject>/ that no [[sequences]] entry names, and that is no object's or subject's
calibration, is a sequence by ARCTIC's naming convention <object>_<action>_<nn> (object = the first word);
an object or subject with a folder under objects/ or subjects/ needs no table.

What is wrong with one entry (a [[sequences]] entry's missing capture, unknown object or subject or missing
key; an object's or subject's missing folder or calibration capture) is that entry's `problem`, one line
naming it: a run fails only on what it runs (Dataset.sequence raises it, runner.batch gives the sequence a
failed row, and the problems of what a run leaves out are warnings, Dataset.warn_problems). What is wrong
with the file (unreadable, not TOML, a table of the wrong type, a bad setting, an unknown table or key
anywhere, with the closest known name) is an error, one line naming articap.toml.
"""
from __future__ import annotations

import difflib
import re
import tomllib
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

from articap.errors import ArticapError

CONFIG = "articap.toml"
CAPTURE_SUFFIXES = (".c3d", ".mcap")
ARCTIC_NAME = re.compile(r"^(?P<object>[A-Za-z0-9]+)_(?P<action>[A-Za-z0-9]+)_(?P<nn>\d+)$")

#: what articap.toml may hold: its tables, and the keys of each ([settings]: SETTINGS below)
TABLES = ("dataset", "settings", "objects", "subjects", "sequences")
DATASET_KEYS = ("name", "seed", "simulated")   # seed, simulated: what `articap synth` records of its dataset
ENTITY_KEYS = ("folder", "calibration")        # [objects.<name>], [subjects.<name>]
SEQUENCE_KEYS = ("subject", "name", "object", "capture")

#: every setting a stage reads, with its default and what it means (the README lists them too)
SETTINGS = {
    "allow_missing_markers": (False, "read: go on when the capture lacks some markers of object.json or subject.json"),
    "label": (False, "label: label the capture even when every trajectory is named (swaps fixed, ghosts left out)"),
    "max_gap_s": (0.1, "clean: longest gap filled, seconds"),
    "outlier_mm": (3.0, "object: drop a marker sample farther than this from the solved object, mm"),
    "object_sequence": (True, "object: estimate the whole sequence at once (false: each frame on its own)"),
    "bridge_s": (0.25, "object and hands: longest run of unsolvable frames the sequence estimates bridge, seconds"),
    "calibration_max_rms_mm": (3.0, "calibrate: refuse an axis fit with a larger RMS marker residual, mm"),
    "hand_smooth": (0, "hands: temporal smoothing sweeps of the tracked stage II (before hand_sequence when on)"),
    "hand_sequence": (True, "hands: stage II as one sequence estimate of every frame (false: per frame, as tracked)"),
    "body_sequence": (True, "body: stage II as one sequence estimate of every frame (false: per frame, as tracked)"),
    "contact_threshold_mm": (3.0, "contact: under-shooting distance that counts as contact, mm"),
    "penetration_cutoff_mm": (10.0, "contact: deepest penetration labelled as contact, mm"),
    "export_glb": (False, "export: one animated GLB of the sequence"),
    "export_ply": (False, "export: PLY meshes of every frame"),
    "export_rrd": (False, "export: a Rerun recording <sequence>.rrd (pip install 'articap[view]')"),
    "export_rate": (0.0, "object, hands: the ARCTIC npy at this rate in Hz, slerp for rotations (0: the capture's)"),
}


class DatasetError(ArticapError):
    """A dataset folder or articap.toml that cannot be used as it is."""


@dataclass(frozen=True)
class Entity:
    """An object or a subject: its folder and the capture it is calibrated from (None: none named).
    problem: why the sequences needing it cannot run, one line naming it (None: nothing wrong seen)."""
    name: str
    folder: Path
    calibration: Path | None = None
    problem: str | None = None


@dataclass(frozen=True)
class SequenceEntry:
    """A sequence. problem: why it cannot run, one line naming it (None: nothing wrong seen); an entry with a
    problem may lack its object ("") or capture (None). entry: its number among the [[sequences]] (1 for the
    first), 0 when found by ARCTIC's naming."""
    subject: str
    name: str
    object: str
    capture: Path | None
    problem: str | None = None
    entry: int = 0

    @property
    def key(self) -> str:
        """"<subject>/<sequence>": unique in a dataset, and the output folder under out/ ("[[sequences]] #<n>"
        for an entry lacking its subject or name)."""
        if self.subject and self.name:
            return f"{self.subject}/{self.name}"
        return self.name if self.name and self.entry and self.has_no_subject else f"[[sequences]] #{self.entry}"

    @property
    def has_no_subject(self) -> bool:
        """A [[sequences]] entry naming no subject: an object-only take, its folder out/<name>/."""
        return not self.subject


@dataclass(frozen=True)
class Dataset:
    root: Path
    name: str
    settings: dict
    objects: dict = field(default_factory=dict)      # name -> Entity
    subjects: dict = field(default_factory=dict)     # name -> Entity
    sequences: tuple = ()                            # SequenceEntry, in config then discovery order
    run_settings: dict = field(default_factory=dict)  # the --set overrides of this run (with_settings)

    @property
    def out(self) -> Path:
        return self.root / "out"

    def out_dir(self, seq: SequenceEntry) -> Path:
        return self.out / seq.name if seq.has_no_subject else self.out / seq.subject / seq.name

    def sequence(self, key: str) -> SequenceEntry:
        """The entry of "<subject>/<sequence>", or a one-line error: its problem, or listing a few that exist."""
        for s in self.sequences:
            if s.key == key:
                if s.problem:
                    raise DatasetError(s.problem)
                return s
        some = ", ".join(s.key for s in self.sequences[:6]) or "none"
        raise DatasetError(f"{self.root / CONFIG}: no sequence {key!r} (expected SUBJECT/SEQUENCE; the dataset "
                           f"has {some}{', ...' if len(self.sequences) > 6 else ''})")

    def select(self, pattern: str | None) -> list[SequenceEntry]:
        """Sequences whose key matches a glob ("s01/*", "*/box_*"); all for None."""
        from fnmatch import fnmatchcase

        if pattern is None:
            return list(self.sequences)
        chosen = [s for s in self.sequences if fnmatchcase(s.key, pattern)]
        if not chosen:
            raise DatasetError(f"{self.root}: no sequence matches {pattern!r}")
        return chosen

    def with_settings(self, overrides: dict) -> "Dataset":
        return replace(self, settings={**self.settings, **overrides}, run_settings={**self.run_settings, **overrides})

    def problems(self, running=()) -> list[str]:
        """The problems (one line each) of what a run of the sequences `running` leaves out: the other
        sequences, and the objects and subjects that none of its sequences without a problem needs. (The run
        fails on the problems of its own sequences and of what they need.)"""
        keys = {s.key for s in running}
        needed = {("objects", s.object) for s in running if not s.problem}
        needed |= {("subjects", s.subject) for s in running if not s.problem and s.subject}
        lines = [s.problem for s in self.sequences if s.problem and s.key not in keys]
        for kind in ("objects", "subjects"):
            lines += [e.problem for name, e in getattr(self, kind).items() if e.problem and (kind, name) not in needed]
        return lines

    def warn_problems(self, running=()) -> list[str]:
        """One warning for each of problems(running) -> those lines."""
        lines = self.problems(running)
        for line in lines:
            warnings.warn(line, stacklevel=2)
        return lines


def parse_setting(text: str) -> tuple[str, object]:
    """"key=value" of --set -> (key, value typed like the setting's default); one-line error otherwise."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or key not in SETTINGS:
        raise DatasetError(f"--set {text!r}: expected KEY=VALUE with KEY one of {', '.join(SETTINGS)}")
    return key, _typed(key, raw.strip(), f"--set {text!r}")


def _typed(key: str, value, where: str):
    default = SETTINGS[key][0]
    kind = type(default)
    try:
        if kind is bool:
            if isinstance(value, bool):
                return value
            if str(value).lower() in ("true", "1", "yes", "on"):
                return True
            if str(value).lower() in ("false", "0", "no", "off"):
                return False
            raise ValueError
        if isinstance(value, bool):
            raise ValueError
        v = kind(value)
        if kind is int and float(value) != v:
            raise ValueError
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: {key} must be {kind.__name__} like {default!r}, got {value!r}") from None
    if kind is not bool and v < 0:
        raise DatasetError(f"{where}: {key} must be >= 0, got {value!r}")
    return v


def load_dataset(root) -> Dataset:
    """Read DATASET/articap.toml and find the sequences (module docstring)."""
    root = Path(root)
    path = root / CONFIG
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    if not path.is_file():
        raise DatasetError(f"{root}: not a dataset folder (no {CONFIG}); `articap synth {root}` writes an example")
    try:
        cfg = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: not valid TOML ({e})") from None
    _check_tables(cfg, path)
    info = _table(cfg, "dataset", path)
    _check_keys(info, DATASET_KEYS, path, "[dataset]")
    name = str(info.get("name", root.name))
    settings = {k: v[0] for k, v in SETTINGS.items()}
    _check_keys(_table(cfg, "settings", path), tuple(SETTINGS), path, "[settings]", "setting")
    for key, value in _table(cfg, "settings", path).items():
        settings[key] = _typed(key, value, f"{path}: [settings]")
    objects = _entities(root, path, cfg, "objects")
    subjects = _entities(root, path, cfg, "subjects")
    sequences = _sequences(root, path, cfg, objects, subjects)
    return Dataset(root=root, name=name, settings=settings, objects=objects, subjects=subjects,
                   sequences=tuple(sequences))


def _table(cfg: dict, key: str, path: Path) -> dict:
    t = cfg.get(key, {})
    if not isinstance(t, dict):
        raise DatasetError(f"{path}: [{key}] must be a table")
    return t


def _closest(key: str, known) -> str:
    """"did you mean X?" with the closest known name (difflib's), else the known names."""
    close = difflib.get_close_matches(str(key), list(known), n=1)
    return f"did you mean {close[0]}?" if close else f"known: {', '.join(known) or 'none'}"


def _check_tables(cfg: dict, path: Path) -> None:
    """An unknown table (a typo: [setings]) or key at the top of articap.toml: a one-line error."""
    shown = {t: "[[sequences]]" if t == "sequences" else f"[{t}]" for t in TABLES}
    for key, value in cfg.items():
        if key in TABLES:
            continue
        close = difflib.get_close_matches(key, TABLES, n=1)
        hint = f"did you mean {shown[close[0]]}?" if close else f"known: {', '.join(shown.values())}"
        if isinstance(value, dict):
            raise DatasetError(f"{path}: [{key}]: unknown table ({hint})")
        if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            raise DatasetError(f"{path}: [[{key}]]: unknown table ({hint})")
        raise DatasetError(f"{path}: {key}: unknown key at the top, outside any table ({hint})")


def _check_keys(table: dict, known: tuple, path: Path, where: str, what: str = "key") -> None:
    """An unknown key of a table (a typo: calibraton = under [objects.box]): a one-line error."""
    for key in table:
        if key not in known:
            raise DatasetError(f"{path}: {where} {key}: unknown {what} ({_closest(key, known)})")


def _entities(root: Path, path: Path, cfg: dict, kind: str) -> dict:
    """objects or subjects: the tables of articap.toml, then the folders under DATASET/<kind>/ no table names."""
    what = "object.json" if kind == "objects" else "subject.json"
    out = {}
    for name, spec in _table(cfg, kind, path).items():
        if isinstance(spec, str):   # `box = "objects/box"`: a folder only
            spec = {"folder": spec}
        if not isinstance(spec, dict):
            out[name] = Entity(name, root / kind / name,
                               problem=f"{path}: [{kind}.{name}] must be a table (or the folder, a string)")
            continue
        _check_keys(spec, ENTITY_KEYS, path, f"[{kind}.{name}]")
        folder = _path(root, spec.get("folder", f"{kind}/{name}"))
        cal = spec.get("calibration")
        cal = None if cal is None else _path(root, cal)
        problem = None
        if not (folder / what).is_file():
            problem = f"{path}: [{kind}.{name}]: {folder / what} does not exist"
        elif cal is not None and not cal.is_file():
            problem = f"{path}: [{kind}.{name}] calibration: {cal} does not exist"
        out[name] = Entity(name, folder, cal, problem)
    if (root / kind).is_dir():
        for folder in sorted((root / kind).iterdir()):
            if folder.name not in out and (folder / what).is_file():
                out[folder.name] = Entity(folder.name, folder)
    return out


def _path(root: Path, p) -> Path:
    p = Path(str(p))
    return p if p.is_absolute() else root / p


def _sequences(root, path, cfg, objects, subjects) -> list[SequenceEntry]:
    entries = cfg.get("sequences", [])
    if not isinstance(entries, list):
        raise DatasetError(f"{path}: sequences must be an array of tables ([[sequences]])")
    seqs, named, numbers = [], set(), {}   # numbers: key -> the [[sequences]] naming it
    for i, e in enumerate(entries, 1):
        where = f"{path}: [[sequences]] #{i}"
        if not isinstance(e, dict):
            seqs.append(SequenceEntry("", "", "", None, f"{where}: must be a table", i))
            continue
        _check_keys(e, SEQUENCE_KEYS, path, f"[[sequences]] #{i}")
        subject, name, obj = (str(e.get(k, "")) for k in ("subject", "name", "object"))
        cap = _path(root, e["capture"]) if "capture" in e else None
        if cap is not None:
            named.add(cap.resolve())   # no second sequence by discovery, whatever is wrong with this one
        if subject and name:
            where = f"{path}: sequence {subject}/{name}"
        if not subject and name:   # no subject: an object-only take (no hands to fit)
            where = f"{path}: sequence {name}"
        lacking = [k for k in SEQUENCE_KEYS if k not in e and k != "subject"]
        if lacking:
            problem = f"{where}{f' ([[sequences]] #{i})' if subject and name else ''}: lacks {', '.join(lacking)}"
        elif obj not in objects:
            problem = (f"{where}: object {obj!r} is neither an [objects] table nor a folder objects/{obj} with "
                       "object.json")
        elif subject and subject not in subjects:
            problem = (f"{where}: subject {subject!r} is neither a [subjects] table nor a folder "
                       f"subjects/{subject} with subject.json")
        elif not cap.is_file():
            problem = f"{where}: capture {cap} does not exist"
        else:
            problem = None
        entry = SequenceEntry(subject, name, obj, cap, problem, i)
        numbers.setdefault(entry.key, []).append(i)
        if len(numbers[entry.key]) == 1:
            seqs.append(entry)
    for n, s in enumerate(seqs):   # one sequence named by two entries: neither is run
        if len(numbers[s.key]) > 1:
            seqs[n] = replace(s, problem=f"{path}: sequence {s.key}: named by [[sequences]] "
                                         f"{' and '.join(f'#{i}' for i in numbers[s.key])}; give each its own name")
    calibrations = {e.calibration.resolve() for e in (*objects.values(), *subjects.values()) if e.calibration}
    seqs += _discovered(root, objects, subjects, named | calibrations, set(numbers))
    return seqs


def _discovered(root, objects, subjects, taken: set, keys: set) -> list[SequenceEntry]:
    """Captures under captures/<subject>/ no entry names, by ARCTIC's <object>_<action>_<nn>; others warned about."""
    found, skipped = [], []
    base = root / "captures"
    if not base.is_dir():
        return found
    for folder in sorted(p for p in base.iterdir() if p.is_dir()):
        for cap in sorted(p for p in folder.iterdir() if p.suffix.lower() in CAPTURE_SUFFIXES):
            if cap.resolve() in taken:
                continue
            m = ARCTIC_NAME.match(cap.stem)
            key = f"{folder.name}/{cap.stem}"
            if m is None or m["object"] not in objects or folder.name not in subjects or key in keys:
                skipped.append(cap.relative_to(root).as_posix())
                continue
            keys.add(key)
            found.append(SequenceEntry(folder.name, cap.stem, m["object"], cap))
    if skipped:
        warnings.warn(f"{root}: {len(skipped)} capture(s) are no sequence (not <object>_<action>_<nn> of a known "
                      f"object and subject, or a second file of one sequence) and no [[sequences]] entry names "
                      f"them: {', '.join(skipped[:4])}{', ...' if len(skipped) > 4 else ''}")
    return found


def subject_calibration(dataset: Dataset, subject: str) -> Path:
    """The capture stage I of `subject` fits from: its calibration, else its first sequence whose capture exists."""
    ent = dataset.subjects[subject]
    if ent.calibration is not None:
        return ent.calibration
    for s in dataset.sequences:
        if s.subject == subject and s.capture is not None and s.capture.is_file():
            return s.capture
    raise DatasetError(f"{dataset.root / CONFIG}: subject {subject} has no calibration capture and no sequence "
                       f"with a capture ([subjects.{subject}] calibration = \"captures/{subject}/<capture>.c3d\")")
