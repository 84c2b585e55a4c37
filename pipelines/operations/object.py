"""`articap object` as a function: solve an object's base pose and articulation per frame of a capture and
write OUT/object.npz, OUT/<capture>.object.npy (ARCTIC) and OUT/sequence.json (keeping the subject and hand
model a hands run of the same capture put there; another capture's folder, by the capture file's sha256, or
another object's object.npz is refused before any work)."""
from __future__ import annotations

import numpy as np

from articap.errors import ArticapError, MarkerDataError
from articap.pipelines.files.project import load_calibration, load_object, require_markers, require_meshes
from articap.pipelines.files.provenance import capture_provenance, file_sha256
from articap.pipelines.files.sequence_folder import check_sequence_output, update_sequence
from articap.pipelines.files.solutions import capture_stem, capture_truth, check_output, object_positions, save_solution


def run_object(object_dir, capture, out, *, outlier_mm: float = 3.0, topic=None, truth=None,
               allow_missing: bool = False, export_rate: float | None = None) -> dict:
    """The command as a function. truth : simulated truth npz (articap.sim.captures.save_truth) of this
    capture, checked before solving, or None. allow_missing : solve without object.json markers the capture
    lacks (else an error naming them). export_rate : Hz of the .object.npy (None: the capture's).
    -> {"object", "calib" (None for a rigid object), "solution", "stream", "truth" (dict or None),
        "provenance" (the npz's provenance keys), "written": [object.npz, <stem>.object.npy, sequence.json]}."""
    from articap.solvers.object_solve import solve_object

    if not outlier_mm > 0:
        raise ArticapError(f"--outlier-mm must be > 0, got {outlier_mm}")
    if export_rate is not None and not export_rate > 0:
        raise ArticapError(f"--rate must be > 0 Hz, got {export_rate:g}")
    stem = capture_stem(capture)
    check_output(out, stem)   # before the work: fail fast
    check_sequence_output(out, stem)
    obj = load_object(object_dir)
    require_markers(obj, object_dir)
    if truth:   # the truth errors include vertex errors on the part meshes
        require_meshes(obj, "--truth (vertex errors)", object_dir)
    cal = load_calibration(object_dir, obj)
    pos, stream = object_positions(obj, capture, topic, allow_missing=allow_missing)
    check_sequence_output(out, stem, stream.n_frames)
    prov = capture_provenance(stream, capture, entity=f"object:{obj.name}", digest=file_sha256(capture))
    check_output(out, stem, prov)   # the same capture (by digest) and the same object, before solving
    truth = capture_truth(truth, obj, pos) if truth else None   # before solving: fail fast, write nothing
    sol = solve_object(obj, pos, calib=cal, outlier_mm=outlier_mm)
    if not sol.valid.any():   # an all-NaN result is a failed run, not an output: say why, write nothing
        b = obj.part_mask("base")
        seen = np.isfinite(pos[..., 0])
        nb = int(seen[:, b].sum(axis=1).max()) if len(pos) else 0
        if nb < 3:
            why = f"at most {nb} of the base markers {obj.labels_of('base')} are seen in one frame (3 are needed)"
        elif sol.base_valid.any():
            why = (f"the base is solved in {int(sol.base_valid.sum())} frames, but none of them sees a moving "
                   f"marker of {obj.labels_of('moving')} that fits the calibration")
        else:
            why = "no frame has 3 non-collinear base markers that fit object.json"
        raise MarkerDataError(f"{capture}: object {obj.name}: none of the {len(pos)} frames could be solved: {why}")
    npz, npy = save_solution(out, stem, sol, cal, provenance=prov, export_rate=export_rate)
    seq = update_sequence(out, name=stem, rate=stream.rate, first_frame=stream.first_frame,
                          frames=stream.n_frames, object_dir=object_dir)
    return {"object": obj, "calib": cal, "solution": sol, "stream": stream, "truth": truth, "provenance": prov,
            "written": [npz, npy, seq]}
