"""Shared fixtures: seeded generators and the optional real data in ../shared/data (or $ARTICAP_DATA)."""
import os
from pathlib import Path

import numpy as np
import pytest

# the real recordings: $ARTICAP_DATA when set, else ../shared/data beside the repository
SHARED_DATA = Path(os.environ.get("ARTICAP_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")


def pytest_collection_finish(session):
    """The numba kernels compiled (or loaded from numba's cache) once, before the first test: no test pays for
    them, and the batch tests' spawned workers load the cache this writes (articap.solvers.kernels)."""
    if not session.items or session.config.option.collectonly:
        return
    from articap.solvers.kernels import warm_kernels

    seconds = warm_kernels()
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line(f"numba kernels ready in {seconds:.1f} s (articap.solvers.kernels.warm_kernels)")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def hands():
    """Both open hands ({side: LBSModel}, flat_hand_mean off) and their default layout, merged."""
    from articap.solvers.hand_layout import default_hand_layout
    from articap.solvers.hand_models import load_hand_model

    models = {s: load_hand_model("open", s, flat_hand_mean=False) for s in ("left", "right")}
    layout = {}
    for s, m in models.items():
        layout.update(default_hand_layout(m, s))
    return models, layout


def vicon_body(path: Path):
    """Daphnee of Vicon.c3d at `path` on the open body (the shipped daphnee-vicon layout), stage I fitted ->
    (model, body rig, obs (T, M, 3) metres NaN unseen, hold (T, M) bool: one seen sample in ten, on a fixed
    pattern, to hold out of stage II)."""
    import warnings

    from articap.capture.formats.c3d import read_c3d
    from articap.pipelines.operations.body import body_labelled
    from articap.solvers.body_fit import body_rig, fit_body_shape
    from articap.solvers.body_landmarks import open_layout
    from articap.solvers.open_body import open_body
    from articap.solvers.rig_fit import observations

    lay = open_layout("daphnee-vicon")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the file's own quirks (tests/test_c3d.py checks them)
        stream = body_labelled(read_c3d(path), lay)
    model = open_body()
    brig = body_rig(model, lay)
    obs = observations(stream, brig.rig)
    brig, _ = fit_body_shape(brig, [obs])
    T, M = obs.shape[:2]
    hold = ((np.arange(T)[:, None] * 3 + np.arange(M)[None, :] * 7) % 10 == 5) & np.isfinite(obs).all(-1)
    return model, brig, obs, hold


def held_out_mm(model, brig, obs, hold, fit) -> float:
    """mm, the median over the markers of each one's median distance at its held-out samples (hold (T, M)) from
    where the body fit (a BodyFit of obs with those samples left out) puts it."""
    from articap.geometry.rotations import axis_angle_to_matrix
    from articap.solvers.kinematics import positions

    T, M = obs.shape[:2]
    R = axis_angle_to_matrix((fit.pose + model.pose_mean).reshape(T, -1, 3)[:, brig.keep])
    d = np.linalg.norm(positions(brig.rig.kinematics(), R, fit.trans) - obs, axis=-1)
    return 1e3 * np.median([np.median(d[hold[:, m], m]) for m in range(M) if hold[:, m].any()])


def shared_data(*parts: str) -> Path:
    """Path under ../shared/data, or skip the test with a reason when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data not available: {path} (set ARTICAP_DATA to the data folder, or put it at ../shared/data)")
    return path


def rigid_scene(rng, T=200, M=6, noise=0.0):
    """A rigid marker cluster: source (M, 3), target (T, M, 3) = source posed by R (T, 3, 3), t (T, 3) + noise."""
    from scipy.spatial.transform import Rotation

    from articap.geometry.kabsch import apply_rigid

    src = rng.uniform(-0.08, 0.08, size=(M, 3))
    R = Rotation.random(T, random_state=1).as_matrix()
    t = rng.uniform(-1, 1, size=(T, 3))
    tgt = apply_rigid(R, t, src) + rng.normal(scale=noise, size=(T, M, 3))
    return src, tgt, R, t


def object_dataset(folder: Path, *, seed: int = 0, seconds: float = 10.0, calib_seconds: float | None = None,
                   objects=None, formats=(".c3d",)) -> dict:
    """The object-only captures of articap.sim.captures.simulate_dataset as files (no articap.toml):
    folder/objects/<obj>/ (object.json + meshes), folder/captures/sim/<obj>_{calib,use}.<ext> and their truth
    folder/truth/sim/<obj>_{calib,use}.npz. -> {relative path: Path} of what was written."""
    from articap.capture.formats import write_markers
    from articap.pipelines.files.project import save_object
    from articap.sim.captures import save_truth, simulate_dataset

    written = {}
    for cap in simulate_dataset(seed=seed, seconds=seconds, calib_seconds=calib_seconds, objects=objects):
        obj = cap["object"].object
        obj_dir = folder / "objects" / cap["object"].name
        if not (obj_dir / "object.json").is_file():
            written[f"objects/{cap['object'].name}/object.json"] = save_object(obj, obj_dir)
        for ext in formats:
            p = folder / "captures" / "sim" / f"{cap['name']}{ext}"
            p.parent.mkdir(parents=True, exist_ok=True)
            write_markers(cap["stream"], p)
            written[p.relative_to(folder).as_posix()] = p
        p = save_truth(folder / "truth" / "sim" / f"{cap['name']}.npz", cap["truth"])
        written[p.relative_to(folder).as_posix()] = p
    return written


def calibrated_box(folder: Path, *, seed: int, seconds: float) -> Path:
    """A simulated box (object_dataset, C3D captures only) with the box calibrated: -> its object folder."""
    from articap.pipelines.cli import main

    object_dataset(folder, seed=seed, seconds=seconds, calib_seconds=6.0, objects=["box"])
    obj = folder / "objects" / "box"
    assert main(["calibrate", str(obj), str(folder / "captures" / "sim" / "box_calib.c3d")]) == 0
    return obj


def hands_capture(root: Path, sides, n_frames: int, rng, name: str):
    """A simulated grasp-and-release capture of the open hands `sides` at 120 Hz, written as root/<name>.c3d,
    and its subject (root/subjects/s01, the default layout): -> (subject folder, capture path)."""
    from articap.capture.formats import write_markers
    from articap.pipelines.files.project import new_subject, write_subject
    from articap.sim.hands import grasp_release_motion, simulate_hands
    from articap.solvers.hand_layout import default_hand_layout
    from articap.solvers.hand_models import load_hand_model

    models = {s: load_hand_model("open", s, flat_hand_mean=False) for s in sides}
    layout, pose, trans, shape = {}, {}, {}, {}
    for s, m in models.items():
        layout.update(default_hand_layout(m, s))
        pose[s], trans[s] = grasp_release_motion(n_frames, 120.0, rng, side=s)
        shape[s] = rng.normal(size=10)
    stream, _ = simulate_hands(models, layout, pose, shape, trans, 120.0, rng)
    subject = root / "subjects" / "s01"
    write_subject(new_subject(subject, layout))
    capture = root / f"{name}.c3d"
    write_markers(stream, capture)
    return subject, capture


def box_takes_dataset(folder: Path, *, seed: int, takes: int = 1, solve: str | None = None) -> Path:
    """A one-object dataset as `articap synth` writes it: the box, `takes` takes of 1 s at 120 Hz (a 4 s
    calibration capture and a 3 s range of motion). solve : a sequence key ("s01/box_use_01") run once, after
    the box is calibrated and the subject's stage I fitted. -> folder."""
    from articap.pipelines.demo.dataset import write_dataset
    from articap.pipelines.runner.dataset import load_dataset
    from articap.pipelines.runner.prepare import prepare_object, prepare_subject
    from articap.pipelines.runner.sequence import run_sequence

    write_dataset(folder, seed=seed, seconds=1.0, calib_seconds=4.0, rom_seconds=3.0, objects=("box",), takes=takes)
    if solve is not None:
        ds = load_dataset(folder)
        prepare_object(ds, "box")
        prepare_subject(ds, "s01")
        assert run_sequence(ds, solve)["status"] == "done"
    return folder


@pytest.fixture
def ds(source, tmp_path):
    """A fresh copy of the module's `source` dataset folder (a module defines `source`), for a test to change."""
    import shutil

    folder = tmp_path / "ds"
    shutil.copytree(source, folder)
    return folder
