"""The QA report and the batch index: numbers and invalid ranges in the page match the folder's files, the
page is self-contained, renders non-blank in headless Chromium, and says what is missing in partial folders."""
import json
import re
import shutil
import subprocess

import numpy as np
import pytest
from solved_folder import FIRST_FRAME, LEFT_INVALID, OBJECT_INVALID, solved_folder

from articap.pipelines.files.contact_file import read_contact
from articap.pipelines.outputs.index_page import write_index
from articap.pipelines.outputs.report_page import FINGER_ROWS, finger_groups, frame_ranges, write_report
from articap.solvers.hand_models import load_hand_model

FRAMES = 240


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return solved_folder(tmp_path_factory.mktemp("seq"), frames=FRAMES)


@pytest.fixture(scope="module")
def page(folder):
    return write_report(folder).read_text()


def cell(page, cell_id):
    m = re.search(rf'id="{re.escape(cell_id)}">([^<]*)<', page)
    assert m, f"no element #{cell_id}"
    return m.group(1)


def ranges(slices):
    return ", ".join(f"{FIRST_FRAME + s.start}" if s.stop - s.start == 1 else
                     f"{FIRST_FRAME + s.start}-{FIRST_FRAME + s.stop - 1}" for s in slices)


def test_invalid_ranges_are_the_capture_frame_numbers_of_the_npz_files(folder, page):
    assert cell(page, "invalid-object") == ranges(OBJECT_INVALID) == "1040-1059, 1200"
    assert cell(page, "invalid-left") == ranges(LEFT_INVALID)
    assert cell(page, "invalid-right") == "none"
    with np.load(folder / "object.npz") as z:
        assert int(cell(page, "invalid-count-object")) == int((~z["valid"]).sum()) == 21
        res = z["residual_mm"][z["valid"]]
        assert cell(page, "residual-object").startswith(f"median {np.median(res):.2f}, 95% {np.percentile(res, 95):.2f}")
    with np.load(folder / "hands.npz") as z:
        assert int(cell(page, "invalid-count-left")) == int((~z["left_valid"]).sum()) == 30
        err = 1e3 * z["right_fitting_err"]
        assert cell(page, "residual-right").endswith(f"max {err.max():.2f}")


def test_marker_gap_contact_and_stage_numbers_match_the_files(folder, page):
    counts = json.loads((folder / "clean.json").read_text())["counts"]
    assert int(cell(page, "gaps-filled")) == counts["gaps_filled"]
    assert int(cell(page, "gaps-left")) == counts["gaps"] - counts["gaps_filled"]
    assert int(cell(page, "samples-missing")) == counts["samples_missing"]
    with np.load(folder / "markers.npz") as z:
        assert int(cell(page, "markers")) == len(z["labels"])
    assert int(cell(page, "frames")) == FRAMES
    z = read_contact(folder / "contact.npz")
    touching = (z["left_part"] > 0).any(axis=1) & np.isfinite(z["left_distance"][:, 0])
    assert int(cell(page, "contact-left")) == int(touching.sum()) > 0
    stages = json.loads((folder / "manifest.json").read_text())["stages"]
    assert cell(page, "stage-hands") == f"{stages['hands']['seconds']:.2f}"
    assert 'id="missing"' not in page


def test_the_page_is_self_contained(page):
    assert not re.search(r"(src|href)=\"(?!data:)", page)        # no file or URL outside the page
    assert "http://" not in page and "https://" not in page
    assert len(re.findall(r'<img [^>]*src="data:image/png;base64,', page)) == 4   # plots, 2 heatmaps, stills


def screenshot(html_file, png, size=(1200, 2400)):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("headless Chromium absent (Debian's `chromium` package; .ci/run installs it)")
    subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--screenshot={png}", f"--window-size={size[0]},{size[1]}", html_file.resolve().as_uri()],
                   capture_output=True, timeout=120, check=True)
    from PIL import Image

    return np.asarray(Image.open(png).convert("L"), dtype=np.float64)


def test_report_renders_in_headless_chromium_and_is_not_blank(folder, page, tmp_path):
    img = screenshot(folder / "report.html", tmp_path / "shot.png")
    assert img.shape == (2400, 1200)
    ink = img < 250                                      # not white
    assert ink.mean() > 0.08 and img.std() > 20          # measured: 16.8% not white, std 38
    # ink all the way down: the images are drawn, not only the table at the top (measured 20.8%)
    assert ink[1600:].mean() > 0.08


