"""The body through the pipeline: `articap synth --body`, body stage I in prepare_subject, the body stage and
body.npz, `articap evaluate`'s body errors against the truth, the report's per-marker residuals, refusals."""
import json

import numpy as np
import pytest

from articap.errors import ArticapError, LayoutError
from articap.pipelines.files.body_file import BODY_KEYS, read_body
from articap.pipelines.files.project import read_subject
from articap.pipelines.runner.dataset import load_dataset
from articap.pipelines.runner.prepare import prepare_object, prepare_subject
from articap.pipelines.runner.sequence import run_sequence

KEY = "s01/box_use_01"


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    from articap.pipelines.demo.dataset import write_dataset

    folder = tmp_path_factory.mktemp("body") / "ds"
    write_dataset(folder, seed=3, seconds=1.0, calib_seconds=4.0, rom_seconds=3.0, objects=("box",),
                  truth_contact=False, body=True)
    ds = load_dataset(folder)
    assert prepare_object(ds, "box")["status"] == "done"
    row = prepare_subject(ds, "s01")
    assert row["status"] == "done" and "body stage I on rom_01" in row["reason"], row
    row = run_sequence(load_dataset(folder), KEY)
    assert row["status"] == "done", row
    return folder


def test_body_stage_writes_body_npz_that_scores_within_6_mm_of_the_truth(solved):
    """The open body seated, reaching with the simulated hands, Plug-in Gait markers, its wrists and fingers
    coupled to the fitted hands: MPJPE 4.9 mm (root-relative over 64 joints, 40 of them the hands' whose fits
    are 2-3 mm off), mean vertex error 3.5 mm, body marker RMS 1.2 mm."""
    from articap.pipelines.operations.evaluate import evaluate, format_report

    out = solved / "out" / KEY
    body = read_body(out)
    assert set(BODY_KEYS) <= set(body)
    assert body["body_valid"].all() and str(body["body_model"]) == "open-body"
    assert len(body["body_joint_names"]) + 10 == body["body_joints"].shape[1]   # the open body's 10 fingertips
    rms = np.sqrt(np.nanmean(np.sum(body["body_residual"] ** 2, axis=-1)))
    assert rms <= 0.0015                                                        # metres: body markers
    report = evaluate(solved / "out", solved / "truth")
    b = report["body"][KEY]
    assert b["frames"] == 120 and b["mpjpe_mm"] <= 6.0 and b["vertex_mm"] <= 5.0
    assert f"{KEY}: body MPJPE" in format_report(report)


def test_the_fitted_body_holds_the_fitted_hands_by_their_wrists(solved):
    from articap.pipelines.files.npz import read_npz

    body = read_body(solved / "out" / KEY)
    hands = read_npz(solved / "out" / KEY / "hands.npz", None)
    names = list(body["body_joint_names"])
    for side in ("left", "right"):
        d = np.linalg.norm(body["body_joints"][:, names.index(f"{side}_wrist")] - hands[f"{side}_joints"][:, 0], axis=-1)
        assert np.median(d) <= 0.010   # metres: the two hand models' palms agree to ~7 mm (articap.sim.reach)


def test_body_stage_one_is_stored_in_subject_json(solved):
    sub = read_subject(solved / "subjects" / "s01")
    assert sub.body.has_fit(sub.body.fit_model) and len(sub.body.shape) == 10
    assert set(sub.body.offsets) == set(sub.body.markers)
    # a second prepare finds it stored
    assert "body" not in prepare_subject(load_dataset(solved), "s01")["reason"]


def test_report_lists_the_residual_of_every_body_marker(solved):
    html = (solved / "out" / KEY / "report.html").read_text()
    assert 'id="residual-body"' in html and "residual per body marker (39" in html


def test_a_sequence_whose_subject_has_no_body_skips_the_stage_in_one_line(solved, tmp_path):
    import shutil

    folder = tmp_path / "ds"
    shutil.copytree(solved, folder)
    f = folder / "subjects" / "s01" / "subject.json"
    spec = json.loads(f.read_text())
    del spec["body"]
    f.write_text(json.dumps(spec))
    run_sequence(load_dataset(folder), KEY)
    m = json.loads((folder / "out" / KEY / "manifest.json").read_text())
    assert m["stages"]["body"]["stats"] == {"body": "subject.json has no body markers"}
    assert not (folder / "out" / KEY / "body.npz").exists()


