"""Simulated captures: objects, marker placement, motion, measurement effects, determinism, dataset files."""
import numpy as np
import pytest
from conftest import shared_data

from articap.capture.layout import MARKER_RADIUS
from articap.errors import ArticapError
from articap.geometry.meshes import point_axis_distance, point_mesh_distance, points_inside
from articap.geometry.rotations import axis_angle_to_matrix
from articap.sim.captures import (
    articulation_profile,
    calibration_profile,
    random_motion,
    simulate_calibration,
    simulate_object_capture,
    simulate_sequence,
)
from articap.sim.objects import place_markers, procedural_objects

RATE = 120.0


@pytest.fixture(scope="module")
def objects():
    return procedural_objects()


def _angular_speed(rot, rate):
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(rot)
    return (R[1:] * R[:-1].inv()).magnitude() * rate


# -- objects ---------------------------------------------------------------------------------------

def test_procedural_objects_have_watertight_parts_of_realistic_size(objects):
    assert {"box", "laptop", "scissors"} <= set(objects)
    extent = {}
    for name, sim in objects.items():
        for part in ("base", "moving"):
            mesh = sim.object.meshes[part]
            assert mesh.is_watertight and mesh.volume > 0, (name, part)
        both = np.vstack([m.vertices for m in sim.object.meshes.values()])
        extent[name] = np.sort(np.ptp(both, axis=0))[::-1]
        assert np.isclose(np.linalg.norm(sim.axis_direction), 1.0)
    np.testing.assert_allclose(extent["box"], [0.20, 0.15, 0.10], atol=0.005)  # metres: 5 mm
    np.testing.assert_allclose(extent["laptop"][:2], [0.30, 0.20], atol=0.005)
    # scissors are oblique in their frame: measure along the blade instead of the bounding box
    sc = objects["scissors"].object.meshes["base"]
    v = sc.vertices - sc.vertices.mean(0)
    length = np.ptp(v @ np.linalg.svd(v, full_matrices=False)[2][0])
    assert 0.17 < length < 0.20
    ranges = {n: np.degrees(s.range) for n, s in objects.items()}
    np.testing.assert_allclose(ranges["box"], [0, 110]); np.testing.assert_allclose(ranges["laptop"], [0, 130])
    np.testing.assert_allclose(ranges["scissors"], [0, 60])


def test_some_axis_is_oblique_and_off_the_origin(objects):
    sim = objects["scissors"]
    assert np.abs(sim.axis_direction).max() < 0.95  # not along a coordinate axis
    assert point_axis_distance(np.zeros(3), sim.axis_point, sim.axis_direction) > 0.01


def test_markers_sit_one_radius_off_the_surface_and_away_from_the_axis(objects):
    for name, sim in objects.items():
        obj = sim.object
        for part, tag in (("base", "b"), ("moving", "m")):
            mask = obj.part_mask(part)
            assert 4 <= mask.sum() <= 6
            assert all(lab.startswith(f"{name}_{tag}") for lab in obj.labels_of(part))
            X = obj.marker_positions[mask]
            dist = point_mesh_distance(X, obj.meshes[part])
            np.testing.assert_allclose(dist, MARKER_RADIUS, atol=1e-6)  # metres: 1 um
            assert not points_inside(X, obj.meshes["base"]).any() and not points_inside(X, obj.meshes["moving"]).any()
            assert point_axis_distance(X, sim.axis_point, sim.axis_direction).min() >= 0.02
            sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
            assert sv[1] > 0.01  # metres: clearly not collinear
            gaps = np.linalg.norm(X[:, None] - X[None], axis=-1)[np.triu_indices(len(X), 1)]
            assert gaps.min() > 0.015  # spread out: no two markers within 1.5 cm


