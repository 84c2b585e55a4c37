"""`articap evaluate`'s work: score solved sequences against their truth with ARCTIC's metrics.

Both sides are solved-sequence folders (sequence.json + object.npz and/or hands.npz, see
articap.pipelines.files.sequence_folder) or folders holding them anywhere below. The metrics themselves are
articap.solvers.arctic_metrics (per-frame arrays); this module finds and pairs the folders, turns each into
the arrays (posed vertices, joints, and the interaction fields of articap.solvers.fields), and reduces:
per sequence, per object and overall, every level the NaN-skipping mean over all its FRAMES (MDev: its
windows), as ARCTIC's evaluate_metrics.py reduces, never a mean of sequence means.

Pairing: a folder's key is its path relative to the argument ("." when the argument is itself a
sequence). Prediction and truth pair by key; the keys left over pair by sequence name (sequence.json
"name") when that name is unique on both sides; what remains is reported as unmatched, not scored.

Fields of the PREDICTION come from its meshes with the same clamp as the truth (0.10 m): a mesh-derived
field is, by ARCTIC's interfield.py, clamped; ARCTIC's "prediction not clamped" concerns networks that
regress the field directly, which articap's metric (solvers.arctic_metrics.field_error_mm) still allows.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from articap.errors import ArticapError
from articap.pipelines.files.sequence_folder import SEQUENCE_FILE, read_sequence
from articap.solvers.arctic_metrics import (
    SKIP_FRAMES,
    HandFrames,
    ObjectFrames,
    SequenceFrames,
    object_diameter,
    reduce_sequences,
    sequence_metrics,
)

# (metric, column title, unit, format) in the order of ARCTIC's Table 2, then the field columns
COLUMNS = [("cdev_mm", "CDev", "mm"), ("mrrpe_rl_mm", "MRRPE rl", "mm"), ("mrrpe_ro_mm", "MRRPE ro", "mm"),
           ("mdev_mm", "MDev", "mm"), ("acc_h_ms2", "ACC h", "m/s2"), ("acc_o_ms2", "ACC o", "m/s2"),
           ("mpjpe_mm", "MPJPE", "mm"), ("aae_deg", "AAE", "deg"), ("success_rate_pct", "SR", "%"),
           ("field_ho_mm", "field ho", "mm"), ("field_oh_mm", "field oh", "mm"),
           ("field_acc_ho_ms2", "fACC ho", "m/s2"), ("field_acc_oh_ms2", "fACC oh", "m/s2")]


# ------------------------------------------------------------------------------------ finding, pairing

def find_sequences(root) -> dict[str, Path]:
    """The solved-sequence folders of an argument: {".": root} when root holds sequence.json, else every
    folder below holding one, keyed by its path relative to root (posix). ArticapError when root is not
    a folder or holds none."""
    root = Path(root)
    if not root.is_dir():
        raise ArticapError(f"{root}: not a folder (expected a solved-sequence folder or a folder of them)")
    if (root / SEQUENCE_FILE).is_file():
        return {".": root}
    found = {p.parent.relative_to(root).as_posix(): p.parent for p in sorted(root.rglob(SEQUENCE_FILE))}
    if not found:
        raise ArticapError(f"{root}: no {SEQUENCE_FILE} in it or in any folder below it")
    return found


def match_sequences(pred: dict[str, str], truth: dict[str, str]) -> tuple[list, list, list]:
    """Pair prediction and truth keys. pred, truth : {key: sequence name}.
    Returns (pairs [(pred key, truth key)], prediction keys without truth, truth keys without prediction):
    first by key, then the rest by a name unique on both sides."""
    if list(pred) == ["."] and list(truth) == ["."]:
        return [(".", ".")], [], []
    pairs = [(k, k) for k in truth if k in pred]
    rest_p = [k for k in pred if k not in truth]
    rest_t = [k for k in truth if k not in pred]
    names_p = {}
    for k in rest_p:
        names_p.setdefault(pred[k], []).append(k)
    names_t = {}
    for k in rest_t:
        names_t.setdefault(truth[k], []).append(k)
    for name, ks in names_t.items():
        if len(ks) == 1 and len(names_p.get(name, ())) == 1:
            pairs.append((names_p[name][0], ks[0]))
    used_p, used_t = {p for p, _ in pairs}, {t for _, t in pairs}
    return pairs, [k for k in pred if k not in used_p], [k for k in truth if k not in used_t]


# ------------------------------------------------------------------------------ a sequence as arrays

def _part_order(meshes) -> list[str]:
    return sorted(meshes, key=lambda p: (p != "base", p))   # base first, as the fields and contact.npz


def load_frames(seq, *, with_fields: bool = True) -> tuple[SequenceFrames, object]:
    """One solved sequence as the metrics' arrays. seq : articap.pipelines.files.sequence_folder.Sequence.
    Returns (SequenceFrames, the ArticulatedObject or None). Fields are taken from contact.npz when it holds
    them for every frame, else computed (solvers.fields), when the sequence has both an object and a hand
    and with_fields is set."""
    hands_data = seq.hand_tracks
    track = seq.object_track
    hands = {side: HandFrames(np.asarray(h.joints(), float), np.asarray(h.vertices(), float),
                              np.asarray(h.valid, bool)) for side, h in hands_data.items()}
    obj_frames, obj = None, None
    if track is not None:
        obj = track.obj
        parts = _part_order(obj.meshes)
        verts = [np.asarray(track.vertices(p), float) for p in parts]
        base_mask = np.concatenate([np.full(v.shape[1], p == "base") for p, v in zip(parts, verts)])
        obj_frames = ObjectFrames(np.concatenate(verts, axis=1), base_mask,
                                  None if obj.is_rigid else np.asarray(track.arti, float), np.asarray(track.valid, bool))
    fields = {}
    if with_fields and track is not None and hands_data:
        fields = _stored_fields(seq, hands_data)
    if with_fields and track is not None and hands_data and not fields:
        from articap.solvers.contact import HandTrack, PartTrack
        from articap.solvers.fields import interaction_fields

        hand_tracks = {side: HandTrack(vertices=hands[side].vertices, faces=np.asarray(h.model.faces),
                                       valid=hands[side].valid) for side, h in hands_data.items()}
        part_tracks = {}
        for p in _part_order(obj.meshes):
            R, t = track.part_pose(p)
            part_tracks[p] = PartTrack(mesh=obj.meshes[p], R=R, t=t, valid=np.asarray(track.valid, bool))
        fields = {k: np.asarray(v) for k, v in interaction_fields(hand_tracks, part_tracks).items()}
    return SequenceFrames(hands, obj_frames, fields), obj


def _stored_fields(seq, hands_data) -> dict:
    """The interaction fields contact.npz holds, if it covers every frame of the sequence and every hand
    (only the field_* and index_* arrays are decoded, articap.pipelines.files.contact_file)."""
    from articap.pipelines.files.contact_file import ContactFile
    from articap.solvers.fields import SIDE_CODE

    path = Path(seq.folder) / "contact.npz"
    fits = [p for p in (seq.object_npz, seq.hands_npz) if p is not None]
    if not path.is_file() or any(p.stat().st_mtime_ns > path.stat().st_mtime_ns for p in fits):
        return {}   # none, or labelled before the fits were last written: stale
    with ContactFile(path) as z:
        whole = "frame_start" in z.scalars and int(z.scalars["frame_start"]) == seq.first_frame \
            and int(z.scalars.get("frame_stop", -1)) == seq.first_frame + seq.frames
        keys = [k for k in z.keys if k.startswith(("field_", "index_"))]
        have = {side for side, c in SIDE_CODE.items() if f"field_{c}2o" in z.keys}
        if not whole or have != set(hands_data):
            return {}
        return {k: z.read(k) for k in keys}


def _diameter(obj) -> float | None:
    if obj is None:
        return None
    return object_diameter(np.concatenate([np.asarray(obj.meshes[p].vertices, float) for p in _part_order(obj.meshes)]))


# ------------------------------------------------------------------------------------------ the report

def _seq_label(key: str, name: str) -> str:
    return name if key == "." else key


def build_report(scored: list[tuple[str, str, dict]], unmatched_pred=(), unmatched_truth=(), *,
                 skip: int = SKIP_FRAMES) -> dict:
    """The report of scored sequences. scored : [(sequence label, object name or "-", sequence_metrics dict)].
    Returns {"sequences": {label: row}, "objects": {name: row}, "overall": row, "unmatched": {...},
    "skip_frames"}, each row {metric: float or None, frames, mdev_windows} (+ object and missing for a
    sequence), every level reduced frame-weighted over its sequences' frames."""
    def row(ms):
        r = reduce_sequences(ms)
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}

    sequences = {}
    for label, obj_name, m in scored:
        sequences[label] = {"object": obj_name, **row([m]), "missing": m["missing"]}
    objects = {}
    for obj_name in sorted({o for _, o, _ in scored}):
        objects[obj_name] = row([m for _, o, m in scored if o == obj_name])
    return {"skip_frames": skip, "sequences": sequences, "objects": objects,
            "overall": row([m for _, _, m in scored]),
            "unmatched": {"prediction": list(unmatched_pred), "truth": list(unmatched_truth)}}