def test_a_bad_body_entry_is_one_line_naming_subject_json(tmp_path):
    f = tmp_path / "subject.json"
    f.write_text(json.dumps({"model": "open", "markers": {}, "body": {"markers": {"C7": {"vertex": -3}}}}))
    with pytest.raises(LayoutError, match=r"subject.json: body marker C7 needs a vertex id"):
        read_subject(tmp_path, hands_optional=True)
    f.write_text(json.dumps({"model": "open", "markers": {}, "body": {"markers": {"C7": {"vertex": 3}}, "modle": 1}}))
    with pytest.raises(LayoutError, match="body has unknown key 'modle'"):
        read_subject(tmp_path, hands_optional=True)


def test_a_damaged_body_npz_is_the_folder_s_one_message(tmp_path):
    (tmp_path / "body.npz").write_bytes(b"not a zip")
    with pytest.raises(ArticapError, match=r"body.npz: cannot read"):
        read_body(tmp_path)
    np.savez(tmp_path / "body.npz", body_pose=np.zeros((2, 3)))
    with pytest.raises(ArticapError, match=r"body.npz: lacks \['body_trans'"):
        read_body(tmp_path)


def test_report_flags_invalid_and_badly_fitted_body_frames_and_draws_the_residuals(tmp_path):
    from test_body_exports import _body_folder

    from articap.pipelines.files.body_file import save_body
    from articap.pipelines.outputs.report_page import report_html

    _body_folder(tmp_path, T=12)                       # frame 4 (row 3) invalid
    body = read_body(tmp_path)
    rng = np.random.default_rng(1)
    M = len(body["body_labels"])
    residual = rng.normal(scale=0.0005, size=(12, M, 3))
    residual[:, 2] *= 8                                # one marker far worse than the others
    err = np.linalg.norm(residual, axis=-1).mean(1)
    err[8] = 0.02                                      # row 8 (frame 9): a limb lost
    save_body(tmp_path, {**body, "body_residual": residual, "body_fitting_err": err})
    html = report_html(tmp_path)
    assert '<span class="bad" id="invalid-count-body">1</span>: <span id="invalid-body">4</span>' in html
    assert '<span class="bad" id="suspect-count-body">1</span>: <span id="suspect-body">9</span>' in html
    worst = str(body["body_labels"][2])
    assert html.index(f"<td>{worst}</td>") < min(html.index(f"<td>{lab}</td>") for lab in body["body_labels"]
                                                 if str(lab) != worst)
    section = html[html.index("<h2>Body</h2>"):html.index("<h2>Over time</h2>")]
    assert section.count("data:image/png;base64") == 1


def test_the_body_is_a_sequence_estimate_by_default_and_per_frame_as_a_setting(solved, tmp_path):
    """body_sequence (default true) in the body stage's settings; false reruns the body stage alone, per frame,
    whose joint acceleration error against the truth is the higher (1 s coupled to the fitted hands)."""
    import shutil

    from articap.solvers.arctic_metrics import acc_error

    m = json.loads((solved / "out" / KEY / "manifest.json").read_text())
    assert m["stages"]["body"]["settings"] == {"body_sequence": True} and m["stages"]["body"]["stats"]["sequence"]
    folder = tmp_path / "ds"
    shutil.copytree(solved, folder)
    row = run_sequence(load_dataset(folder).with_settings({"body_sequence": False}), KEY)
    assert row["stages"]["body"] == "ran" and row["stages"]["hands"] != "ran"
    m = json.loads((folder / "out" / KEY / "manifest.json").read_text())
    assert m["stages"]["body"]["settings"] == {"body_sequence": False} and not m["stages"]["body"]["stats"]["sequence"]
    truth = read_body(solved / "truth" / KEY)["body_joints"]
    rel_t = truth - truth[:, :1]
    acc = {}
    for name, f in (("sequence", solved), ("per frame", folder)):
        b = read_body(f / "out" / KEY)
        j = b["body_joints"] - b["body_joints"][:, :1]
        acc[name] = np.nanmean(acc_error(j, rel_t, 120.0, b["body_valid"]))
    assert acc["sequence"] <= acc["per frame"] / 2          # m/s^2
