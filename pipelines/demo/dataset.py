"""The embedded default dataset as files: `articap synth` and `articap demo` write it with `write_dataset`.

    DIR/articap.toml                              the dataset (articap.pipelines.runner.dataset reads it)
    DIR/objects/<obj>/object.json + meshes        procedural objects (articap.sim.objects)
    DIR/subjects/<subject>/subject.json           the hands' marker layout on the open hand, no stage I yet
    DIR/captures/<subject>/<obj>_calib.<ext>      per object: the part swept through its range, base nearly still
    DIR/captures/<subject>/rom_01.<ext>           the subject's range of motion: both hands grasping and releasing
    DIR/captures/<subject>/<obj>_use_<nn>.<ext>   interactions: both hands grasp and articulate the object, ONE
                                                  capture holding the object's and both hands' markers
    DIR/truth/objects/<obj>_calib.npz             calibration truth (axis; articap.sim.captures.save_truth)
    DIR/truth/<subject>/<obj>_use_<nn>/           interaction truth as a solved-sequence folder, with contact.npz:
                                                  articap's labels of the TRUE poses (pipelines/interaction_truth)
One subject's hand shapes are drawn once, so stage I on the ROM capture is right for every interaction.
Deterministic for a seed: each capture has its own generator from (seed, capture name).
"""
from __future__ import annotations

import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np

from articap.errors import ArticapError

SUBJECT = "s01"
OBJECTS = ("box", "laptop")
MAX_FRAMES = 100_000   # per simulated capture (~14 min at 120 Hz)
RAW_TRUTH = "raw_labels.npz"   # the true labels of a raw interaction capture (write_dataset(raw=True))


def _toml_str(s) -> str:
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode())])