CONTACT_NOTE = ("(CDev and MDev are ARCTIC's, and not errors against the truth: CDev is the predicted distance between "
                "the hand and object vertices the truth has within 3 mm, MDev their predicted relative motion per frame "
                "over the truth's contact windows; so the truth against itself gives its own contact gaps and sliding, "
                "not 0)")


def format_report(report: dict) -> str:
    """The report as a table: one row per sequence, per object and overall, ARCTIC's Table 2 columns."""
    head = ["", "frames"] + [f"{title} [{unit}]" for _, title, unit in COLUMNS]

    def cells(label, r):
        return [label, str(r["frames"])] + ["-" if r[k] is None else f"{r[k]:.2f}" for k, _, _ in COLUMNS]

    rows = [cells(k, r) for k, r in report["sequences"].items()]
    rows += [cells(f"object {k}", r) for k, r in report["objects"].items()]
    rows.append(cells("overall", report["overall"]))
    width = [max(len(x[i]) for x in [head] + rows) for i in range(len(head))]
    fmt = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, width)))
    lines = [fmt(head)] + [fmt(r) for r in rows]
    skip = report["skip_frames"]
    lines.append(f"(frames {skip} .. N-{skip} of each sequence; MDev over {report['overall']['mdev_windows']} "
                 "windows; '-' = nothing to score)" if skip else
                 f"(all frames; MDev over {report['overall']['mdev_windows']} windows; '-' = nothing to score)")
    lines.append(CONTACT_NOTE)
    for k, r in report["sequences"].items():
        gaps = {t: n for t, n in r["missing"].items() if n}
        if gaps:
            lines.append(f"{k}: frames valid in the truth but not in the prediction (not scored): "
                         + ", ".join(f"{t} {n}" for t, n in gaps.items()))
    for k, b in (report.get("body") or {}).items():
        got = "-" if b["mpjpe_mm"] is None else f"MPJPE {b['mpjpe_mm']:.2f} mm, mean vertex error {b['vertex_mm']:.2f} mm"
        lines.append(f"{k}: body {got} over {b['frames']} frames" + (f" ({b['missing']} valid in the truth only)"
                                                                     if b["missing"] else ""))
    for side, keys in report["unmatched"].items():
        if keys:
            other = "truth" if side == "prediction" else "prediction"
            lines.append(f"{side} without {other} (not scored): " + ", ".join(keys))
    return "\n".join(lines)


