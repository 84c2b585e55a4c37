"""`articap contact SEQUENCE_DIR`: contact.npz and heatmaps from a solved sequence's fits, without refitting."""
import numpy as np
import pytest

from articap.pipelines.cli import main
from articap.pipelines.demo.truth import truth_tracks, write_truth_sequence
from articap.pipelines.files.contact_file import read_contact
from articap.sim.interaction import simulate_interaction
from articap.sim.objects import procedural_objects
from articap.solvers.contact import contact_sequence

KEYS = ("left_distance", "right_distance", "left_part", "right_part", "base_distance", "moving_distance",
        "base_hand", "moving_hand", "field_r2o", "field_l2o", "field_o2r", "field_o2l",
        "index_r2o", "index_l2o", "index_o2r", "index_o2l", "threshold_m", "penetration_cutoff_m",
        "max_distance_m", "frame_start", "frame_stop")


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """A simulated two-hand laptop interaction written as a solved-sequence folder (no contact.npz)."""
    stream, truth = simulate_interaction(procedural_objects()["laptop"], 40, 30.0, np.random.default_rng(5))
    folder = tmp_path_factory.mktemp("seq") / "laptop_use_01"
    write_truth_sequence(folder, truth, contact=False)
    return folder, truth


def test_writes_contact_npz_and_heatmaps_matching_the_solver(sequence, capsys):
    folder, truth = sequence
    assert main(["contact", str(folder)]) == 0
    assert "left hand:" in capsys.readouterr().out
    got = read_contact(folder / "contact.npz")
    assert set(KEYS) <= set(got)
    hands, parts = truth_tracks(truth)
    want = contact_sequence(hands, parts)
    T, V = hands["left"].vertices.shape[:2]
    assert got["left_distance"].shape == (T, V) and got["left_distance"].dtype == np.float32
    assert got["base_hand"].shape == (T, len(parts["base"].mesh.vertices))
    assert got["field_o2r"].shape == (T, sum(len(p.mesh.vertices) for p in parts.values()))
    for k in ("left_part", "right_part", "base_hand", "moving_hand"):
        assert np.array_equal(got[k], want[k]), k
    assert (got["left_part"] > 0).sum() > 50 and (got["base_hand"] > 0).any()   # the hands do hold it
    assert got["frame_start"] == truth["first_frame"] and got["frame_stop"] == truth["first_frame"] + T
    for name in ("contact_hands.png", "contact_object.png"):
        assert (folder / name).stat().st_size > 10_000
    assert not list(folder.glob("*.tmp*"))


def test_frames_and_threshold(sequence, tmp_path):
    """A part of the frames is written beside contact.npz: the whole sequence's labels are never dropped."""
    folder, truth = sequence
    f0 = int(truth["first_frame"])
    whole = (folder / "contact.npz").read_bytes() if (folder / "contact.npz").is_file() else None
    assert main(["contact", str(folder), "--frames", f"{f0 + 10}:{f0 + 30}", "--threshold-mm", "6"]) == 0
    part = folder / f"contact_{f0 + 10}-{f0 + 29}.npz"
    assert (folder / f"contact_hands_{f0 + 10}-{f0 + 29}.png").is_file()
    if whole is not None:
        assert (folder / "contact.npz").read_bytes() == whole
    z = read_contact(part)
    assert z["left_part"].shape[0] == 20 and int(z["frame_start"]) == f0 + 10
    assert float(z["threshold_m"]) == pytest.approx(0.006)
    wide = (z["left_part"] > 0).sum()
    assert main(["contact", str(folder), "--frames", f"{f0 + 10}:{f0 + 30}"]) == 0
    z = read_contact(part)
    assert (z["left_part"] > 0).sum() < wide   # a 6 mm gap counts more vertices than a 3 mm one


@pytest.mark.parametrize("args, words", [(["--frames", "5:2"], "--frames"), (["--frames", "x"], "--frames"),
                                         (["--threshold-mm", "0"], "--threshold-mm"), (["--threads", "0"], "--threads")])
def test_bad_options_are_one_line_errors(sequence, capsys, args, words):
    folder, _ = sequence
    assert main(["contact", str(folder), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err


def test_a_sequence_without_hands_says_so(sequence, tmp_path, capsys):
    import shutil

    folder, _ = sequence
    copy = tmp_path / "object_only"
    shutil.copytree(folder, copy, ignore=shutil.ignore_patterns("contact*"))
    (copy / "hands.npz").unlink()
    assert main(["contact", str(copy)]) == 2
    err = capsys.readouterr().err
    assert "hands" in err and "articap hands" in err
    assert not (copy / "contact.npz").exists()


def test_not_a_sequence_folder(tmp_path, capsys):
    assert main(["contact", str(tmp_path)]) == 2
    assert "sequence.json" in capsys.readouterr().err
