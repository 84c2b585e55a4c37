"""manifest.json of a solved-sequence folder: what each stage ran on, with what, and what it wrote.

    {"articap": version, "sequence": "<subject>/<sequence>",
     "stages": {stage: {"inputs": {name: sha256}, "settings": {...}, "version": str, "seconds": float,
                        "stats": {...}, "outputs": {relative path: sha256}, "finished": ISO 8601}}}

A stage is up to date when its entry has the same inputs, settings and version and every output it
recorded is still there with the same content; otherwise it reruns. Inputs are content hashes (a capture
copied elsewhere is the same capture; a touched file is not a changed one), and a stage's inputs include
the outputs of the stages before it, so a change reruns the stages it reaches and no others.
The manifest is written after a stage's outputs (each atomically): a run killed in between reruns that
stage, never trusts a half-done one.
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

from articap import __version__
from articap.capture.formats.atomic import write_text
from articap.pipelines.files.provenance import file_sha256

MANIFEST = "manifest.json"


def files_digest(paths) -> str:
    """One sha256 over several files (names and contents, in the order given): an object folder, a subject."""
    h = hashlib.sha256()
    for p in paths:
        p = Path(p)
        h.update(p.name.encode() + b"\0")
        h.update(file_sha256(p).encode() if p.is_file() else b"absent")
    return h.hexdigest()


class Manifest:
    """The manifest of one sequence folder, loaded once, saved after every stage."""

    def __init__(self, folder, key: str):
        self.folder = Path(folder)
        self.path = self.folder / MANIFEST
        self.key = key
        self.stages, self.files = {}, {}
        if self.path.is_file():
            try:
                data = json.loads(self.path.read_text())
                if isinstance(data, dict) and isinstance(data.get("stages"), dict):
                    self.stages = data["stages"]
                    self.files = data.get("files", {}) if isinstance(data.get("files"), dict) else {}
            except (ValueError, UnicodeDecodeError):   # a damaged manifest: every stage reruns
                self.stages, self.files = {}, {}

    def digest(self, path) -> str:
        """file_sha256, remembered with the file's size and mtime: a rerun with nothing changed reads no
        big artifact again (a file rewritten keeps neither its mtime_ns nor, mostly, its size)."""
        p = Path(path).resolve()
        st = p.stat()
        hit = self.files.get(str(p))
        if isinstance(hit, list) and len(hit) == 3 and hit[:2] == [st.st_size, st.st_mtime_ns]:
            return hit[2]
        d = file_sha256(p)
        self.files[str(p)] = [st.st_size, st.st_mtime_ns, d]
        return d

    def current(self, stage: str, inputs: dict, settings: dict) -> bool:
        """Whether `stage` ran with these inputs, settings and version and its outputs are unchanged."""
        e = self.stages.get(stage)
        if not e or e.get("inputs") != inputs or e.get("settings") != _jsonable(settings) \
                or e.get("version") != __version__:
            return False
        for rel, digest in e.get("outputs", {}).items():
            p = self.folder / rel
            if not p.is_file() or self.digest(p) != digest:
                return False
        return True

    def record(self, stage: str, inputs: dict, settings: dict, seconds: float, stats: dict, outputs,
               warnings=()) -> None:
        """A stage done: what it ran on and with, its statistics, its outputs' hashes and the warnings it
        raised (kept, so the report lists them however many runs later it is drawn)."""
        self.stages[stage] = {
            "inputs": inputs, "settings": _jsonable(settings), "version": __version__,
            "seconds": round(float(seconds), 4), "stats": _jsonable(stats),
            "outputs": {Path(p).relative_to(self.folder).as_posix(): self.digest(p) for p in outputs},
            "warnings": [str(w) for w in warnings],
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        self.save()

    def warnings(self) -> list[tuple[str, str]]:
        """(stage, message) of every warning the stages on record raised, in stage order."""
        return [(s, w) for s, e in self.stages.items() for w in e.get("warnings", ())]

    def drop(self, stage: str) -> None:
        if self.stages.pop(stage, None) is not None:
            self.save()

    def save(self) -> None:
        data = {"articap": __version__, "sequence": self.key, "stages": self.stages, "files": self.files}
        write_text(self.path, json.dumps(data, indent=1, sort_keys=False) + "\n")


def _jsonable(x):
    """Settings and statistics as JSON keeps them (numpy scalars to numbers, tuples to lists)."""
    return json.loads(json.dumps(x, default=_default))


def _default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON: {type(o).__name__}")