def test_opening_is_a_positive_rotation_that_lifts_the_lid(objects):
    from articap.geometry.rotations import rotate_about_axis

    sim = objects["box"]
    lid = sim.object.meshes["moving"].vertices
    opened = rotate_about_axis(lid, sim.axis_point, sim.axis_direction, np.radians(45))
    front = np.argmin(lid[:, 1])  # the lid's front edge, 15 cm from the hinge
    assert opened[front, 2] - lid[front, 2] == pytest.approx(0.15 * np.sin(np.radians(45)), abs=0.01)
    assert opened[:, 2].mean() > lid[:, 2].mean() + 0.03
    assert lid[:, 2].min() > 0.08  # the lid rests on the 8 cm base


def test_place_markers_rejects_too_few_markers(objects, rng):
    sim = objects["box"]
    with pytest.raises(ArticapError, match="at least 3 markers"):
        place_markers("x", sim.object.meshes["base"], sim.object.meshes["moving"], 2, rng,
                      axis_point=sim.axis_point, axis_direction=sim.axis_direction)


def test_place_markers_works_on_real_arctic_meshes(rng):
    import trimesh

    folder = shared_data("arctic", "objects", "laptop")
    top = trimesh.load(folder / "top.obj", force="mesh", process=False)
    bottom = trimesh.load(folder / "bottom.obj", force="mesh", process=False)
    obj = place_markers("laptop", bottom, top, 5, rng, axis_point=np.zeros(3), axis_direction=[0, 0, -1],
                        mesh_files={"base": "bottom.obj", "moving": "top.obj"}, n_candidates=1000)
    X = obj.marker_positions
    np.testing.assert_allclose(point_mesh_distance(X[obj.part_mask("base")], bottom), MARKER_RADIUS, atol=1e-6)
    np.testing.assert_allclose(point_mesh_distance(X[obj.part_mask("moving")], top), MARKER_RADIUS, atol=1e-6)
    assert point_axis_distance(X, np.zeros(3), [0, 0, -1]).min() >= 0.02


# -- motion ----------------------------------------------------------------------------------------

def test_random_motion_is_smooth_and_within_hand_speeds(rng):
    rot, trans = random_motion(1200, RATE, rng)
    assert rot.shape == trans.shape == (1200, 3)
    speed = np.linalg.norm(np.diff(trans, axis=0), axis=1) * RATE
    assert speed.max() <= 0.5 + 1e-3 and speed.max() > 0.2  # m/s: moves, but like a hand
    omega = _angular_speed(rot, RATE)
    assert omega.max() <= np.radians(180) * 1.01 and omega.max() > np.radians(45)
    accel = np.linalg.norm(np.diff(trans, 2, axis=0), axis=1) * RATE**2
    assert accel.max() < 20.0  # m/s^2: no jumps
    assert speed[0] < 0.01 and speed[-1] < 0.01  # starts and ends at rest


def test_articulation_profile_opens_holds_and_closes(rng):
    rng_range = np.radians([0.0, 110.0])
    w = articulation_profile(1200, RATE, rng, rng_range)
    assert w.shape == (1200,)
    assert w[0] == pytest.approx(0.0, abs=1e-12) and w[-1] == pytest.approx(0.0, abs=1e-9)
    assert np.radians(55) < w.max() <= np.radians(110)
    peak = np.flatnonzero(np.isclose(w, w.max(), atol=1e-6))
    assert len(peak) > 0.05 * len(w)  # a hold of at least 5 % of the capture
    assert np.abs(np.diff(w, 2)).max() * RATE**2 < 50  # rad/s^2: smooth


def test_calibration_profile_sweeps_the_range_several_times(rng):
    rng_range = np.radians([0.0, 60.0])
    w = calibration_profile(1200, RATE, rng, rng_range)
    high = w > np.radians(0.8 * 60)
    rises = np.count_nonzero(high[1:] & ~high[:-1])
    assert rises >= 3  # 10 s -> 3 cycles
    assert w.max() <= np.radians(60) + 1e-12 and w.min() >= -1e-12


