"""The interaction part of `articap demo`: one simulated capture in which both hands grasp and articulate
an object the demo has calibrated, run through the stages as a user runs them on one capture:

    articap object  DATA/objects/<obj> DATA/captures/<subject>/<obj>_use_01.c3d --out OUT/<subject>/<obj>_use_01
    articap hands   DATA/subjects/<subject> DATA/captures/<subject>/<obj>_use_01.c3d --out (the same folder)
    articap contact OUT/<subject>/<obj>_use_01
    articap evaluate OUT/<subject>/<obj>_use_01 DATA/truth/<subject>/<obj>_use_01

`make_demo_interaction` writes the dataset's part (articap.sim.interaction.simulate_interaction, one
MarkerStream holding the object's and both hands' markers):
    DATA/subjects/<subject>/subject.json        the hands' marker layout (open hand), no fitted shape yet
    DATA/captures/<subject>/<obj>_use_01.c3d    the capture
    DATA/truth/<subject>/<obj>_use_01/          its truth as a solved-sequence folder with contact.npz: articap's
                                                labels of the TRUE poses (articap.pipelines.interaction_truth;
                                                their agreement with a brute force is what the tests assert)
The object is the dataset's own (DATA/objects/<obj>, written by write_dataset from the same procedural
object), so the solve uses the calib.json the object step wrote there.

`demo_interaction` calls the functions behind the commands (run_object, run_hands, run_contact, evaluate),
prints each step's time, ARCTIC's evaluation table, and the contact labels' F1 against the truth's.
"""
from __future__ import annotations

import time
import zlib
from pathlib import Path

import numpy as np

from articap.errors import ArticapError

SUBJECT = "s01"
OBJECT = "box"
TAKE = "use_01"
SECONDS = 4.0   # short: contact labels (of the solve and of the truth) take most of the demo's time
RATE = 120.0
CONTACT_KEYS = (("left_part", "left hand"), ("right_part", "right hand"),
                ("base_hand", "object base"), ("moving_hand", "object moving part"))


def sequence_name(obj: str = OBJECT) -> str:
    return f"{obj}_{TAKE}"


def make_demo_interaction(dataset_dir, *, obj: str = OBJECT, subject: str = SUBJECT, seconds: float = SECONDS,
                          rate: float = RATE, seed: int = 0, timings: dict | None = None) -> dict:
    """Simulate the interaction capture of `obj` (a procedural object already in dataset_dir/objects) and
    write the subject, the capture and the truth folder (module docstring). Deterministic for a seed.
    timings : a dict to receive {"simulate": s, "truth contact": s} (seconds). Returns their Paths:
    {"object", "subject", "capture", "truth"}."""
    from articap.capture.formats import write_markers
    from articap.sim.interaction import simulate_interaction
    from articap.sim.objects import procedural_objects

    from .interaction_truth import write_truth_sequence
    from .project_files import load_object, new_subject, write_subject

    root = Path(dataset_dir)
    name = sequence_name(obj)
    sims = procedural_objects()
    if obj not in sims:
        raise ArticapError(f"interaction demo: {obj!r} is not a simulated object ({', '.join(sims)})")
    sim = sims[obj]
    object_dir = root / "objects" / obj
    have = load_object(object_dir)   # the dataset's object: the capture's markers must be its markers
    want = sim.object
    if (tuple(have.marker_labels) != tuple(want.marker_labels) or tuple(have.marker_parts) != tuple(want.marker_parts)
            or not np.allclose(have.marker_positions, want.marker_positions, atol=1e-6)):
        raise ArticapError(f"{object_dir}: not the simulated {obj} (other markers); write the dataset with "
                           "`articap synth` first")
    n_frames = max(10, int(round(seconds * rate)))
    rng = np.random.default_rng([int(seed), zlib.crc32(name.encode()), 2])
    t0 = time.perf_counter()
    stream, truth = simulate_interaction(sim, n_frames, rate, rng, name=name)
    stream = stream.replace(meta={**stream.meta, "seed": int(seed)})
    subject_dir = write_subject(new_subject(root / "subjects" / subject, truth["layout"],
                                            model=truth["hand_model"])).parent
    capture = root / "captures" / subject / f"{name}.c3d"
    capture.parent.mkdir(parents=True, exist_ok=True)
    write_markers(stream, capture)
    t1 = time.perf_counter()
    truth_dir = root / "truth" / subject / name
    write_truth_sequence(truth_dir, truth, contact="articap")   # brute force agrees (tests/test_contact.py)
    t2 = time.perf_counter()
    if timings is not None:
        timings.update({"simulate": t1 - t0, "truth contact": t2 - t1})
    return {"object": object_dir, "subject": subject_dir, "capture": capture, "truth": truth_dir}


def contact_f1(pred_npz, truth_npz) -> dict:
    """F1 of the contact labels (label > 0) of two contact.npz files, per CONTACT_KEYS entry both hold,
    over the frames valid in both (distance not NaN): {key: {"f1", "pred", "truth", "both"}}, f1 None
    when neither has a vertex in contact."""
    out = {}
    with np.load(pred_npz) as p, np.load(truth_npz) as t:
        for key, _ in CONTACT_KEYS:
            if key not in p.files or key not in t.files:
                continue
            dist = key.split("_")[0] + "_distance"
            ok = np.isfinite(p[dist][:, 0]) & np.isfinite(t[dist][:, 0])
            a, b = p[key][ok] > 0, t[key][ok] > 0
            n_a, n_b, both = int(a.sum()), int(b.sum()), int((a & b).sum())
            out[key] = {"f1": 2 * both / (n_a + n_b) if n_a + n_b else None, "pred": n_a, "truth": n_b,
                        "both": both}
    return out


