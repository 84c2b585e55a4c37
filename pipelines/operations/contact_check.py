"""`articap contact SEQ --check N`: a second opinion on contact.npz from python-fcl (the optional extra
articap[fcl]): N frames recomputed at the file's own settings and compared. Nothing is written."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from articap.errors import ArticapError
from articap.solvers.contact import ContactConfig, HandSurface, PartSurface

from .contact import output_names, parse_frames, sequence_scene


def check(seq, n: int, *, threshold_mm: float | None = None, frames: str | None = None) -> dict:
    """The checks of --check N, then check_contact on the sequence's rows (an opened Sequence)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ArticapError(f"--check must be a number of frames >= 1, got {n!r}")
    if threshold_mm is not None:
        raise ArticapError("--check compares with contact.npz as written, at its own threshold: "
                           "give no --threshold-mm")
    rows = parse_frames(frames, seq.first_frame, seq.frames)
    hands, parts, _, _ = sequence_scene(seq, rows)
    return check_contact(Path(seq.folder) / output_names(seq, rows)[0], seq, rows, hands, parts, n)


CHECK_TOL_M = 1e-6   # --check: largest distance difference that agrees (contact.npz holds float32 metres)


def check_contact(path: Path, seq, rows: slice, hands: dict, parts: dict, n: int) -> dict:
    """`articap contact SEQ --check N`: N frames of contact.npz (evenly spread over the frames with a valid
    hand) recomputed with python-fcl (articap.solvers.fcl_engine: unsigned distances by FCL, signs by
    articap's inside test, crossing triangle pairs by FCL's collide) at the file's own settings, and
    compared: the largest distance difference, the labels that differ, and per hand-part pair the ring
    vertices FCL's pairs give against articap's rings of the same frame.
    -> {"file", "config", "frames": [per frame], "max_diff_m", "label_diffs", "ring_diffs", "ok"}."""
    try:
        from articap.solvers import fcl_engine
        fcl_engine.bvh(np.zeros((3, 3)), np.array([[0, 1, 2]]))
    except ImportError:
        raise ArticapError("--check needs python-fcl: pip install 'articap[fcl]'") from None
    from articap.pipelines.files.contact_file import ContactFile

    if not path.is_file():
        raise ArticapError(f"{path}: no contact file to check; run `articap contact {seq.folder}` first")
    with ContactFile(path) as f:
        sc = f.scalars
        try:
            cfg = ContactConfig(threshold_m=float(sc["threshold_m"]), penetration_cutoff_m=float(sc["penetration_cutoff_m"]),
                                max_distance_m=float(sc["max_distance_m"]))
            span = (int(sc["frame_start"]), int(sc["frame_stop"]))
        except KeyError as e:
            raise ArticapError(f"{path}: lacks {e.args[0]!r} (a damaged contact.npz?)") from None
        want = (seq.first_frame + rows.start, seq.first_frame + rows.stop)
        if span != want or f.frames != rows.stop - rows.start:
            raise ArticapError(f"{path}: covers frames {span[0]}..{span[1] - 1}, the sequence's "
                               f"{want[0]}..{want[1] - 1}: written from other fits? run `articap contact` again")
        obj_valid = np.logical_and.reduce([np.asarray(tr.valid, bool) for tr in parts.values()])
        hand_valid = {side: np.asarray(h.valid, bool) & obj_valid for side, h in hands.items()}
        usable = np.flatnonzero(np.logical_or.reduce(list(hand_valid.values())))
        if not len(usable):
            raise ArticapError(f"{seq.folder}: no frame with a valid hand and object to check")
        picks = usable[np.unique(np.linspace(0, len(usable) - 1, min(n, len(usable))).round().astype(int))]
        hsurf = {side: HandSurface.from_faces(h.faces, h.n_vertices, f"{side} hand") for side, h in hands.items()}
        prepared = {p: fcl_engine.PreparedPart(PartSurface.from_mesh(tr.mesh, p)) for p, tr in parts.items()}
        report = []
        for r in picks:
            frame_hands = {side: (np.asarray(h.pose(np.array([r]))[0], dtype=np.float64), hsurf[side])
                           for side, h in hands.items() if hand_valid[side][r]}
            frame_parts = {p: (prepared[p], np.asarray(tr.R[r], np.float64), np.asarray(tr.t[r], np.float64))
                           for p, tr in parts.items()}
            got = fcl_engine.fcl_frame(frame_hands, frame_parts, cfg)
            row = slice(int(r), int(r) + 1)
            diff, labels, total = 0.0, 0, 0
            for key in [f"{s}_distance" for s in frame_hands] + [f"{p}_distance" for p in parts]:
                stored = f.read(key, row)[0].astype(np.float64)
                mine = got[key]
                both = np.isfinite(stored) & np.isfinite(mine)
                if (np.isfinite(stored) != np.isfinite(mine)).any():
                    diff = float("inf")
                elif both.any():
                    diff = max(diff, float(np.abs(stored[both] - mine[both]).max()))
                lab = key.replace("_distance", "_part" if key.split("_")[0] in hands else "_hand")
                labels += int((f.read(lab, row)[0] != got[lab]).sum())
                total += len(mine)
            pairs = {}
            for (side, p), ((fh, fp, k), (ah, ap)) in got["rings"].items():
                pairs[f"{side}-{p}"] = {"fcl_pairs": k, "fcl_vertices": int(fh.sum() + fp.sum()),
                                        "articap_vertices": int(ah.sum() + ap.sum()),
                                        "differ": int((fh != ah).sum() + (fp != ap).sum())}
            report.append({"frame": int(seq.first_frame + rows.start + r), "max_diff_m": diff,
                           "label_diffs": labels, "labels": total, "pairs": pairs})
    max_diff = max(x["max_diff_m"] for x in report)
    label_diffs = sum(x["label_diffs"] for x in report)
    ring_diffs = sum(v["differ"] for x in report for v in x["pairs"].values())
    return {"file": path, "config": cfg, "frames": report, "max_diff_m": max_diff, "label_diffs": label_diffs,
            "ring_diffs": ring_diffs, "ok": max_diff <= CHECK_TOL_M and label_diffs == 0 and ring_diffs == 0,
            "tolerance_m": CHECK_TOL_M}
