"""Named body layouts on the open body (solvers/body_landmarks): each placement checked against its landmark,
the shipped files against the rules, subject.json's "layout", and the static-frame bootstrap; the real capture
Vicon.c3d fitted with the shipped layout of its subject."""
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from articap.capture.layout import layout_from_dict
from articap.errors import LayoutError
from articap.solvers.body_landmarks import DATA, LAYOUT_NAMES, build_layouts, layout_json, open_layout
from articap.solvers.body_layout import SMPLX_GRAB, SMPLX_PLUGIN_GAIT
from articap.solvers.lbs import vertex_normals

VICON = Path(__file__).resolve().parents[2] / "shared" / "data" / "c3d" / "Vicon.c3d"
if not VICON.is_file():
    VICON = Path("/work/shared/data/c3d/Vicon.c3d")


@pytest.fixture(scope="module")
def body():
    from articap.solvers.open_body import JOINT_NAMES, open_body

    m = open_body()
    J = dict(zip(JOINT_NAMES, m.J_regressor @ m.v_template))
    return m, J, build_layouts(m)


def _pos(m, lay, lab):
    return m.v_template[lay[lab]["vertex"]]


def test_the_shipped_files_are_what_the_rules_give_and_load_as_layouts(body):
    m, _, built = body
    for name, lay in built.items():
        assert open_layout(name) == lay, name
        spec = json.loads((DATA / f"{name}.json").read_text())
        assert spec == layout_json(name, lay)
        parsed = layout_from_dict(spec)
        assert parsed.labels == tuple(lay) and parsed.entities() == ("body",)
        assert all(spec["markers"][k]["landmark"] for k in lay)          # every marker says where it is
    assert set(built["plugin-gait"]) == set(SMPLX_PLUGIN_GAIT) and set(built["grab"]) == set(SMPLX_GRAB)
    assert set(open_layout("daphnee-vicon")) == set(built["daphnee"])
    with pytest.raises(LayoutError, match="body layout 'pig': the open body's shipped layouts are plugin-gait"):
        open_layout("pig")
    assert LAYOUT_NAMES[0] == "plugin-gait"


def test_left_and_right_markers_are_mirror_images_within_5_mm(body):
    m, _, built = body
    for lay in (built["plugin-gait"], built["grab"]):
        for lab in lay:
            if lab[0] == "L" and "R" + lab[1:] in lay and lab[1:] not in ("UPA", "FRM"):   # those two: asymmetric
                a, b = _pos(m, lay, lab), _pos(m, lay, "R" + lab[1:])
                assert np.linalg.norm(a * [-1, 1, 1] - b) < 0.005, lab
                assert a[0] > 0.0 > b[0], lab                         # the body's left is +X


