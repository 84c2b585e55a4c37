"""Labelling speed: a raw capture of both hands and the laptop (120 Hz, 0.3 mm noise, pieces, swaps, ghosts)
labelled on one core (CPU seconds of the process), as a multiple of real time, against a brute-force assignment per frame (every marker's
previous position against every point of the frame, one Hungarian assignment) in the same process; the labels'
recall and wrong rate against the truth beside it. Then a body take: both hands and the box with the
subject's whole body reaching for it (`articap synth --body --raw`: the open body, Plug-in Gait), the body's
markers left unlabelled among the anonymous points, which must not be taken for the hands' or the box's. Then, when
../shared/data is on the machine, a real body: Vicon.c3d's Daphnee made raw (pieces, swaps, ghosts) and labelled by
her body rig (stage I fitted on the labelled capture, as the tests fit it), over four draws of the cuts, one pass
forward and both ways in time (what `articap label --body` runs)."""
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np
from _timing import best_of, target
from scipy.optimize import linear_sum_assignment

from articap.sim.interaction import hand_models, simulate_interaction
from articap.sim.objects import procedural_objects
from articap.sim.raw_captures import make_raw, score_labels
from articap.solvers.hand_fit import hand_rig
from articap.solvers.label_hands import hand_entity
from articap.solvers.labelling import Hinge, RigidPart, label_points

RATE, FRAMES = 120.0, 960
# conftest's Vicon.c3d body, as the tests fit it
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def brute_force(points, start):
    """Per frame: every marker's last position against every point, one Hungarian assignment (no gate)."""
    T, P, _ = points.shape
    last = start.copy()
    for f in range(T):
        ok = np.flatnonzero(np.isfinite(points[f, :, 0]))
        have = np.flatnonzero(np.isfinite(last[:, 0]))
        D = np.sqrt(((last[have, None] - points[f, ok][None]) ** 2).sum(-1))
        r, c = linear_sum_assignment(D)
        last[have[r]] = points[f, ok[c]]


def main():
    sim = procedural_objects()["laptop"]
    rng = np.random.default_rng(0)
    models = hand_models()
    shapes = {k: rng.normal(scale=0.5, size=10) for k in models}
    stream, tr = simulate_interaction(sim, FRAMES, RATE, rng, shapes=shapes, noise=0.0003, gap_fraction=0.05, name="b")
    raw, truth = make_raw(stream, rng)
    obj = sim.object
    parts = [RigidPart(f"{obj.name}:{p}", tuple(obj.labels_of(p)), obj.marker_positions[obj.part_mask(p)])
             for p in ("base", "moving")]
    hinge = Hinge(parts[0].name, parts[1].name, sim.axis_point, sim.axis_direction, tuple(sim.range))
    hands = [hand_entity(hand_rig(models[s], tr["layout"], s, shape=shapes[s]), f"hand:{s}") for s in ("left", "right")]
    # CPU seconds of this process (one thread): what one core spends, the same on a machine others share
    run = lambda: label_points(raw.positions, parts, [hinge], hands)   # noqa: E731
    t_lab, lab = best_of(run, repeat=2, clock=time.process_time)
    wall, _ = best_of(run, repeat=1)
    start = np.where(stream.visible[0][:, None], stream.positions[0], np.nan)
    t_bf, _ = best_of(lambda: brute_force(raw.positions, start), repeat=2, clock=time.process_time)
    names = list(truth["labels"])
    score = score_labels(lab.column, truth["column"][:, [names.index(s) for s in lab.labels]])
    seconds = FRAMES / RATE
    rt = seconds / t_lab
    print(f"label {FRAMES} frames ({seconds:.0f} s at {RATE:g} Hz, 2 hands + laptop, {raw.n_markers} raw columns): "
          f"{t_lab:.2f} s of CPU ({wall:.2f} s wall), {rt:.1f}x real time ({target(rt, '>=', 10, 'x')}); brute-force "
          f"assignment per frame {t_bf:.2f} s ({t_bf / t_lab:.2f}x labelling's speed)")
    print(f"  recall {score['recall']:.2%} ({target(score['recall'], '>=', 0.995)}), wrong {score['wrong_rate']:.3%} "
          f"({target(score['wrong_rate'], '<=', 0.0005)})")
    body_take()
    real_body()