def test_calibration_base_moves_slowly(objects, rng):
    _, truth = simulate_calibration(objects["laptop"], 600, RATE, rng)
    speed = np.linalg.norm(np.diff(truth["trans"], axis=0), axis=1) * RATE
    assert speed.max() <= 0.05 + 1e-4
    assert _angular_speed(truth["rot"], RATE).max() <= np.radians(15) * 1.01
    assert np.ptp(truth["arti"]) > np.radians(0.85 * 130) - 1e-9


# -- posing and measurement ------------------------------------------------------------------------

def test_posed_markers_follow_the_rigid_and_revolute_model(objects, rng):
    sim = objects["scissors"]
    stream, truth = simulate_sequence(sim, 600, RATE, rng, noise=0.0, gap_fraction=0.0)
    X = truth["markers"]
    R, t = axis_angle_to_matrix(truth["rot"]), truth["trans"]
    base = sim.object.part_mask("base")
    mov = ~base
    # base markers keep their mutual distances (rigid), to 1e-9 m
    D = np.linalg.norm(X[:, base, None] - X[:, None, base], axis=-1)
    assert np.abs(D - D[0]).max() < 1e-9
    # moving markers keep their distance to the (posed) axis and to the base markers along the axis
    p_w = np.einsum("tij,j->ti", R, sim.axis_point) + t
    d_w = np.einsum("tij,j->ti", R, sim.axis_direction)
    v = X[:, mov] - p_w[:, None]
    r = np.linalg.norm(v - np.einsum("tmi,ti->tm", v, d_w)[..., None] * d_w[:, None], axis=-1)
    r0 = point_axis_distance(sim.object.marker_positions[mov], sim.axis_point, sim.axis_direction)
    assert np.abs(r - r0).max() < 1e-9
    # with no noise and no gaps, the stream is the truth
    np.testing.assert_array_equal(stream.positions, X)
    assert truth["arti"].max() > 0.3


def test_at_articulation_zero_markers_are_the_rigidly_moved_canonical_centres(objects, rng):
    sim = objects["box"]
    rot, trans = random_motion(100, RATE, rng)
    _, truth = simulate_object_capture(sim, np.zeros(100), rot, trans, RATE, rng, noise=0.0, gap_fraction=0.0)
    R = axis_angle_to_matrix(rot)
    expect = np.einsum("tij,mj->tmi", R, sim.object.marker_positions) + trans[:, None]
    np.testing.assert_allclose(truth["markers"], expect, atol=1e-12)


def _kabsch(source, target):
    """R, t with target ~ source @ R.T + t (the slow, obvious reference fit)."""
    cs, ct = source.mean(0), target.mean(0)
    U, _, Vt = np.linalg.svd((source - cs).T @ (target - ct))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, ct - R @ cs


def test_truth_follows_the_design_conventions_under_an_independent_fit(objects, rng):
    from scipy.spatial.transform import Rotation

    for name, sim in objects.items():
        _, truth = simulate_sequence(sim, 240, RATE, rng, noise=0.0, gap_fraction=0.0)
        X = sim.object.marker_positions
        base, mov = sim.object.part_mask("base"), sim.object.part_mask("moving")
        for t in (0, 80, 160, 239, int(np.argmax(truth["arti"]))):  # the last one surely open
            R, tr = _kabsch(X[base], truth["markers"][t, base])  # x_world = R x_can + t
            np.testing.assert_allclose(Rotation.from_matrix(R).as_rotvec(), Rotation.from_rotvec(truth["rot"][t]).as_rotvec(), atol=1e-9)
            np.testing.assert_allclose(tr, truth["trans"][t], atol=1e-9)
            # the moving part relative to the base: a right-handed rotation by arti about d
            Rm, _ = _kabsch(X[mov], truth["markers"][t, mov])
            np.testing.assert_allclose(Rotation.from_matrix(R.T @ Rm).as_rotvec(), truth["arti"][t] * sim.axis_direction, atol=1e-9)