def test_placements_sit_at_their_landmarks(body):
    m, J, built = body
    pig = built["plugin-gait"]
    p = lambda lab: _pos(m, pig, lab)
    for P, side in (("L", "left"), ("R", "right")):
        assert np.linalg.norm(p(f"{P}KNE") - J[f"{side}_knee"]) < 0.07          # the epicondyle by the knee joint
        assert abs(p(f"{P}KNE")[0]) > abs(J[f"{side}_knee"][0])                 # ... on its lateral side
        assert np.linalg.norm(p(f"{P}ANK") - J[f"{side}_ankle"]) < 0.06
        wa, wb, w = p(f"{P}WRA"), p(f"{P}WRB"), J[f"{side}_wrist"]
        assert np.linalg.norm(0.5 * (wa + wb) - w) < 0.012                      # the two styloids straddle the wrist
        assert 0.03 < np.linalg.norm(wa - wb) < 0.07                            # a wrist's breadth apart
        assert (wa - w) @ (J[f"{side}_thumb1"] - J[f"{side}_pinky1"]) > 0       # A on the thumb's side
        assert p(f"{P}HEE")[1] > J[f"{side}_ankle"][1] > p(f"{P}TOE")[1]        # heel behind, toe ahead
        assert p(f"{P}ASI")[1] < J["pelvis"][1] < p(f"{P}PSI")[1]               # ASIS in front, PSIS behind
        assert p(f"{P}FHD")[1] < p(f"{P}BHD")[1] and abs(p(f"{P}FHD")[2] - p(f"{P}BHD")[2]) < 0.02
    assert 0.20 < p("LASI")[0] - p("RASI")[0] < 0.30                             # inter-ASIS breadth, adult
    assert 0.07 < p("LPSI")[0] - p("RPSI")[0] < 0.14
    assert p("C7")[2] > p("T10")[2] > p("LPSI")[2] and p("C7")[1] > 0 and p("T10")[1] > 0
    assert p("CLAV")[2] > p("STRN")[2] and p("CLAV")[1] < 0 and p("STRN")[1] < 0
    assert abs(p("C7")[0]) < 1e-9 and abs(p("T10")[0]) < 1e-9 and abs(p("STRN")[0]) < 1e-9
    assert p("LSHO")[2] > J["left_shoulder"][2] and p("RBAK")[1] > 0 > p("RBAK")[0]
    d = build_layouts(m)["daphnee"]
    q = lambda lab: _pos(m, d, lab)
    assert q("T1")[2] > q("T10")[2] and q("SCAP_SA")[2] > q("SCAP_IA")[2]
    assert q("CLAV_SC")[0] > q("CLAVm")[0] > q("CLAVl")[0] > q("ACRO_tip")[0]   # medial to lateral on the right
    assert q("EPICl")[0] < q("EPICm")[0] and q("INDEX")[0] > q("LASTC")[0] - 0.05


def test_every_marker_is_on_the_skin_and_its_offset_outward(body):
    from scipy.spatial import cKDTree

    m, _, built = body
    n = vertex_normals(m.v_template, m.faces)
    tree = cKDTree(m.v_template)
    for name, lay in {**built, "daphnee-vicon": open_layout("daphnee-vicon")}.items():
        v = np.array([e["vertex"] for e in lay.values()])
        off = np.array([e["offset"] for e in lay.values()])
        assert np.all((off > 0.005) & (off < 0.015)), name                     # 9.5 mm: a lab's 14 mm markers
        marker = m.v_template[v] + off[:, None] * n[v]
        d, _ = tree.query(marker)
        assert np.all(d <= 0.02) and np.all(d >= 0.6 * off), name               # off the skin, not inside it


def test_subject_json_names_a_shipped_layout(tmp_path):
    from articap.pipelines.files.project import read_subject

    f = tmp_path / "subject.json"
    f.write_text(json.dumps({"model": "open", "markers": {}, "body": {"model": "open", "layout": "plugin-gait",
                                                                      "markers": {"EXTRA": {"vertex": 5, "offset": 0.01}}}}))
    sub = read_subject(tmp_path, hands_optional=True)
    assert set(sub.body.markers) == set(SMPLX_PLUGIN_GAIT) | {"EXTRA"}
    assert sub.body.markers["C7"] == open_layout("plugin-gait")["C7"]
    f.write_text(json.dumps({"model": "open", "markers": {}, "body": {"layout": "vicon-pig"}}))
    with pytest.raises(LayoutError, match=r"subject.json: body layout 'vicon-pig': the open body's shipped"):
        read_subject(tmp_path, hands_optional=True)


def test_the_bootstrap_places_a_marker_at_its_true_vertex():
    """stand-in body, a reach-and-hold capture: the markers of one arm taken as unknown come back on or next
    to their true vertices (the stand-in's vertices are ~2 cm apart)."""
    from articap.sim.bodies import reach_hold_motion, simulate_body
    from articap.sim.stand_in_body import stand_in_body, stand_in_layout
    from articap.solvers.body_bootstrap import bootstrap_layout

    model = stand_in_body()
    layout = stand_in_layout(model)
    rng = np.random.default_rng(4)
    pose, trans = reach_hold_motion(model, 120, 120.0, rng)
    stream, _ = simulate_body(model, layout, pose, np.zeros(model.n_shape), trans, 120.0, rng, noise=0.0005,
                              offset_jitter=0.0, gap_fraction=0.0)
    unknown = [k for k in layout if k.startswith("left_elbow")]
    assert unknown
    known = {k: v for k, v in layout.items() if k not in unknown}
    new, dist = bootstrap_layout(model, stream, known, unknown, offset=layout[unknown[0]]["offset"])
    for k in unknown:
        err = np.linalg.norm(model.v_template[new[k]["vertex"]] - model.v_template[layout[k]["vertex"]])
        assert err < 0.005 and dist[k] < 0.008, (k, err, dist[k])   # the vertex; the arm fitted without them
    with pytest.raises(LayoutError, match="unknown marker NOPE is not in the capture"):
        bootstrap_layout(model, stream, known, ["NOPE"])
    with pytest.raises(LayoutError, match=f"marker {unknown[0]} is both known and unknown"):
        bootstrap_layout(model, stream, layout, unknown[:1])