def test_index_links_every_report_with_its_status_and_renders(folder, tmp_path):
    out = tmp_path / "out"
    (out / "s01").mkdir(parents=True)
    shutil.copy(folder / "report.html", out / "s01" / "report.html")
    rows = [{"sequence": "s01/box_use_01", "status": "done", "reason": "", "report": "s01/report.html", "seconds": 12.5},
            {"sequence": "s01/box_use_02", "status": "up to date", "reason": "", "report": "s01/report.html",
             "seconds": 0.2},
            {"sequence": "s02/mixer_use_01", "status": "failed", "report": None, "seconds": 0.1,
             "reason": "captures/s02/mixer_use_01.c3d: not a C3D file <bad header>"}]
    path = write_index(out, rows)
    text = path.read_text()
    assert path == out / "index.html"
    assert text.count('href="s01/report.html"') == 2 and "mixer_use_01</td>" in text
    assert "&lt;bad header&gt;" in text and cell(text, "summary") == "1 done, 1 up to date, 1 failed"
    img = screenshot(path, tmp_path / "index.png", (900, 400))
    assert (img < 250).mean() > 0.02 and img.std() > 15


def test_a_failed_row_does_not_link_a_stale_or_missing_report(folder, page, tmp_path):
    """A failed sequence's report.html is from an earlier run: linked only as that, beside the reason; a
    report that is not there is not linked at all."""
    out = tmp_path / "out"
    (out / "s01" / "box_use_01").mkdir(parents=True)
    shutil.copy(folder / "report.html", out / "s01" / "box_use_01" / "report.html")
    rows = [{"sequence": "s01/box_use_01", "status": "failed", "reason": "captures/s01/box_use_01.c3d: truncated",
             "report": "s01/box_use_01/report.html", "seconds": 0.3},
            {"sequence": "s01/box_use_02", "status": "failed", "reason": "object box: no calib",
             "report": "s01/box_use_02/report.html", "seconds": 0.0},
            {"sequence": "s01/box_use_03", "status": "done", "reason": "ran report",
             "report": "s01/box_use_03/report.html", "seconds": 1.0}]
    text = write_index(out, rows).read_text()
    row = {r["sequence"]: line for r in rows for line in text.splitlines() if f">{r['sequence']}<" in line}
    assert '<td>s01/box_use_01</td>' in row["s01/box_use_01"]                       # the name links nothing
    assert 'truncated <a class="earlier" href="s01/box_use_01/report.html">(report of an earlier run)</a>' \
        in row["s01/box_use_01"]
    assert "href" not in row["s01/box_use_02"] and "href" not in row["s01/box_use_03"]   # missing: no link


def test_partial_folders_say_what_is_missing(folder, tmp_path):
    def variant(name, remove):
        d = tmp_path / name
        shutil.copytree(folder, d, ignore=shutil.ignore_patterns("report.html"))
        for f in remove:
            (d / f).unlink()
        return write_report(d).read_text()
    heat = ["contact_hands.png", "contact_object.png"]
    obj_only = variant("object_only", ["hands.npz", "contact.npz", "manifest.json", *heat])
    assert "hands.npz absent" in obj_only and "manifest.json absent" in obj_only and "contact.npz absent" in obj_only
    assert cell(obj_only, "invalid-object") == "1040-1059, 1200" and 'id="invalid-left"' not in obj_only
    hands_only = variant("hands_only", ["object.npz", "markers.npz", "clean.json"])
    assert "object.npz absent" in hands_only and "markers.npz absent" in hands_only
    assert cell(hands_only, "invalid-left") == ranges(LEFT_INVALID)
    bare = variant("bare", ["object.npz", "hands.npz", "contact.npz", "markers.npz", "clean.json", "manifest.json", *heat])
    assert "Nothing to plot" in bare and "No still" in bare
    damaged = tmp_path / "damaged"
    shutil.copytree(folder, damaged)
    (damaged / "hands.npz").write_bytes(b"not an npz")
    text = write_report(damaged).read_text()
    assert "unusable" in text and "hands.npz" in text and cell(text, "invalid-object") == "1040-1059, 1200"


