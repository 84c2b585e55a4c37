"""The hands part of `articap demo`: a simulated two-hand capture and subject (open hand), fitted by the
same path as `articap hands`, scored against the simulation's ground truth."""
from __future__ import annotations

from pathlib import Path

import numpy as np

SUBJECT = "demo_hands"
SEQUENCE = "grasp_01"


def make_demo_hands(dataset_dir: str | Path, *, seconds: float = 4.0, seed: int = 0) -> dict:
    """Simulate (when absent) subjects/demo_hands/subject.json, captures/demo_hands/grasp_01.c3d and its
    ground truth grasp_01.truth.npz (per side joints (T, 21, 3), shape (10,)). Returns their paths."""
    from articap.capture.formats import write_markers
    from articap.capture.formats.atomic import atomic_path
    from articap.capture.layout import SIDES
    from articap.pipelines.project_files import new_subject, write_subject
    from articap.sim.hands import grasp_release_motion, simulate_hands
    from articap.solvers.hand_layout import default_hand_layout
    from articap.solvers.hand_models import load_hand_model

    root = Path(dataset_dir)
    subject = root / "subjects" / SUBJECT
    capture = root / "captures" / SUBJECT / f"{SEQUENCE}.c3d"
    truth_file = capture.with_name(f"{SEQUENCE}.truth.npz")
    paths = {"subject": subject, "capture": capture, "truth": truth_file}
    if capture.is_file() and truth_file.is_file() and (subject / "subject.json").is_file():
        return paths
    rng = np.random.default_rng(seed)
    models = {s: load_hand_model("open", s, flat_hand_mean=False) for s in SIDES}
    layout, pose, trans, shape = {}, {}, {}, {}
    T = int(seconds * 120)
    for s, m in models.items():
        layout.update(default_hand_layout(m, s))
        pose[s], trans[s] = grasp_release_motion(T, 120.0, rng, side=s)
        shape[s] = rng.normal(size=10)
    stream, truth = simulate_hands(models, layout, pose, shape, trans, 120.0, rng, noise=0.0003, gap_fraction=0.1)
    write_subject(new_subject(subject, layout))
    write_markers(stream, capture)
    with atomic_path(truth_file) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **{f"{s}_joints": truth[s]["joints"] for s in models}, **{f"{s}_shape": shape[s] for s in models})
    return paths


def demo_hands(dataset_dir: str | Path, out_dir: str | Path | None = None) -> None:
    """Simulate the demo hands capture if needed, run `articap hands` on it into
    out_dir (default <dataset>/out/<subject>/<sequence>), and print marker RMS, MPJPE and shape error per hand."""
    from articap.pipelines.hands_run import run_hands
    from articap.solvers.evaluation import mpjpe, rest_shape_error
    from articap.solvers.hand_models import load_hand_model

    paths = make_demo_hands(dataset_dir)
    out = Path(dataset_dir) / "out" / SUBJECT / SEQUENCE if out_dir is None else Path(out_dir)
    result = run_hands(paths["subject"], paths["capture"], out)
    truth = np.load(paths["truth"])
    for side, fit in result["fits"].items():
        err, _ = mpjpe(fit.joints, truth[f"{side}_joints"], fit.valid)
        shape_err = rest_shape_error(load_hand_model("open", side, flat_hand_mean=False), fit.shape,
                                     truth[f"{side}_shape"])
        info = result["stage1"].get(side)
        s1 = f", stage I {info['seconds']:.1f} s" if info else " (subject shape reused)"
        print(f"hands {side}: marker RMS {fit.marker_rms * 1e3:.2f} mm, MPJPE {err * 1e3:.2f} mm, "
              f"shape (rest vertices) {shape_err * 1e3:.2f} mm, valid {int(fit.valid.sum())}/{len(fit.valid)}{s1}")
    print(f"hands: wrote {', '.join(str(p) for p in result['written'])}")