def test_nan_frames_of_a_replayed_trajectory_are_unseen(objects, rng):
    sim = objects["box"]
    rot, trans = random_motion(50, RATE, rng)
    trans[10:15] = np.nan
    stream, truth = simulate_object_capture(sim, np.zeros(50), rot, trans, RATE, rng, gap_fraction=0.0)
    assert not stream.visible[10:15].any() and stream.visible[:10].all() and np.isnan(truth["markers"][10:15]).all()


def test_noise_and_gaps_match_what_was_asked(objects, rng):
    stream, truth = simulate_sequence(objects["laptop"], 2400, RATE, rng, noise=0.0003, gap_fraction=0.08)
    err = (stream.positions - truth["markers"])[stream.visible]
    assert err.std() == pytest.approx(0.0003, rel=0.05)  # metres: 0.3 mm +- 5 %
    assert np.abs(err.mean(axis=0)).max() < 2e-5
    hidden = ~stream.visible
    assert hidden.mean() == pytest.approx(0.08, abs=0.01)
    assert np.isnan(stream.positions[hidden]).all() and np.array_equal(truth["visible"], stream.visible)
    # gaps come in runs: the mean run is ~0.1 s (12 frames), no single-frame holes
    edges = np.diff(np.vstack([np.zeros((1, hidden.shape[1]), bool), hidden, np.zeros((1, hidden.shape[1]), bool)]).astype(int), axis=0)
    starts, stops = np.argwhere(edges.T == 1), np.argwhere(edges.T == -1)
    runs = stops[:, 1] - starts[:, 1]
    assert runs.min() >= 2 and 6 < runs.mean() < 30


def test_spikes_and_swaps_listed_in_truth_are_in_the_data(objects, rng):
    stream, truth = simulate_sequence(objects["box"], 1200, RATE, rng, noise=0.0003, gap_fraction=0.03,
                                      spikes=4, swaps=2)
    assert len(truth["spikes"]) == 4 and len(truth["swaps"]) == 2
    labels = list(truth["labels"])
    err = np.linalg.norm(stream.positions - truth["markers"], axis=-1)  # (T, M) metres
    for label, frame in truth["spikes"]:
        m = labels.index(label)
        assert 0.018 < err[frame, m] < 0.052  # a 2-5 cm jump
    swapped = np.zeros_like(stream.visible)
    for a, b, start, stop in truth["swaps"]:
        ia, ib = labels.index(a), labels.index(b)
        assert 12 <= stop - start <= 60
        seen = stream.visible[start:stop, ia]
        got = stream.positions[start:stop, ia][seen]
        np.testing.assert_allclose(got, truth["markers"][start:stop, ib][seen], atol=0.003)
        swapped[start:stop, [ia, ib]] = True
    spiked = np.zeros_like(swapped)
    for label, frame in truth["spikes"]:
        spiked[frame, labels.index(label)] = True
    clean = stream.visible & ~swapped & ~spiked
    assert err[clean].max() < 0.003  # everything else is truth + 0.3 mm noise (< 10 sigma)


def test_same_seed_gives_the_same_capture_and_another_seed_does_not(objects):
    def run(seed):
        return simulate_sequence(objects["scissors"], 300, RATE, np.random.default_rng(seed), spikes=1, swaps=1)

    (s1, t1), (s2, t2), (s3, t3) = run(7), run(7), run(8)
    np.testing.assert_array_equal(s1.positions, s2.positions)
    np.testing.assert_array_equal(s1.visible, s2.visible)
    assert t1["spikes"] == t2["spikes"] and t1["swaps"] == t2["swaps"]
    assert np.array_equal(t1["arti"], t2["arti"]) and np.array_equal(t1["rot"], t2["rot"])
    assert not np.allclose(t1["trans"], t3["trans"]) and not np.array_equal(s1.visible, s3.visible)
    a, b = procedural_objects()["box"], procedural_objects()["box"]
    np.testing.assert_array_equal(a.object.marker_positions, b.object.marker_positions)


