"""`articap demo DIR`: simulate the default dataset (articap.pipelines.demo.dataset) in DIR, run the batch on
it as a lab runs its captures, and score the result against the simulated truth:

    articap synth DIR                      (skipped when DIR already holds this seed's dataset)
    articap batch DIR                      calibrations, stage I, then every sequence in parallel
    articap evaluate DIR/out DIR/truth     ARCTIC's metrics against the truth
plus the calibrated axes against the true ones and the contact labels' F1 against those of the true poses.
"""
from __future__ import annotations

import time
import tomllib
from pathlib import Path

import numpy as np

from articap.errors import ArticapError

CONTACT_KEYS = (("left_part", "left hand"), ("right_part", "right hand"),
                ("base_hand", "object base"), ("moving_hand", "object moving part"))


def contact_f1(pred_npz, truth_npz) -> dict:
    """F1 of the contact labels (label > 0) of two contact.npz files, per CONTACT_KEYS entry both hold,
    over the frames valid in both (distance not NaN): {key: {"f1", "pred", "truth", "both"}}, f1 None
    when neither has a vertex in contact. Read a piece of frames at a time (contact_file.ContactFile)."""
    from articap.pipelines.files.contact_file import ContactFile

    out = {}
    with ContactFile(pred_npz) as p, ContactFile(truth_npz) as t:
        if p.frames != t.frames:
            raise ArticapError(f"{pred_npz}: {p.frames} frames, its truth {truth_npz} {t.frames}")
        for key, _ in CONTACT_KEYS:
            if key not in p.keys or key not in t.keys:
                continue
            dist = key.split("_")[0] + "_distance"
            n_a = n_b = both = 0
            for rows in p.chunk_rows():
                ok = np.isfinite(p.read(dist, rows)[:, 0]) & np.isfinite(t.read(dist, rows)[:, 0])
                a, b = p.read(key, rows)[ok] > 0, t.read(key, rows)[ok] > 0
                n_a, n_b, both = n_a + int(a.sum()), n_b + int(b.sum()), both + int((a & b).sum())
            out[key] = {"f1": 2 * both / (n_a + n_b) if n_a + n_b else None, "pred": n_a, "truth": n_b,
                        "both": both}
    return out


def _same_dataset(folder: Path, seed: int) -> bool:
    try:
        cfg = tomllib.loads((folder / "articap.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False
    return cfg.get("dataset", {}).get("simulated") is True and cfg["dataset"].get("seed") == seed


def run_demo(folder, *, seed: int = 0, workers: int | None = None, out=print, **dataset) -> dict:
    """The demo (module docstring); dataset : write_dataset's keywords (tests make it small).
    -> {"batch": run_batch's result, "report": evaluate's, "axes": {object: axis_errors}, "contact_f1",
        "timings": {step: seconds}}."""
    from articap.pipelines.demo.dataset import write_dataset
    from articap.pipelines.files.project import load_calibration, load_object
    from articap.pipelines.operations.evaluate import evaluate, format_report
    from articap.pipelines.runner.batch import format_table, run_batch, summary_line, write_batch_index
    from articap.sim.captures import load_truth
    from articap.solvers.evaluation import axis_errors

    folder = Path(folder)
    timings = {}
    t = time.perf_counter()
    if _same_dataset(folder, seed) and not dataset:
        out(f"== dataset: {folder} already holds the simulated dataset of seed {seed}; the batch reruns only "
            "what changed")
    else:
        written = write_dataset(folder, seed=seed, **dataset)
        out(f"== dataset: simulated {len(written)} files in {folder} (articap synth {folder})")
    timings["simulate"] = time.perf_counter() - t

    out(f"\n== batch: articap batch {folder}")
    t = time.perf_counter()
    result = run_batch(folder, workers=workers, echo=out)
    timings["batch"] = time.perf_counter() - t
    rows = result["rows"]
    out(format_table(rows))
    out(summary_line(rows))
    index = write_batch_index(folder, rows)

    out(f"\n== against the simulated truth: articap evaluate {folder / 'out'} {folder / 'truth'}")
    axes = {}
    for cal_truth in sorted((folder / "truth" / "objects").glob("*_calib.npz")):
        name = cal_truth.name[: -len("_calib.npz")]
        obj = load_object(folder / "objects" / name)
        axes[name] = e = axis_errors(obj, load_calibration(folder / "objects" / name, obj), load_truth(cal_truth))
        out(f"object {name}: axis direction {e['axis_direction_deg']:.3f} deg, offset {e['axis_distance_mm']:.3f} mm")
    t = time.perf_counter()
    report = evaluate(folder / "out", folder / "truth")
    timings["evaluate"] = time.perf_counter() - t
    out(format_report(report))
    f1 = {}
    for r in rows:
        pred, truth = folder / "out" / r["sequence"] / "contact.npz", folder / "truth" / r["sequence"] / "contact.npz"
        if pred.is_file() and truth.is_file():
            f1[r["sequence"]] = scores = contact_f1(pred, truth)
            out(f"contact F1 of {r['sequence']} against the labels of the true poses: " + ", ".join(
                f"{what} {'-' if scores[k]['f1'] is None else format(scores[k]['f1'], '.3f')}"
                for k, what in CONTACT_KEYS if k in scores))
    out(f"\nreports: {index} (one report.html per sequence under {folder / 'out'})")
    out("time: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    return {"batch": result, "report": report, "axes": axes, "contact_f1": f1, "timings": timings}