def write_dataset(folder, *, seed: int = 0, rate: float = 120.0, seconds: float = 4.0, calib_seconds: float = 6.0,
                  rom_seconds: float = 4.0, objects=OBJECTS, takes: int = 1, subject: str = SUBJECT,
                  capture_format: str = ".c3d", noise: float = 0.0003, gap_fraction: float = 0.05,
                  name: str = "synth", truth_contact: bool = True, body: bool = False, raw: bool = False) -> dict:
    """Write the dataset (module docstring) -> {relative path: absolute Path} of every file, in writing order.
    truth_contact : write contact.npz into the truth folders (what `articap evaluate` scores contact by).
    body : the subject's whole body too: the open body with one sampled shape and the Plug-in Gait markers
        (articap.sim.bodies.body_model) in the ROM and interaction captures beside the hands' and the
        object's, subject.json's "body", body.npz in the truth folders. The body follows the simulated
        hands (articap.sim.reach): seated facing them, each of its hands placed on a simulated hand where
        the two agree best (their wrists 5-8 mm apart: the two hand models' proportions differ), its arms
        reaching there; the simulated hands get the body's own hand proportions.
    raw : the interaction captures written raw (articap.sim.raw_captures: every trajectory in pieces in anonymous
        slots, swaps, ghosts; the calibration and ROM captures stay labelled), their true labels in
        truth/<subject>/<capture>/raw_labels.npz; the pipeline's label stage names them."""
    from articap.capture.formats import write_markers
    from articap.pipelines.demo.truth import write_truth_sequence
    from articap.pipelines.files.project import new_subject, save_object, write_subject
    from articap.sim.captures import save_truth, simulate_calibration
    from articap.sim.hands import grasp_release_motion, simulate_hands
    from articap.sim.interaction import hand_models, simulate_interaction
    from articap.sim.objects import procedural_objects

    folder = Path(folder)
    ext = capture_format if capture_format.startswith(".") else f".{capture_format}"
    if ext not in (".c3d", ".mcap"):
        raise ArticapError(f"capture format must be c3d or mcap, got {capture_format!r}")
    longest = max(seconds, calib_seconds, rom_seconds) * rate
    if not (rate > 0 and min(seconds, calib_seconds, rom_seconds) > 0 and takes >= 1) or longest > MAX_FRAMES:
        raise ArticapError(f"simulated dataset: need rate > 0, durations > 0, takes >= 1 and at most {MAX_FRAMES} "
                           f"frames per capture; got {rate:g} Hz, {seconds:g}/{calib_seconds:g}/{rom_seconds:g} s, "
                           f"{takes} takes")
    sims = procedural_objects()
    unknown = [o for o in objects if o not in sims or sims[o].object.is_rigid]
    if unknown:
        raise ArticapError(f"unknown simulated objects {unknown}; choose among {sorted(sims)}")
    written: dict = {}

    def note(p: Path) -> Path:
        written[p.relative_to(folder).as_posix()] = p.resolve()
        return p

    def capture(stream, stem: str) -> Path:
        p = folder / "captures" / subject / f"{stem}{ext}"
        p.parent.mkdir(parents=True, exist_ok=True)
        write_markers(stream.replace(meta={**stream.meta, "source": f"synth:{stem}", "seed": int(seed)}), p)
        return note(p)

    models = hand_models()
    shapes = {s: _rng(seed, f"{subject}:{s}").normal(scale=0.5, size=10) for s in models}
    sim_body = SimBody(seed, subject, noise, rate) if body else None
    if sim_body is not None:   # one person: the hands' proportions are the body's own hands'
        shapes = sim_body.hand_shapes(models)
    toml = ["# Simulated articap dataset written by `articap synth` (seed %d); ground truth in truth/." % seed,
            "[dataset]", f"name = {_toml_str(name)}", f"seed = {int(seed)}", "simulated = true", ""]
    layout = None
    sequences = []
    for obj_name in objects:
        sim = sims[obj_name]
        obj_dir = folder / "objects" / obj_name
        note(save_object(sim.object, obj_dir))
        for part in sim.object.meshes:
            note(obj_dir / sim.object.mesh_files.get(part, f"{part}.obj"))
        stem = f"{obj_name}_calib"
        stream, truth = simulate_calibration(sim, int(round(calib_seconds * rate)), rate, _rng(seed, stem),
                                             noise=noise, gap_fraction=gap_fraction, spikes=0, swaps=0)
        cal = capture(stream, stem)
        note(save_truth(folder / "truth" / "objects" / f"{stem}.npz", truth))
        toml += [f"[objects.{obj_name}]", f"calibration = {_toml_str(cal.relative_to(folder).as_posix())}", ""]
        for take in range(1, takes + 1):
            stem = f"{obj_name}_use_{take:02d}"
            stream, truth = simulate_interaction(sim, int(round(seconds * rate)), rate, _rng(seed, stem),
                                                 shapes=shapes, noise=noise, gap_fraction=gap_fraction, name=stem)
            layout = truth["layout"]
            if sim_body is not None:
                stream, body_truth = sim_body.add_to_interaction(stream, stem, truth)
            if raw:
                from articap.sim.raw_captures import make_raw, save_raw_truth

                stream, raw_truth = make_raw(stream, _rng(seed, f"{stem}:raw"))
                (folder / "truth" / subject / stem).mkdir(parents=True, exist_ok=True)
                note(save_raw_truth(folder / "truth" / subject / stem / RAW_TRUTH, raw_truth))
            cap = capture(stream, stem)
            for p in write_truth_sequence(folder / "truth" / subject / stem, truth,
                                          contact="articap" if truth_contact else False).values():
                if p.is_file():
                    note(p)
            if sim_body is not None:
                note(sim_body.save_truth(folder / "truth" / subject / stem, body_truth))
            sequences.append((stem, obj_name, cap))
    sub = new_subject(folder / "subjects" / subject, layout, model="open")
    if sim_body is not None:
        sub = replace(sub, raw={**sub.raw, "body": sim_body.entry()})
    note(write_subject(sub))
    pose, trans = {}, {}
    rng = _rng(seed, f"{subject}:rom")
    for s in models:
        pose[s], trans[s] = grasp_release_motion(int(round(rom_seconds * rate)), rate, rng, side=s)
    stream, _ = simulate_hands(models, layout, pose, shapes, trans, rate, rng, noise=noise, gap_fraction=0.1)
    if sim_body is not None:
        stream, _ = sim_body.add(stream, "rom_01", {s: (models[s], pose[s], shapes[s], trans[s]) for s in models})
    rom = capture(stream, "rom_01")
    toml += [f"[subjects.{subject}]", f"calibration = {_toml_str(rom.relative_to(folder).as_posix())}", ""]
    for stem, obj_name, cap in sequences:
        toml += ["[[sequences]]", f"subject = {_toml_str(subject)}", f"name = {_toml_str(stem)}",
                 f"object = {_toml_str(obj_name)}", f"capture = {_toml_str(cap.relative_to(folder).as_posix())}", ""]
    from articap.capture.formats.atomic import write_text

    write_text(folder / "articap.toml", "\n".join(toml))
    note(folder / "articap.toml")
    return written