def evaluate(pred_dir, truth_dir, *, skip: int = SKIP_FRAMES) -> dict:
    """Score every paired sequence of pred_dir against truth_dir; returns `build_report`'s dict.
    ArticapError (one line) when an argument has no sequence, when nothing pairs, or when a pair
    disagrees on its frames."""
    pred, truth = find_sequences(pred_dir), find_sequences(truth_dir)
    pred_seq = {k: read_sequence(p) for k, p in pred.items()}
    truth_seq = {k: read_sequence(p) for k, p in truth.items()}
    pairs, lone_p, lone_t = match_sequences({k: s.name for k, s in pred_seq.items()},
                                            {k: s.name for k, s in truth_seq.items()})
    if not pairs:
        raise ArticapError(f"{pred_dir}: no sequence pairs with one of {truth_dir} (by relative path or name)")
    scored, bodies = [], {}
    for kp, kt in pairs:
        ps, ts = pred_seq[kp], truth_seq[kt]
        if (ps.frames, ps.first_frame) != (ts.frames, ts.first_frame):
            raise ArticapError(f"{ps.folder}: frames {ps.first_frame}+{ps.frames} but its truth {ts.folder} has "
                               f"{ts.first_frame}+{ts.frames}")
        pf, _ = load_frames(ps)
        tf, obj = load_frames(ts)
        if not tf.hands and tf.object is None:
            raise ArticapError(f"{ts.folder}: neither hands.npz nor object.npz to score against")
        m = sequence_metrics(pf, tf, float(ts.rate), diameter=_diameter(obj), skip=skip)
        scored.append((_seq_label(kt, ts.name), obj.name if obj is not None else "-", m))
        b = body_scores(ps.folder, ts.folder)
        if b is not None:
            bodies[_seq_label(kt, ts.name)] = b
    report = build_report(scored, [_seq_label(k, pred_seq[k].name) for k in lone_p],
                          [_seq_label(k, truth_seq[k].name) for k in lone_t], skip=skip)
    report["body"] = bodies
    return report