def test_real_trajectories_replay_through_an_articulated_object(objects, rng):
    sim = objects["laptop"]
    T = 50
    arti = np.linspace(0, 1.0, T)
    rot = np.tile([0.0, 0.0, 0.5], (T, 1)); trans = np.tile([0.1, 0.2, 0.3], (T, 1))
    _, truth = simulate_object_capture(sim.object, arti, rot, trans, 30.0, rng, noise=0.0, gap_fraction=0.0,
                                       axis_point=sim.axis_point, axis_direction=sim.axis_direction)
    _, ref = simulate_object_capture(sim, arti, rot, trans, 30.0, rng, noise=0.0, gap_fraction=0.0)
    np.testing.assert_allclose(truth["markers"], ref["markers"], atol=1e-12)
    assert truth["rate"] == 30.0


def test_bad_trajectories_are_reported(objects, rng):
    sim = objects["box"]
    with pytest.raises(ArticapError, match="rot and trans of shape"):
        simulate_object_capture(sim, np.zeros(10), np.zeros((9, 3)), np.zeros((10, 3)), RATE, rng)
    with pytest.raises(ArticapError, match="needs axis_point"):
        simulate_object_capture(sim.object, np.zeros(10), np.zeros((10, 3)), np.zeros((10, 3)), RATE, rng)
    with pytest.raises(ArticapError, match="articulation range"):
        articulation_profile(100, RATE, rng, [1.0, 0.5])


# -- the dataset on disk ---------------------------------------------------------------------------

def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


SMALL = dict(seconds=0.5, calib_seconds=1.0, rom_seconds=0.5, objects=("box",), truth_contact=False)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    from articap.pipelines.demo.dataset import write_dataset

    folder = tmp_path_factory.mktemp("synth") / "ds"
    written = write_dataset(folder, seed=3, **SMALL)
    return folder, written


def test_dataset_has_objects_subject_captures_truth_and_a_config_the_pipeline_reads(small_dataset):
    import json

    import trimesh

    from articap.pipelines.files.project import read_subject
    from articap.pipelines.runner.dataset import load_dataset

    folder, written = small_dataset
    ds = load_dataset(folder)
    assert [s.key for s in ds.sequences] == ["s01/box_use_01"]
    assert ds.objects["box"].calibration == folder / "captures/s01/box_calib.c3d"
    assert ds.subjects["s01"].calibration == folder / "captures/s01/rom_01.c3d"
    for rel in ("captures/s01/box_use_01.c3d", "truth/s01/box_use_01/sequence.json", "truth/objects/box_calib.npz",
                "subjects/s01/subject.json", "articap.toml"):
        assert rel in written and (folder / rel).is_file()
    sim = procedural_objects()["box"]
    spec = json.loads((folder / "objects/box/object.json").read_text())
    X = np.array([spec["markers"][lab]["position"] for lab in sim.object.marker_labels])
    np.testing.assert_array_equal(X, sim.object.marker_positions)
    for part, fname in spec["parts"].items():
        mesh = trimesh.load(folder / "objects/box" / fname, force="mesh", process=False)
        assert mesh.is_watertight
        np.testing.assert_allclose(mesh.bounds, sim.object.meshes[part].bounds, atol=1e-6)
    # one capture holds the object's and both hands' markers; the ROM capture the same hand labels
    from articap.capture import read_markers

    use = read_markers(folder / "captures/s01/box_use_01.c3d")
    rom = read_markers(folder / "captures/s01/rom_01.c3d")
    hands = set(read_subject(folder / "subjects/s01").markers)
    assert set(sim.object.marker_labels) | hands == set(use.labels) and set(rom.labels) == hands
    assert use.n_frames == 60 and use.rate == 120.0