class SimBody:
    """The simulated subject's body: one shape, following the hands of each capture, its markers joined to it."""

    def __init__(self, seed: int, subject: str, noise: float, rate: float):
        from articap.sim.bodies import body_model

        self.model, self.layout = body_model()
        self.seed, self.noise, self.rate = seed, noise, rate
        self.shape = _rng(seed, f"{subject}:body").normal(scale=1.0, size=self.model.n_shape)

    def hand_shapes(self, models: dict) -> dict:
        """{side: (S,)} the shapes of the hand models nearest the body's own hands (articap.sim.reach)."""
        from articap.sim.reach import matching_hand_shape

        return {s: matching_hand_shape(self.model, self.shape, m, s) for s, m in models.items()}

    def entry(self) -> dict:
        """subject.json's "body": the open body and the shipped layout by name."""
        from articap.sim.bodies import BODY_LAYOUT

        return {"model": "open", "layout": BODY_LAYOUT}

    def add(self, stream, stem: str, hands: dict):
        """The capture with the body's markers appended -> (stream, truth). hands : {side: (MANO-convention
        model, pose (T, 48) relative to its pose_mean, shape, trans (T, 3))}, the hands the body reaches with."""
        from articap.capture.stream import MarkerStream
        from articap.sim.bodies import simulate_body
        from articap.sim.reach import hand_frames, reach_motion

        rng = _rng(self.seed, f"{stem}:body")
        frames = {s: hand_frames(*h) for s, h in hands.items()}
        pose, trans, _ = reach_motion(self.model, self.shape, frames, self.rate, rng)
        body, truth = simulate_body(self.model, self.layout, pose, self.shape, trans, self.rate, rng,
                                    noise=self.noise, soft_tissue=0.001)
        pos = np.concatenate([stream.positions, body.positions], axis=1)
        vis = np.concatenate([stream.visible, body.visible], axis=1)
        joined = MarkerStream(pos, vis, tuple(stream.labels) + tuple(body.labels), stream.rate,
                              first_frame=stream.first_frame, meta=dict(stream.meta))
        return joined, truth

    def add_to_interaction(self, stream, stem: str, truth: dict):
        """add() to a capture of articap.sim.interaction.simulate_interaction, reaching with the hands its truth
        holds (hands.npz's rot and pose joined) -> (stream, truth)."""
        h = truth["hands_npz"]
        return self.add(stream, stem, {s: (m, np.concatenate([h[f"{s}_rot"], h[f"{s}_pose"]], 1), h[f"{s}_shape"],
                                           h[f"{s}_trans"]) for s, m in truth["models"].items()})

    def save_truth(self, folder: Path, truth: dict) -> Path:
        from articap.pipelines.files.body_file import save_body
        from articap.sim.bodies import body_npz

        return save_body(folder, {**body_npz(self.model, truth), "body_model_spec": np.array("open")})
