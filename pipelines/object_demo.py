"""Object stages end to end on simulated data, printing errors against the ground truth.

`demo_objects(dataset_dir)`: for every object of a dataset written by `articap synth`
(objects/<name>/, captures/<subject>/<name>_calib.* and <name>_use.*, truth/<subject>/*.npz):
calibrate the axis, write calib.json, solve the use capture, write its outputs, print the errors.

`replay_arctic(arctic_dir)`: real ARCTIC meshes and real object trajectories (30 Hz, upsampled to
120 Hz) replayed through simulated markers, calibrated from a simulated sweep, solved, and
compared with ARCTIC's own rows (the ARCTIC export posed the way ARCTIC poses its meshes).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

ARCTIC_AXIS_POINT = np.zeros(3)
ARCTIC_AXIS_DIRECTION = np.array([0.0, 0.0, -1.0])


def upsample_arctic(rows, rate_in: float = 30.0, rate_out: float = 120.0):
    """ARCTIC rows (T, 7) [arti, rot, trans mm] at rate_in -> arti (N,), rot (N, 3), trans (N, 3) metres
    at rate_out, smooth: cubic splines for angle and translation, a rotation spline for the orientation."""
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, RotationSpline

    rows = np.asarray(rows, dtype=np.float64)
    tk = np.arange(len(rows)) / rate_in
    tn = np.arange(int(np.floor(tk[-1] * rate_out + 1e-9)) + 1) / rate_out
    arti = CubicSpline(tk, rows[:, 0])(tn)
    trans = CubicSpline(tk, rows[:, 4:7] / 1000.0)(tn)
    rot = RotationSpline(tk, Rotation.from_rotvec(rows[:, 1:4]))(tn).as_rotvec()
    return arti, rot, trans


def arctic_sim_object(object_dir, *, n_per_part: int = 5, seed: int = 7, range_rad=None):
    """SimObject for an ARCTIC object folder (bottom.obj = base, top.obj = moving, ARCTIC's axis)."""
    import trimesh

    from articap.sim.objects import SimObject, place_markers

    object_dir = Path(object_dir)
    top = trimesh.load(object_dir / "top.obj", force="mesh", process=False)
    bottom = trimesh.load(object_dir / "bottom.obj", force="mesh", process=False)
    obj = place_markers(object_dir.name, bottom, top, n_per_part, np.random.default_rng(seed),
                        axis_point=ARCTIC_AXIS_POINT, axis_direction=ARCTIC_AXIS_DIRECTION,
                        mesh_files={"base": "bottom.obj", "moving": "top.obj"})
    rng_rad = np.radians([0.0, 120.0]) if range_rad is None else np.asarray(range_rad, float)
    return SimObject(object=obj, axis_point=ARCTIC_AXIS_POINT.copy(), axis_direction=ARCTIC_AXIS_DIRECTION.copy(),
                     range=rng_rad)


def replay_arctic_sequence(sim, rows, rng, *, calib_frames: int = 1200, noise: float = 0.0003,
                           gap_fraction: float = 0.05) -> dict:
    """Calibrate `sim` from a simulated sweep, replay `rows` (ARCTIC, 30 Hz) at 120 Hz, solve, and
    return object_errors plus `arctic_vertex_mm`: mean vertex distance (both parts, valid frames at
    the original 30 Hz) between ARCTIC's rows and our export, both posed ARCTIC's way."""
    from articap.calib.axis import calibrate_object
    from articap.capture.formats.arctic_export import arctic_rows, pose_arctic
    from articap.sim.captures import simulate_calibration, simulate_object_capture
    from articap.solvers.evaluation import object_errors
    from articap.solvers.object_solve import solve_object

    stream_c, _ = simulate_calibration(sim, calib_frames, 120.0, rng, noise=noise, gap_fraction=gap_fraction)
    cal = calibrate_object(sim.object, stream_c.positions)
    arti, rot, trans = upsample_arctic(rows)
    stream, truth = simulate_object_capture(sim, arti, rot, trans, 120.0, rng, noise=noise, gap_fraction=gap_fraction)
    sol = solve_object(sim.object, stream.positions, calib=cal)
    err = object_errors(sim.object, sol, cal, truth)
    ours = arctic_rows(sol, cal)[::4].astype(np.float64)   # 120 Hz frame 4k is ARCTIC's frame k
    rows = np.asarray(rows, dtype=np.float64)[: len(ours)]
    ok = np.isfinite(ours).all(axis=1)
    d = []
    for part, ppart in (("moving", "top"), ("base", "bottom")):
        v = np.asarray(sim.object.meshes[part].vertices)
        d.append(np.linalg.norm(pose_arctic(rows[ok], v, ppart) - pose_arctic(ours[ok], v, ppart), axis=2))
    err["arctic_vertex_mm"] = float(1000 * np.concatenate(d, axis=1).mean())
    err["arctic_arti_deg"] = float(np.degrees(np.abs(ours[ok, 0] - rows[ok, 0])).mean())
    err["export_dtype"] = str(arctic_rows(sol, cal).dtype)
    return err


def replay_arctic(arctic_dir, *, seed: int = 0, out=print) -> dict:
    """Every sequences/*/*.object.npy under arctic_dir whose object folder exists -> errors dict per sequence."""
    from articap.pipelines.reports import format_errors

    arctic_dir = Path(arctic_dir)
    results, sims = {}, {}
    for path in sorted(arctic_dir.glob("sequences/*/*.object.npy")):
        name = path.name.split("_")[0]
        if not (arctic_dir / "objects" / name).is_dir():
            continue
        if name not in sims:
            sims[name] = arctic_sim_object(arctic_dir / "objects" / name)
        rows = np.load(path)
        e = replay_arctic_sequence(sims[name], rows, np.random.default_rng([seed, len(results)]))
        results[path.name] = e
        out(f"{path.name}: {format_errors(e)}; vs ARCTIC's rows: vertices {e['arctic_vertex_mm']:.3f} mm, "
            f"articulation {e['arctic_arti_deg']:.3f} deg")
    return results


def demo_objects(dataset_dir, out_dir=None, *, out=print) -> dict:
    """Calibrate and solve every simulated object of `dataset_dir`, printing errors against the truth.

    Writes objects/<name>/calib.json and <out_dir>/<name>_use/{object.npz,<name>_use.object.npy}
    (out_dir defaults to dataset_dir/out/objects). Returns dict object name -> errors dict.
    """
    import json
    import warnings

    from articap.calib.axis import calibrate_object
    from articap.errors import LayoutError
    from articap.pipelines.object_files import capture_stem, object_positions, save_solution
    from articap.pipelines.project_files import load_object, save_calibration
    from articap.pipelines.reports import format_errors
    from articap.sim.captures import load_truth
    from articap.solvers.evaluation import object_errors
    from articap.solvers.object_solve import solve_object

    dataset_dir = Path(dataset_dir)
    out_dir = dataset_dir / "out" / "objects" if out_dir is None else Path(out_dir)
    results = {}
    objects = sorted(p.parent for p in dataset_dir.glob("objects/*/object.json"))
    if not objects:
        raise LayoutError(f"{dataset_dir}: no objects/<name>/object.json (write a dataset with `articap synth DIR`)")
    for folder in objects:
        name = folder.name
        caps = {kind: _first(dataset_dir.glob(f"captures/*/{name}_{kind}.*")) for kind in ("calib", "use")}
        if caps["use"] is None:
            continue
        obj = load_object(folder)
        cal = None
        if not obj.is_rigid:
            if caps["calib"] is None:
                out(f"{name}: no calibration capture {name}_calib.*; skipped")
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")   # markers missing from a capture are reported by the CLI
                pos, _ = object_positions(obj, caps["calib"])
            cal = calibrate_object(obj, pos, where=str(caps["calib"]))
            save_calibration(folder, cal)
            out(f"{name}: calibrated from {caps['calib'].name}: range {cal.range_deg:.1f} deg, RMS {cal.rms_mm:.3f} mm")
        pos, _ = object_positions(obj, caps["use"])
        sol = solve_object(obj, pos, calib=cal)
        stem = capture_stem(caps["use"])
        save_solution(out_dir / stem, stem, sol, cal)
        truth_path = _first(dataset_dir.glob(f"truth/*/{stem}.npz"))
        s = sol.summary()
        line = (f"{name}: {stem}: {s['valid']}/{s['frames']} frames valid, residual median "
                f"{s['residual_mm_median']:.3f} mm, {s['rejected_markers']} outlier samples dropped")
        if truth_path is not None:
            e = object_errors(obj, sol, cal, load_truth(truth_path))
            results[name] = e
            line += "\n  against truth: " + format_errors(e)
        out(line)
    summary = out_dir / "errors.json"
    from articap.capture.formats.atomic import write_text

    write_text(summary, json.dumps(results, indent=2) + "\n")
    return results


def _first(paths):
    paths = sorted(paths, key=lambda p: (p.suffix != ".c3d", str(p)))   # prefer C3D when both exist
    return paths[0] if paths else None