def body_scores(pred_folder, truth_folder) -> dict | None:
    """Body errors of a prediction against a truth that has body.npz: {"mpjpe_mm" (root-relative),
    "vertex_mm" (mean vertex distance, world frame, the truth's model posed with both), "frames" scored,
    "missing" (valid in the truth, not in the prediction)}; None when the truth has no body. A prediction
    without body.npz scores nothing (every truth frame missing)."""
    from articap.pipelines.files.body_file import read_body
    from articap.solvers.body_models import load_body_model
    from articap.solvers.evaluation import mpjpe
    from articap.solvers.lbs import forward

    truth = read_body(Path(truth_folder), absent_ok=True)
    if truth is None:
        return None
    pred = read_body(Path(pred_folder), absent_ok=True)
    tv = np.asarray(truth["body_valid"], bool)
    if pred is None:
        return {"mpjpe_mm": None, "vertex_mm": None, "frames": 0, "missing": int(tv.sum())}
    if pred["body_pose"].shape != truth["body_pose"].shape:
        raise ArticapError(f"{pred_folder}: body pose {pred['body_pose'].shape}, its truth {truth['body_pose'].shape} "
                           "(another body model?)")
    v = tv & np.asarray(pred["body_valid"], bool)
    if not v.any():
        return {"mpjpe_mm": None, "vertex_mm": None, "frames": 0, "missing": int(tv.sum())}
    err, _ = mpjpe(pred["body_joints"], truth["body_joints"], v)
    model = load_body_model(str(truth["body_model_spec"]))
    idx = np.flatnonzero(v)
    total = 0.0
    for a in range(0, len(idx), 256):   # a piece of frames at a time: (n, V, 3) meshes
        i = idx[a:a + 256]
        est = forward(model, pred["body_pose"][i], pred["body_shape"], pred["body_trans"][i]).vertices
        tru = forward(model, truth["body_pose"][i], truth["body_shape"], truth["body_trans"][i]).vertices
        total += np.linalg.norm(est - tru, axis=-1).mean(-1).sum()
    return {"mpjpe_mm": err * 1e3, "vertex_mm": total / len(idx) * 1e3, "frames": int(len(idx)),
            "missing": int((tv & ~v).sum())}
