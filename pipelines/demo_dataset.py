"""The embedded default dataset as files: `articap synth` and `articap demo` write it with `write_dataset`.

The captures come from articap.sim.captures.simulate_dataset (pure, in memory); this module writes them
with the objects (object.json + meshes), the ground truth and an articap.toml describing it all.
"""
from __future__ import annotations

from pathlib import Path

from articap.capture.formats import write_markers
from articap.capture.formats.atomic import write_text
from articap.sim.captures import save_truth, simulate_dataset

from .project_files import save_object


def _toml_str(s: str) -> str:
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'


def write_dataset(folder, *, seed: int = 0, rate: float = 120.0, seconds: float = 10.0,
                  calib_seconds: float | None = None, objects=None, formats=(".c3d", ".mcap"),
                  noise: float = 0.0003, gap_fraction: float = 0.05, spikes: int = 2, swaps: int = 1,
                  subject: str = "sim", name: str = "synth") -> dict:
    """Write a small simulated dataset; -> dict relative path (str) -> absolute Path, in writing order.

    folder/articap.toml                         dataset name, rate, seed, objects and captures
    folder/objects/<obj>/object.json + meshes   (save_object)
    folder/captures/<subject>/<obj>_calib.<ext> calibration: sweeps through the range, base nearly still
    folder/captures/<subject>/<obj>_use.<ext>   use: hand-held motion, one open/hold/close, with
                                                `spikes` spikes and `swaps` label swaps
    folder/truth/<subject>/<obj>_{calib,use}.npz  the truth dict (save_truth / load_truth)
    Captures as simulate_dataset; deterministic for a seed (byte-identical truth and capture files).
    """
    folder = Path(folder)
    caps = simulate_dataset(seed=seed, rate=rate, seconds=seconds, calib_seconds=calib_seconds, objects=objects,
                            noise=noise, gap_fraction=gap_fraction, spikes=spikes, swaps=swaps)
    formats = [f if f.startswith(".") else f".{f}" for f in formats]
    written: dict = {}

    def note(p: Path):
        written[p.relative_to(folder).as_posix()] = p.resolve()

    names = []
    for cap in caps:
        obj_name = cap["object"].name
        if obj_name not in names:
            names.append(obj_name)
            obj = cap["object"].object
            note(save_object(obj, folder / "objects" / obj_name))
            for part in obj.meshes:
                note(folder / "objects" / obj_name / obj.mesh_files.get(part, f"{part}.obj"))
        files = []
        for ext in formats:
            p = folder / "captures" / subject / f"{cap['name']}{ext}"
            p.parent.mkdir(parents=True, exist_ok=True)
            write_markers(cap["stream"], p)
            note(p)
            files.append(p)
        cap["files"] = files
        cap["truth_path"] = save_truth(folder / "truth" / subject / f"{cap['name']}.npz", cap["truth"])
        note(cap["truth_path"])

    lines = [f"# Simulated articap dataset written by `articap synth` (seed {seed}); ground truth in truth/.",
             "[dataset]", f"name = {_toml_str(name)}", f"rate = {float(rate)!r}", f"seed = {int(seed)}",
             "simulated = true", "", "[objects]"]
    lines += [f"{n} = {_toml_str(f'objects/{n}')}" for n in names]
    for cap in caps:
        rel = [f.relative_to(folder).as_posix() for f in cap["files"]]
        lines += ["", "[[captures]]", f"name = {_toml_str(cap['name'])}", f"subject = {_toml_str(subject)}",
                  f"object = {_toml_str(cap['object'].name)}", f"kind = {_toml_str(cap['kind'])}",
                  f"frames = {cap['stream'].n_frames}",
                  f"files = [{', '.join(_toml_str(r) for r in rel)}]",
                  f"truth = {_toml_str(cap['truth_path'].relative_to(folder).as_posix())}"]
    config = folder / "articap.toml"
    write_text(config, "\n".join(lines) + "\n")
    note(config)
    return written