def demo_interaction(dataset_dir, out_dir=None, *, obj: str = OBJECT, subject: str = SUBJECT,
                     seconds: float = SECONDS, rate: float = RATE, seed: int = 0, out=print) -> dict:
    """Write the interaction capture (make_demo_interaction), then object -> hands -> contact -> evaluate
    into ONE solved-sequence folder out_dir (default <dataset>/out/<subject>/<obj>_use_01), printing
    each step's time. Needs dataset_dir/objects/<obj>/calib.json (the object step's).
    -> {"paths", "sequence" (the folder), "report" (evaluate's), "contact_f1", "timings" {step: s},
        "object", "hands", "contact" (the run functions' results)}."""
    from .contact_run import run_contact
    from .evaluate import evaluate, format_report
    from .hands_run import run_hands
    from .object_run import run_object

    root = Path(dataset_dir)
    name = sequence_name(obj)
    seq_dir = root / "out" / subject / name if out_dir is None else Path(out_dir)
    object_dir = root / "objects" / obj
    if not (object_dir / "calib.json").is_file():   # before simulating: fail fast
        raise ArticapError(f"{object_dir}: no calib.json; the interaction step uses the object step's "
                           f"calibration (articap calibrate {object_dir} <{obj}_calib capture>)")
    timings: dict = {}
    paths = make_demo_interaction(root, obj=obj, subject=subject, seconds=seconds, rate=rate, seed=seed,
                                  timings=timings)
    out(f"simulated {paths['capture']}: {obj} and both hands' markers, {seconds:g} s at {rate:g} Hz "
        f"({timings['simulate']:.1f} s); truth, with contact labels of the true poses, in {paths['truth']} "
        f"({timings['truth contact']:.1f} s)")
    out(f"as commands: articap object {paths['object']} {paths['capture']} --out {seq_dir}; articap hands "
        f"{paths['subject']} {paths['capture']} --out {seq_dir}; articap contact {seq_dir}; "
        f"articap evaluate {seq_dir} {paths['truth']}")

    t = time.perf_counter()
    o = run_object(paths["object"], paths["capture"], seq_dir)
    timings["object"] = time.perf_counter() - t
    s = o["solution"].summary()
    out(f"object: {s['valid']}/{s['frames']} frames valid, residual median {s['residual_mm_median']:.3f} mm, "
        f"calibration {paths['object'] / 'calib.json'} ({timings['object']:.1f} s)")

    t = time.perf_counter()
    h = run_hands(paths["subject"], paths["capture"], seq_dir)
    timings["hands"] = time.perf_counter() - t
    for side, fit in h["fits"].items():
        info = h["stage1"].get(side)
        s1 = f", stage I on {len(info['frames'])} frames" if info else ""
        out(f"hands {side}: marker RMS {fit.marker_rms * 1e3:.2f} mm, valid {int(fit.valid.sum())}/{len(fit.valid)}{s1}")
    out(f"hands: stage I (shapes stored in {h['subject'].path}) and stage II in {timings['hands']:.1f} s")

    t = time.perf_counter()
    c = run_contact(seq_dir)
    timings["contact"] = time.perf_counter() - t
    st = c["stats"]
    out(f"contact: {st['frames']} frames, labels {st['frames'] / max(st['label_seconds'], 1e-9):.0f} frames/s, "
        f"fields {st['frames'] / max(st['field_seconds'], 1e-9):.0f} frames/s ({timings['contact']:.1f} s)")
    for side in ("left", "right"):
        if side in st:
            out(f"  {side} hand: in contact in {st[side]['contact_frames']} of {st[side]['valid']} frames, "
                f"{st[side]['mean_vertices']:.0f} vertices on average when touching")
    out("  wrote " + ", ".join(str(p) for p in c["written"]))

    t = time.perf_counter()
    report = evaluate(seq_dir, paths["truth"])
    timings["evaluate"] = time.perf_counter() - t
    out(f"evaluate {seq_dir} against {paths['truth']} ({timings['evaluate']:.1f} s):")
    out(format_report(report))

    f1 = contact_f1(seq_dir / "contact.npz", paths["truth"] / "contact.npz")
    parts = []
    for key, what in CONTACT_KEYS:
        if key in f1:
            r = f1[key]
            parts.append(f"{what} {'-' if r['f1'] is None else format(r['f1'], '.3f')} "
                         f"({r['pred']}/{r['truth']} vertex-frames)")
    out("contact labels of the solve against those of the true poses, F1 (solved/true vertex-frames in contact): "
        + "; ".join(parts))
    if any(f1[k]["f1"] is None for k in f1):
        out("  ('-': no vertex in contact on either side)")
    return {"paths": paths, "sequence": seq_dir, "report": report, "contact_f1": f1, "timings": timings,
            "object": o, "hands": h, "contact": c}
