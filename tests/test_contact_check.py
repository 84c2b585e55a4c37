"""`articap contact SEQ --check N`: contact.npz recomputed on N frames with python-fcl, through the contact operation."""
import sys

import numpy as np
import pytest

from articap.pipelines.cli import main
from articap.pipelines.cli.contact import contact_folder
from articap.pipelines.demo.truth import write_truth_sequence
from articap.pipelines.files.contact_file import read_contact, write_contact
from articap.pipelines.files.sequence_folder import read_sequence
from articap.pipelines.operations.contact_check import check
from articap.sim.interaction import simulate_interaction
from articap.sim.objects import procedural_objects


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """A short seeded two-hand laptop interaction, solved-sequence folder with its contact.npz."""
    _, truth = simulate_interaction(procedural_objects()["laptop"], 40, 30.0, np.random.default_rng(5))
    folder = tmp_path_factory.mktemp("check") / "laptop_use_01"
    write_truth_sequence(folder, truth, contact=False)
    contact_folder(folder, threads=1)
    return folder


def test_fcl_agrees_with_contact_npz_to_a_micrometre(labelled, capsys):
    c = check(read_sequence(labelled), 3)
    assert len(c["frames"]) == 3
    assert c["max_diff_m"] <= 1e-6 and c["label_diffs"] == 0 and c["ring_diffs"] == 0 and c["ok"]
    # not a vacuous agreement: a frame where the hands hold the laptop has crossing triangles on both sides
    crossing = [v for x in c["frames"] for v in x["pairs"].values() if v["fcl_pairs"]]
    assert len(crossing) >= 2 and all(v["fcl_vertices"] == v["articap_vertices"] > 0 for v in crossing)
    assert main(["contact", str(labelled), "--check", "3"]) == 0
    out = capsys.readouterr().out
    assert out.count("  frame ") == 3 and "agree: max |distance difference|" in out


def test_a_changed_distance_or_label_is_reported(labelled, tmp_path, capsys):
    import shutil

    folder = tmp_path / "laptop_use_01"
    shutil.copytree(labelled, folder)
    z = read_contact(folder / "contact.npz")
    d = z["left_distance"]
    band = np.isfinite(d) & (np.abs(d) < 0.019)
    d[band] += 2e-6                                     # two micrometres off, in every frame
    z["moving_hand"][:, 0] = 3 - z["moving_hand"][:, 0].clip(0, 3)   # one object vertex's label changed
    write_contact(folder / "contact.npz", z)
    c = check(read_sequence(folder), 3)
    assert not c["ok"] and 1.9e-6 < c["max_diff_m"] < 2.1e-6 and c["label_diffs"] == 3
    assert main(["contact", str(folder), "--check", "3"]) == 1
    assert "DISAGREE" in capsys.readouterr().out


def test_without_python_fcl_one_line_names_the_extra(labelled, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "fcl", None)   # import fcl raises ImportError
    assert main(["contact", str(labelled), "--check", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "articap[fcl]" in err[0]


@pytest.mark.parametrize("args, words", [(["--check", "0"], "--check must be"),
                                         (["--check", "2", "--threshold-mm", "2"], "give no --threshold-mm")])
def test_bad_check_arguments(labelled, args, words, capsys):
    assert main(["contact", str(labelled), *args]) == 2
    assert words in capsys.readouterr().err


def test_check_without_contact_npz(tmp_path, capsys):
    _, truth = simulate_interaction(procedural_objects()["laptop"], 10, 30.0, np.random.default_rng(2))
    folder = tmp_path / "laptop_use_02"
    write_truth_sequence(folder, truth, contact=False)
    assert main(["contact", str(folder), "--check", "1"]) == 2
    assert "no contact file to check" in capsys.readouterr().err