def test_an_imported_sequence_says_it_has_no_markers_not_no_valid_frame(folder, tmp_path):
    """import-arctic's folder has poses but no markers (residual_mm all NaN): the residual row says so; a folder
    whose frames are all invalid still says 'no valid frame'."""
    from articap.capture.formats.arctic import arctic_rows
    from articap.pipelines.cli import main
    from articap.pipelines.files.sequence_folder import load_object_track, read_sequence
    from articap.pipelines.outputs.report_page import NO_MARKERS

    track = load_object_track(read_sequence(folder))
    np.save(tmp_path / "box_use_01.object.npy", arctic_rows(track, track.calib))
    out = tmp_path / "imported"
    assert main(["import-arctic", str(tmp_path / "box_use_01.object.npy"), "--object", str(folder / "object"),
                 "--out", str(out)]) == 0
    page = write_report(out).read_text()
    assert cell(page, "invalid-count-object") == "21"
    assert cell(page, "residual-object") == NO_MARKERS
    assert "object marker residual (red" not in page          # no empty residual plot either
    with np.load(out / "object.npz") as z:
        arrays = dict(z)
    arrays["valid"][:] = False
    with open(out / "object.npz", "wb") as fh:
        np.savez(fh, **arrays)
    assert cell(write_report(out).read_text(), "residual-object") == "no valid frame"


def test_frame_ranges_are_inclusive_capture_frame_numbers():
    bad = np.zeros(20, bool)
    bad[[0, 5, 6, 7, 19]] = True
    assert frame_ranges(bad, 100) == "100, 105-107, 119"
    assert frame_ranges(np.zeros(5, bool), 0) == "none"
    assert frame_ranges(np.arange(40) % 2 == 0, 0, limit=3) == "0, 2, 4 (+17 more runs)"


def test_finger_groups_follow_the_dominant_joint():
    model = load_hand_model("open", "right", flat_hand_mean=False)
    groups = finger_groups(model)
    assert set(groups) == set(range(len(FINGER_ROWS)))            # every finger and the palm has vertices
    tip = model.tip_vertices                                       # thumb, index, middle, ring, pinky
    assert [FINGER_ROWS[g] for g in groups[tip]] == ["thumb", "index", "middle", "ring", "pinky"]


def test_a_sequence_estimate_shows_one_marker_per_frame_against_the_sequence(folder, tmp_path):
    """object.npz with the per-frame solve the sequence estimate started from (here the solution moved 0.5 mm
    along x) and bridged frames: the report plots the marker's distance and says which frames were bridged."""
    from articap.pipelines.outputs.report_page import _Inputs, marker_comparison

    d = tmp_path / "seq"
    shutil.copytree(folder, d, ignore=shutil.ignore_patterns("report.html"))
    with np.load(d / "object.npz") as z:
        arrays = dict(z)
    per = np.column_stack([arrays["arti"], arrays["rot"], arrays["trans"] + [0.0005, 0.0, 0.0]])
    bridged = np.zeros(len(arrays["valid"]), bool)
    bridged[40:60] = True                                                     # the folder's invalid rows 40-59
    arrays.update(per_frame=per, bridged=bridged, uncertainty_mm=np.where(bridged, 0.4, np.nan))
    np.savez(d / "object.npz", **arrays)
    label, rows, dist, observed = marker_comparison(_Inputs(d))
    ok = np.isfinite(dist)
    assert ok.sum() > 0.8 * len(rows) and len(rows) == 240                   # 2 s at the folder's 120 Hz
    np.testing.assert_allclose(dist[ok], 0.5, atol=1e-6)                      # mm
    text = write_report(d).read_text()
    assert f'alt="marker {label}: distance from the sequence estimate, per-frame RMS 0.50 mm' in text
    assert cell(text, "bridged-object") == "1040-1059" and cell(text, "invalid-object") == "1200"
    assert marker_comparison(_Inputs(folder)) is None                         # a per-frame folder: no panel


def test_bridged_hand_frames_are_counted_and_not_invalid(folder, tmp_path):
    """hands.npz with <side>_bridged (the hand sequence estimate's): the report lists them with their uncertainty
    and counts them out of the hand's invalid frames, as the object's."""
    d = tmp_path / "seq"
    shutil.copytree(folder, d, ignore=shutil.ignore_patterns("report.html"))
    with np.load(d / "hands.npz") as z:
        arrays = dict(z)
    bad = np.flatnonzero(~arrays["left_valid"].astype(bool))
    bridged = np.zeros(len(arrays["left_valid"]), bool)
    bridged[bad[:10]] = True
    arrays.update(left_bridged=bridged, left_uncertainty_mm=np.where(bridged, 1.5, np.nan))
    np.savez(d / "hands.npz", **arrays)
    text = write_report(d).read_text()
    assert int(cell(text, "bridged-count-left")) == 10 and int(cell(text, "invalid-count-left")) == len(bad) - 10
    assert "uncertainty up to 1.50 mm" in text and "bridged-count-right" not in text