def real_body():
    """Daphnee of Vicon.c3d (51 markers, 580 frames at 100 Hz, her 43 rig markers labelled) made raw four ways."""
    import warnings

    from conftest import SHARED_DATA, vicon_body

    from articap.capture.formats import read_markers
    from articap.pipelines.operations.body import body_labelled
    from articap.solvers.body_landmarks import open_layout
    from articap.solvers.label_hands import BODY_SETTINGS, rig_entity

    path = SHARED_DATA / "c3d" / "Vicon.c3d"
    if not path.is_file():
        print(f"real body: skipped, {path} is not on this machine")
        return
    _, brig, _, _ = vicon_body(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the file's own quirks (tests/test_c3d.py checks them)
        stream = body_labelled(read_markers(path), open_layout("daphnee-vicon"))
    bodies = {both: rig_entity(brig.rig, "body", replace(BODY_SETTINGS, both_ways=both)) for both in (False, True)}
    names = list(stream.labels)
    rows = {False: [], True: []}
    cpu = 0.0
    for seed in (7, 0, 1, 2):
        raw, truth = make_raw(stream, np.random.default_rng(seed), swaps=6, ghosts_per_s=4.0)
        col = truth["column"][:, [names.index(s) for s in bodies[True].labels]]
        for both, body in bodies.items():
            t0 = time.process_time()
            lab = label_points(raw.positions, [], [], [body])
            cpu += (time.process_time() - t0) if both else 0.0
            score = score_labels(lab.column, col)
            rows[both].append((score["recall"], score["wrong_rate"]))
    rt = 4 * stream.n_frames / stream.rate / cpu
    (r1, w1), (r2, w2) = (np.array(rows[b]).T for b in (False, True))
    print(f"real body (Vicon.c3d's Daphnee made raw, {len(bodies[True].labels)} markers, four draws): both ways "
          f"{rt:.1f}x real time, recall {r2.min():.2%}-{r2.max():.2%} ({target(r2.min(), '>=', 0.995)}), wrong {w2.max():.3%} "
          f"({target(w2.max(), '<=', 0.0005)}); one pass forward {r1.min():.1%}-{r1.max():.1%}, wrong {w1.max():.3%}")


def body_take():
    """The hands' and the box's labels with an unlabelled body's markers among the points (8 s, seed 0)."""
    from articap.pipelines.demo.dataset import SimBody

    sim = procedural_objects()["box"]
    body = SimBody(0, "s01", 0.0003, RATE)
    models = hand_models()
    shapes = body.hand_shapes(models)
    rng = np.random.default_rng(0)
    stream, tr = simulate_interaction(sim, FRAMES, RATE, rng, shapes=shapes, noise=0.0003, gap_fraction=0.05, name="t")
    stream, _ = body.add_to_interaction(stream, "t", tr)
    raw, truth = make_raw(stream, rng)
    obj = sim.object
    parts = [RigidPart(f"{obj.name}:{p}", tuple(obj.labels_of(p)), obj.marker_positions[obj.part_mask(p)])
             for p in ("base", "moving") if obj.part_mask(p).any()]
    hands = [hand_entity(hand_rig(models[s], tr["layout"], s, shape=shapes[s]), f"hand:{s}") for s in ("left", "right")]
    t_lab, lab = best_of(lambda: label_points(raw.positions, parts, [], hands), repeat=1, clock=time.process_time)
    names = list(truth["labels"])
    col = truth["column"][:, [names.index(s) for s in lab.labels]]
    n_obj = sum(len(p.labels) for p in parts)
    o, hs = score_labels(lab.column[:, :n_obj], col[:, :n_obj]), score_labels(lab.column[:, n_obj:], col[:, n_obj:])
    n_body = len(body.layout)
    print(f"body take ({FRAMES / RATE:.0f} s, 2 hands + box, the body's {n_body} markers unlabelled among "
          f"{raw.n_markers} raw columns): {FRAMES / RATE / t_lab:.1f}x real time; box recall {o['recall']:.2%}, wrong "
          f"{o['wrong_rate']:.3%} ({target(o['wrong_rate'], '<=', 0.0005)}); hands recall {hs['recall']:.2%} "
          f"({target(hs['recall'], '>=', 0.995)}), wrong {hs['wrong_rate']:.3%} ({target(hs['wrong_rate'], '<=', 0.0005)})")


if __name__ == "__main__":
    main()
