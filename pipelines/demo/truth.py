"""Ground truth of a simulated interaction (articap.sim.interaction) written as a solved-sequence folder,
so `articap contact` and `articap evaluate` read simulated truth exactly as they read a solve:

    FOLDER/sequence.json     name, rate, first_frame, frames, object -> object/, subject -> subject/
    FOLDER/object.npz        arti, rot, trans (m), valid, residual_mm (zeros), rejected, labels, capture
    FOLDER/hands.npz         <side>_rot, _pose, _trans, _shape, _joints, _valid, _fitting_err
    FOLDER/object/           object.json (markers and the exact "axis") + part meshes
    FOLDER/subject/          subject.json: the hand marker layout, model "open"
    FOLDER/contact.npz       brute-force contact truth (articap.sim.contact_truth, trimesh: slow, exact), and
                             the interaction fields of the true meshes (articap.solvers.fields), labelled and
                             written a window of frames at a time (articap.pipelines.files.contact_file)
    FOLDER/<name>.c3d        the simulated capture, when a stream is given

Written from the truth dict itself (not read back), so a reader's mistake cannot hide in the truth.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from articap.capture.layout import PARTS

__all__ = ["truth_sources", "truth_tracks", "write_truth_sequence"]
POSE_PIECE = 256   # frames of a hand posed at once (truth_sources)


def truth_tracks(truth: dict) -> tuple[dict, dict]:
    """The truth's posed meshes as contact inputs: ({side: HandTrack}, {part: PartTrack})."""
    from articap.sim.interaction import part_poses
    from articap.solvers.contact import HandTrack, PartTrack
    from articap.solvers.lbs import forward

    o = truth["object_npz"]
    obj_valid = np.asarray(o["valid"], bool)
    poses = part_poses(np.nan_to_num(o["arti"]), np.nan_to_num(o["rot"]), np.nan_to_num(o["trans"]),
                       truth["axis_point"], truth["axis_direction"])
    parts = {p: PartTrack(mesh=truth["object"].meshes[p], R=poses[p][0], t=poses[p][1], valid=obj_valid)
             for p in PARTS if p in truth["object"].meshes}
    h = truth["hands_npz"]
    hands = {}
    for side, model in truth["models"].items():
        if f"{side}_rot" not in h:
            continue
        pose = np.concatenate([h[f"{side}_rot"], h[f"{side}_pose"]], axis=1)
        V = forward(model, np.nan_to_num(pose), h[f"{side}_shape"], np.nan_to_num(h[f"{side}_trans"])).vertices
        valid = np.asarray(h[f"{side}_valid"], bool)
        V[~valid] = np.nan
        hands[side] = HandTrack(vertices=V, faces=np.asarray(model.faces), valid=valid)
    return hands, parts


def truth_sources(truth: dict) -> tuple[dict, dict]:
    """The truth as the contact windows pose it (articap.pipelines.operations.contact.labelled_windows):
    ({side: HandSource}, {part: PartTrack}); a window's hands are posed from the truth's pose when asked,
    the same numbers as truth_tracks'."""
    from articap.pipelines.operations.contact import HandSource
    from articap.solvers.lbs import forward

    _, parts = truth_tracks({**truth, "models": {}})
    h = truth["hands_npz"]
    hands = {}
    for side, model in truth["models"].items():
        if f"{side}_rot" not in h:
            continue
        pose = np.nan_to_num(np.concatenate([h[f"{side}_rot"], h[f"{side}_pose"]], axis=1))
        trans = np.nan_to_num(h[f"{side}_trans"])
        valid = np.asarray(h[f"{side}_valid"], bool)

        def posed(rows, model=model, pose=pose, shape=h[f"{side}_shape"], trans=trans, valid=valid):
            rows = np.asarray(rows, dtype=np.int64)
            out = np.empty((len(rows), model.n_vertices, 3))
            for a in range(0, len(rows), POSE_PIECE):
                r = rows[a:a + POSE_PIECE]
                out[a:a + len(r)] = forward(model, pose[r], shape, trans[r]).vertices
            out[~valid[rows]] = np.nan
            return out
        hands[side] = HandSource(faces=np.asarray(model.faces), n_vertices=model.n_vertices, valid=valid, pose=posed)
    return hands, parts


def _savez(path: Path, arrays: dict) -> Path:
    from articap.capture.formats.atomic import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def write_truth_sequence(folder, truth: dict, *, stream=None, contact="brute-force", config=None) -> dict:
    """Write the truth of a simulated interaction as a solved-sequence folder (see the module docstring).

    truth : the dict articap.sim.interaction.simulate_interaction / replay_arctic returns
    stream : its MarkerStream, written as FOLDER/<name>.c3d when given
    contact : "brute-force" (or True): the contact truth by trimesh, slow and exact (seconds per hundred
              frames); "articap": articap's own labels of the true poses (fast; what the demo uses: its
              agreement with the brute force is what tests/test_contact.py asserts); False: none
    config : articap.solvers.contact.ContactConfig (default settings when None)
    -> {"sequence", "object.npz", "hands.npz", "object", "subject", "contact.npz", "capture"}: Paths written
    """
    from articap.capture.formats import write_markers
    from articap.pipelines.files.project import new_subject, save_object, write_subject
    from articap.pipelines.files.sequence_folder import write_sequence

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    name, T = str(truth["name"]), int(truth["frames"])
    obj = replace(truth["object"], axis=(np.asarray(truth["axis_point"], float),
                                         np.asarray(truth["axis_direction"], float)))
    written = {"object": save_object(obj, folder / "object").parent}
    written["subject"] = write_subject(new_subject(folder / "subject", truth["layout"], model=truth["hand_model"])).parent
    o = truth["object_npz"]
    written["object.npz"] = _savez(folder / "object.npz", {
        **o, "rejected": np.zeros((T, len(obj.marker_labels)), bool),
        "labels": np.array(obj.marker_labels, dtype=str), "capture": np.array(name)})
    written["hands.npz"] = _savez(folder / "hands.npz", truth["hands_npz"])
    written["sequence"] = write_sequence(folder, name=name, rate=float(truth["rate"]),
                                         first_frame=int(truth["first_frame"]), frames=T,
                                         object_dir=written["object"], subject_dir=written["subject"],
                                         hand_model="subject")
    if contact:
        from articap.sim.contact_truth import brute_force_contact
        from articap.solvers.contact import ContactConfig, contact_sequence, settings

        if contact not in (True, "brute-force", "articap"):
            raise ValueError(f"contact must be 'brute-force', 'articap' or False, got {contact!r}")
        from articap.capture.formats.atomic import atomic_path
        from articap.pipelines.files.contact_file import ContactWriter
        from articap.pipelines.operations.contact import labelled_windows

        cfg = config or ContactConfig()
        hands, parts = truth_sources(truth)
        brute = contact in (True, "brute-force")
        label = (lambda h, p: brute_force_contact(h, p, cfg)) if brute else (lambda h, p: contact_sequence(h, p, cfg))
        first = int(truth["first_frame"])
        path = folder / "contact.npz"
        with atomic_path(path) as tmp, ContactWriter(tmp, T, {**settings(cfg), "frame_start": np.int64(first),
                                                               "frame_stop": np.int64(first + T)}) as out:
            for _, arrays, _ in labelled_windows(hands, parts, label):   # a window of frames at a time
                out.add(arrays)
        written["contact.npz"] = path
    if stream is not None:
        written["capture"] = folder / f"{name}.c3d"
        write_markers(stream, written["capture"])
    return written
