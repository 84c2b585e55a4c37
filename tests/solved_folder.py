"""A small simulated solved-sequence folder as the pipeline's runner writes it (the report and export tests'
input): sequence.json, object.npz, hands.npz (the simulated truth, with invalid runs and residuals put
in), contact.npz and its heatmaps (articap contact on it), markers.npz and clean.json (articap.capture.clean
on the simulated capture) and a manifest.json, following the s14 folder contract."""
import atexit
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

FIRST_FRAME = 1000
# rows made invalid: the report must give them as capture frame numbers (row + FIRST_FRAME)
OBJECT_INVALID = (slice(40, 60), slice(200, 201))
LEFT_INVALID = (slice(100, 130),)


def _savez(path: Path, arrays: dict) -> None:
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


_BUILT: dict = {}   # (frames, seed, contact) -> the folder built for it once this session


def solved_folder(folder: Path, *, frames: int = 240, seed: int = 7, contact: bool = True) -> Path:
    """Write the folder (module docstring); -> folder. It is seeded, so each (frames, seed, contact) is built
    once a session (a simulation, a clean and a contact run) and copied for every module that asks; its
    paths are stored relative to it."""
    key = (int(frames), int(seed), bool(contact))
    if key not in _BUILT:
        root = Path(tempfile.mkdtemp(prefix="articap-solved-"))
        atexit.register(shutil.rmtree, root, ignore_errors=True)
        _BUILT[key] = _build(root / "box_use_01", frames=frames, seed=seed, contact=contact)
    shutil.copytree(_BUILT[key], folder, dirs_exist_ok=True)
    return Path(folder)


def _build(folder: Path, *, frames: int, seed: int, contact: bool) -> Path:
    from articap.capture.clean import clean
    from articap.pipelines.cli.contact import contact_folder
    from articap.pipelines.demo.truth import write_truth_sequence
    from articap.sim.interaction import simulate_interaction
    from articap.sim.objects import procedural_objects

    rng = np.random.default_rng(seed)
    stream, truth = simulate_interaction(procedural_objects()["box"], frames, 120.0, rng, name="box_use_01")
    truth["first_frame"] = FIRST_FRAME
    o, h = truth["object_npz"], truth["hands_npz"]
    for rows in OBJECT_INVALID:
        o["valid"][rows] = False
    for rows in LEFT_INVALID:
        h["left_valid"][rows] = False
    o["residual_mm"] = np.where(o["valid"], rng.gamma(4.0, 0.1, frames), np.nan)
    for side in ("left", "right"):
        h[f"{side}_fitting_err"] = np.where(h[f"{side}_valid"], rng.gamma(4.0, 0.0003, frames), np.nan)
    write_truth_sequence(folder, truth, contact=False)
    if contact:
        contact_folder(folder)

    stream = stream.replace(first_frame=FIRST_FRAME)
    cleaned, report = clean(stream)
    _savez(folder / "markers.npz", {
        "positions": cleaned.positions, "visible": cleaned.visible, "filled": cleaned.filled,
        "labels": np.array(cleaned.labels, dtype=str), "rate": np.float64(cleaned.rate),
        "first_frame": np.int64(cleaned.first_frame), "source": np.array("captures/s01/box_use_01.c3d")})
    (folder / "clean.json").write_text(json.dumps(report.to_dict()))
    stages = {name: {"inputs": {}, "settings": {}, "version": "0.1.0", "seconds": s, "stats": {},
                     "outputs": {}, "finished": "2026-01-01T00:00:00+00:00"}
              for name, s in (("read", 0.12), ("clean", 0.34), ("object", 2.5), ("hands", 7.25), ("contact", 3.0))}
    (folder / "manifest.json").write_text(json.dumps({"articap": "0.1.0", "sequence": "s01/box_use_01",
                                                      "stages": stages}))
    return folder