#: mm, each marker's median residual on Vicon.c3d, every frame, with the default stage I (README's table)
VICON_MEDIAN_MM = {
    "ARMm": 14.5, "ARMp_do": 12.3, "ARMp_up": 9.5, "INDEX": 8.6, "ACRO_tip": 6.5, "ARMl": 6.3, "LARMm": 5.3,
    "EPICl": 5.1, "LARMl": 5.0, "LARM_elb": 4.1, "EPICm": 4.0, "DELT": 3.7, "T1": 3.5, "STYLr": 3.4, "T10": 3.3,
    "MEDH": 3.1, "SCAP_IA": 3.1, "CLAVm": 3.0, "SCAPl": 2.8, "CLAV_ant": 2.7, "WRIST": 2.7, "SCAP_AA": 2.6,
    "LARM_ant": 2.5, "SCAP_RS": 2.3, "SCAP_CP": 2.3, "SCAPm": 2.1, "STYLr_up": 2.0, "LATH": 2.0, "XIPH": 1.9,
    "STYLu": 1.9, "CLAV_AC": 1.7, "CLAV_SC": 1.5, "CLAV_post": 1.5, "LASTC": 1.5, "STERr": 1.4, "SCAP_SA": 1.3,
    "STER": 1.3, "CLAVl": 1.2, "STERl": 0.7, "PSISl": 0.6, "ASISr": 0.5, "ASISl": 0.5, "PSISr": 0.5,}


@pytest.mark.skipif(not VICON.is_file(), reason=f"the real capture {VICON} is not on this machine")
def test_vicon_c3d_every_frame_fits_the_shipped_layout_of_its_subject_within_8_mm():
    """Daphnee's upper body and right arm, all 580 frames of Vicon.c3d (100 Hz), the shipped bootstrapped
    layout, the default stage I (its shape prior 2 mm per coefficient): the median over the markers of each
    marker's median residual is 2.55 mm (goal <= 8 mm), every marker within half as much again (+1 mm) of
    its figure in VICON_MEDIAN_MM; the upper-arm markers, sliding over the humerus, are the worst."""
    from articap.capture.formats.c3d import read_c3d
    from articap.pipelines.operations.body import body_labelled
    from articap.solvers.body_bootstrap import per_marker_median
    from articap.solvers.body_fit import fit_body
    from articap.solvers.open_body import open_body

    lay = open_layout("daphnee-vicon")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the file's own quirks (read_c3d says them; tests/test_c3d.py checks)
        s = body_labelled(read_c3d(VICON), lay)
    fit, brig, _ = fit_body(open_body(), lay, s)
    med = {k: v * 1e3 for k, v in per_marker_median(fit).items()}
    assert fit.valid.all() and len(fit.valid) == 580 and set(med) == set(VICON_MEDIAN_MM)
    assert np.median(list(med.values())) <= 3.5
    bad = {k: round(v, 1) for k, v in med.items() if v > 1.5 * VICON_MEDIAN_MM[k] + 1.0}
    assert not bad, bad
    arm = min(med[k] for k in ("ARMm", "ARMp_do", "ARMp_up"))
    assert arm > 2 * np.median(list(med.values()))
    assert np.abs(brig.shape).max() < 6          # standard deviations: the prior keeps the shape a person's