def test_dataset_is_byte_identical_for_a_seed(small_dataset, tmp_path):
    from articap.pipelines.demo.dataset import write_dataset

    folder, _ = small_dataset
    again = tmp_path / "again"
    write_dataset(again, seed=3, **SMALL)
    a, b = _files(folder), _files(again)
    assert a.keys() == b.keys()
    differ = [k for k in a if a[k] != b[k]]
    assert not differ
    other = tmp_path / "other"
    write_dataset(other, seed=4, **SMALL)
    assert (other / "captures/s01/box_use_01.c3d").read_bytes() != a["captures/s01/box_use_01.c3d"]


def test_synth_command_writes_the_dataset_and_says_so(tmp_path, capsys):
    from articap.pipelines.cli import main

    rc = main(["synth", str(tmp_path / "ds"), "--seed", "1", "--seconds", "0.5", "--objects", "box",
               "--format", "mcap", "--no-truth-contact"])
    out = capsys.readouterr().out
    assert rc == 0 and "articap.toml" in out and "box_use_01.mcap" in out and "articap batch" in out
    assert (tmp_path / "ds" / "truth" / "objects" / "box_calib.npz").is_file()


def test_synth_command_rejects_an_unknown_object(tmp_path, capsys):
    from articap.pipelines.cli import main

    rc = main(["synth", str(tmp_path / "ds"), "--objects", "teapot"])
    assert rc == 2 and "teapot" in capsys.readouterr().err


def test_synth_command_refuses_captures_too_long_to_hold_in_memory(tmp_path, capsys):
    from articap.pipelines.cli import main

    rc = main(["synth", str(tmp_path / "ds"), "--seconds", "1e9", "--objects", "box"])
    err = capsys.readouterr().err
    assert rc == 2 and "frames per capture" in err and err.count("\n") == 1
    assert not (tmp_path / "ds").exists()


def test_synth_command_into_a_path_under_a_file_exits_2(tmp_path, capsys):
    from articap.pipelines.cli import main

    (tmp_path / "notes.txt").write_text("x")
    rc = main(["synth", str(tmp_path / "notes.txt" / "ds"), "--seconds", "0.5", "--objects", "box",
               "--no-truth-contact"])
    err = capsys.readouterr().err
    assert rc == 2 and "notes.txt is a file, not a folder" in err and err.count("\n") == 1


def test_real_arctic_motion_replays_through_markers_on_arctic_meshes(rng):
    import trimesh

    obj_dir = shared_data("arctic", "objects", "box")
    seq = np.load(shared_data("arctic", "sequences", "s1", "box_use_01.object.npy")).astype(np.float64)[:300]
    arti, rot, trans = seq[:, 0], seq[:, 1:4], seq[:, 4:7] / 1000.0  # ARCTIC translation is in mm
    top = trimesh.load(obj_dir / "top.obj", force="mesh", process=False)
    bottom = trimesh.load(obj_dir / "bottom.obj", force="mesh", process=False)
    p, d = np.zeros(3), np.array([0.0, 0.0, -1.0])
    obj = place_markers("box", bottom, top, 5, rng, axis_point=p, axis_direction=d, n_candidates=800)
    stream, truth = simulate_object_capture(obj, arti, rot, trans, 30.0, rng, axis_point=p, axis_direction=d,
                                            noise=0.0003, gap_fraction=0.05)
    # the posed top-part markers are where ARCTIC's own convention puts top-mesh points:
    # rotate about -z by the articulation in the canonical frame, then x_world = R x + t
    from scipy.spatial.transform import Rotation

    mov = obj.part_mask("moving")
    idx = np.arange(0, 300, 30)
    expect = np.stack([Rotation.from_rotvec(rot[i]).apply(
        Rotation.from_rotvec([0.0, 0.0, -arti[i]]).apply(obj.marker_positions[mov])) for i in idx]) + trans[idx, None]
    np.testing.assert_allclose(truth["markers"][idx][:, mov], expect, atol=1e-9)
    seen = stream.visible
    assert np.abs(stream.positions - truth["markers"])[seen].max() < 0.003
    assert np.ptp(truth["arti"]) > 0.2 and stream.rate == 30.0
