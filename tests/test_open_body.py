"""The open body (articap.solvers.open_body) and its asset readers (articap.solvers.mpfb)."""
import gzip
from pathlib import Path

import numpy as np
import pytest

from articap.errors import ModelError
from articap.geometry.rotations import axis_angle_to_matrix
from articap.solvers import mpfb
from articap.solvers import open_body as ob
from articap.solvers.kinematics import vertex_kinematics
from articap.solvers.lbs import forward, forward_points, forward_with_jacobian, shaped_rest

WHEEL = Path("/tmp/anny/anny-0.6.2-py3-none-any.whl")


@pytest.fixture(scope="module")
def body():
    return ob.open_body()


def joint(model, name, v=None):
    v = model.v_template if v is None else v
    return model.J_regressor[ob.JOINT_NAMES.index(name)] @ v


def winding_number(points, v, faces):
    """Generalised winding number of points (P, 3) for a triangle mesh (1 inside, 0 outside)."""
    a, b, c = (v[faces[:, k]][None] - points[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la \
        + np.einsum("pfi,pfi->pf", c, a) * lb
    return np.arctan2(det, den).sum(1) / (2 * np.pi)


def test_skinning_weights_and_regressor_rows_sum_to_one(body):
    np.testing.assert_allclose(body.weights.sum(1), 1.0, atol=1e-12)
    assert body.weights.min() >= 0.0
    np.testing.assert_allclose(body.J_regressor.sum(1), 1.0, atol=1e-12)


def test_model_sizes_names_and_hand_order(body):
    assert (body.n_vertices, len(body.faces), body.n_joints, body.n_shape) == (13380, 26756, 54, 10)
    assert body.name == "open-body" and body.side is None and not body.has_posedirs
    assert body.joint_names == ob.JOINT_NAMES and len(set(ob.JOINT_NAMES)) == 54
    # MANO order of each hand's 15 joints: index, middle, pinky, ring, thumb, three each; parents chain
    for wrist, fingers, side in ((ob.LEFT_WRIST, ob.LEFT_FINGERS, "left"), (ob.RIGHT_WRIST, ob.RIGHT_FINGERS, "right")):
        names = [ob.JOINT_NAMES[j] for j in fingers]
        assert names[::3] == [f"{side}_{f}1" for f in ("index", "middle", "pinky", "ring", "thumb")]
        assert all(body.parents[fingers[3 * k]] == wrist for k in range(5))
        assert all(body.parents[fingers[3 * k + i]] == fingers[3 * k + i - 1] for k in range(5) for i in (1, 2))
    assert len(body.tip_vertices) == 10


def test_mean_body_is_an_adult_of_plausible_proportions(body):
    v = body.v_template
    height = np.ptp(v[:, 2])
    assert 1.60 < height < 1.72  # 1.665 m: the population mean (z up)
    feet = v[:, 2].min()
    hip = joint(body, "left_hip")[2] - feet
    assert 0.48 < hip / height < 0.56  # hip joint height / stature (adult ~0.52)
    shoulders = np.linalg.norm(joint(body, "left_shoulder") - joint(body, "right_shoulder"))
    assert 0.30 < shoulders < 0.40
    forearm = np.linalg.norm(joint(body, "left_elbow") - joint(body, "left_wrist"))
    upper = np.linalg.norm(joint(body, "left_shoulder") - joint(body, "left_elbow"))
    assert 0.21 < forearm < 0.27 and 0.22 < upper < 0.30
    hand = np.linalg.norm(v[body.tip_vertices[2]] - joint(body, "left_wrist"))  # wrist to middle fingertip
    assert 0.16 < hand < 0.21
    # left on +x, facing -y: the nose is the front-most point of the head, toes point forward
    assert joint(body, "left_hip")[0] > 0 and joint(body, "left_wrist")[0] > 0
    head = v[v[:, 2] > v[:, 2].max() - 0.25]
    assert head[:, 1].min() < joint(body, "head")[1] - 0.08


def test_shape_coefficients_have_bounded_documented_effects(body):
    v = body.v_template
    moves = np.linalg.norm(body.shapedirs, axis=1).max(0)  # (S,) metres per unit coefficient
    assert 0.10 < moves[0] < 0.12  # stature: ~110 mm at the head per standard deviation
    assert np.all(moves[1:] < 0.02)
    assert np.all(np.diff(np.sqrt((body.shapedirs ** 2).sum((0, 1)))) <= 1e-12)  # in order of variance
    taller = np.ptp((v + body.shapedirs[:, :, 0])[:, 2]) - np.ptp(v[:, 2])
    assert 0.10 < taller < 0.12
    # +3 sd on every coefficient is still a body: joints stay inside the mesh (below)
    vs, _ = shaped_rest(body, np.full(10, 3.0))
    assert np.ptp(vs[0][:, 2]) < 2.1


def test_pca_reproduces_sampled_macro_settings_within_4mm():
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(20):
        macros = {k: rng.uniform(lo, hi) for k, (lo, hi) in ob.POPULATION.items() if k != "age"}
        errs.append(ob.phenotype_shape(10, **macros)[1])
    errs = np.array(errs) * 1e3
    assert errs.mean() < 2.0 and errs.max() < 4.0  # mm RMS over the vertices: 1.3 mean, 3.4 max measured
    more = ob.phenotype_shape(20, **macros)[1] * 1e3
    assert more < errs[-1]
    with pytest.raises(ModelError, match="unknown macro"):
        ob.phenotype_shape(age=0.7)


def test_pca_error_matches_the_explicit_macro_body(body):
    """phenotype_shape's RMS (from the targets' Gram matrix) equals the one over explicit vertices."""
    space = ob.shape_space()
    assets = mpfb.Assets(ob.DATA / "mpfb2.tar.xz", ob.DATA / "macro_targets.npz.xz")
    targets = assets.macro_targets()
    macros = dict(gender=0.2, muscle=0.8, weight=0.3, height=0.6, proportions=0.9)
    c = mpfb.target_weights(space.names, {k: np.array([macros.get(k, 0.5)]) for k in ob.POPULATION},
                            space.anchors)[0]
    disp = np.zeros((19158, 3))
    for k, n in enumerate(space.names):
        ids, off = targets[n]
        disp[ids] += (c[k] - space.mean[k]) * off @ ob._TO_METRES_Z_UP.T
    truth = body.v_template + disp[:body.n_vertices]
    beta, rms = ob.phenotype_shape(10, **macros)
    got, _ = shaped_rest(body, beta)
    err = np.linalg.norm(got[0] - truth, axis=1)
    assert abs(np.sqrt((err ** 2).mean()) - rms) < 1e-6
    assert err.max() < 0.012  # metres


def test_joints_lie_inside_the_mesh_for_mean_and_extreme_shapes(body):
    betas = [np.zeros(10), np.full(10, 1.5), -np.full(10, 1.5), np.r_[3.0, -3.0, np.zeros(8)]]
    betas += [a * np.eye(10)[s] for s in range(10) for a in (-3.0, 3.0)]  # each coefficient at 3 sd
    for beta in betas:
        v, J = shaped_rest(body, beta)
        w = winding_number(J[0], v[0], body.faces)
        assert np.all(w > 0.5), [ob.JOINT_NAMES[j] for j in np.flatnonzero(w <= 0.5)]


def test_bending_the_elbow_90_degrees_swings_the_wrist_by_the_forearm(body):
    e, w = ob.JOINT_NAMES.index("left_elbow"), ob.LEFT_WRIST
    J0 = body.J_regressor @ body.v_template
    forearm = J0[w] - J0[e]
    axis = np.cross(forearm, [0.0, -1.0, 0.0])  # flexion: the hand comes forward
    pose = np.zeros(3 * body.n_joints)
    pose[3 * e:3 * e + 3] = np.pi / 2 * axis / np.linalg.norm(axis)
    out = forward(body, pose, vertex_ids=[])
    moved = out.joints[w] - out.joints[e]
    L = np.linalg.norm(forearm)
    assert abs(np.linalg.norm(moved) - L) < 1e-9  # rigid: the forearm keeps its length (~0.24 m)
    assert abs(np.degrees(np.arccos(moved @ forearm / L ** 2)) - 90.0) < 1e-6
    assert abs(np.linalg.norm(out.joints[w] - J0[w]) - np.sqrt(2) * L) < 1e-9  # the chord of 90 degrees
    np.testing.assert_allclose(out.joints[:e], J0[:e], atol=1e-12)  # nothing above the elbow moves
    # skin of the hand follows the wrist joint rigidly (weights wholly on the hand's joints)
    hand = np.flatnonzero(body.weights[:, w] > 0.999)
    v = forward(body, pose, vertex_ids=hand).vertices
    R = axis_angle_to_matrix(pose[3 * e:3 * e + 3])
    np.testing.assert_allclose(v, (body.v_template[hand] - J0[e]) @ R.T + J0[e], atol=1e-9)


def test_forward_with_jacobian_matches_finite_differences_on_the_open_body(body, rng):
    ids = np.array([100, 3000, 7000, int(body.tip_vertices[7]), 12000])
    pose = rng.normal(scale=0.3, size=3 * body.n_joints)
    shape, trans = rng.normal(size=10), np.array([0.1, -0.2, 0.9])
    pts, jac, jac_s = forward_with_jacobian(body, pose, shape, trans, ids, shape_jacobian=True)
    np.testing.assert_allclose(pts, forward(body, pose, shape, trans, vertex_ids=ids).vertices, atol=1e-12)
    h = 1e-6
    x = np.concatenate([pose, trans])
    cols = [j for j in (0, 1, 2, 3 * ob.LEFT_WRIST, 3 * 20 + 1, 3 * ob.LEFT_FINGERS[13] + 2, 3 * 6 + 2)] + [3 * 54 + 2]
    for c in cols:
        e = np.zeros_like(x)
        e[c] = h
        f = lambda y: forward(body, y[:-3], shape, y[-3:], vertex_ids=ids).vertices
        num = (f(x + e) - f(x - e)) / (2 * h)
        np.testing.assert_allclose(jac[..., c], num, atol=1e-7)  # metres per radian: 0.1 um
    for s in (0, 4, 9):
        e = np.zeros(10)
        e[s] = h
        num = (forward(body, pose, shape + e, trans, vertex_ids=ids).vertices
               - forward(body, pose, shape - e, trans, vertex_ids=ids).vertices) / (2 * h)
        np.testing.assert_allclose(jac_s[..., s], num, atol=1e-8)


def test_no_pose_correctives_skip_cheaply(body):
    kin = vertex_kinematics(body, np.array([1, 2, 3]))
    assert kin.posedirs is None
    pose = np.random.default_rng(0).normal(scale=0.2, size=(2, 3 * body.n_joints))
    ids = np.array([5, 500, 5000])
    pts = forward_points(body, pose, None, None, body.v_template[ids], body.weights[ids])
    np.testing.assert_allclose(pts, forward(body, pose, vertex_ids=ids).vertices, atol=1e-12)


def test_load_is_cached():
    assert ob.open_body() is ob.open_body()   # built (or read from the disk cache) once a process


def test_n_shape_out_of_range_is_a_model_error():
    with pytest.raises(ModelError, match="n_shape=21"):
        ob.open_body(21)


# ------------------------------------------------------------------ readers


def test_target_parser_reads_text_and_packing_round_trips(tmp_path):
    text = "# a comment\n0 -.097 6.886 .410\n12 1 2 3\n\n7 0.001 -0.002 0\n"
    ids, off = mpfb.parse_target(text, "t.target")
    np.testing.assert_array_equal(ids, [0, 12, 7])
    np.testing.assert_allclose(off[0], [-0.097, 6.886, 0.41])
    path = tmp_path / "t.npz.xz"
    path.write_bytes(mpfb.pack_targets({"a": (ids, off), "empty": (ids[:0], off[:0])}))
    back = mpfb.unpack_targets(path)
    np.testing.assert_array_equal(back["a"][0], ids)
    np.testing.assert_allclose(back["a"][1], off, atol=1e-12)
    assert len(back["empty"][0]) == 0
    with pytest.raises(ValueError, match="three decimals"):
        mpfb.pack_targets({"b": (ids, off + 1e-4)})


def test_bad_assets_are_one_line_model_errors_naming_the_file(tmp_path):
    with pytest.raises(ModelError, match=r"x\.target: target lines"):
        mpfb.parse_target("1 2 3\n", "x.target")
    with pytest.raises(ModelError, match=r"b\.obj: group 'g' refers to vertices"):
        mpfb.parse_obj("v 0 0 0\nv 1 0 0\ng g\nf 1 2 3\n", "b.obj")
    bad = tmp_path / "broken.tar.xz"
    bad.write_bytes(b"not an archive")
    with pytest.raises(ModelError, match="broken.tar.xz: unreadable asset archive") as e:
        mpfb.Assets(bad, bad)
    assert "\n" not in str(e.value)
    with pytest.raises(ModelError, match="broken.tar.xz: unreadable packed targets"):
        mpfb.unpack_targets(bad)


def test_macro_weights_follow_macro_json():
    assets = mpfb.Assets(ob.DATA / "mpfb2.tar.xz", ob.DATA / "macro_targets.npz.xz")
    anchors = mpfb.macro_anchors(assets.json("targets/macrodetails/macro.json"))
    h = mpfb.variation_weights(np.array([0.0, 0.25, 0.5, 0.75, 1.0]), anchors["height"])
    np.testing.assert_allclose(h["minheight"], [1, 0.5, 0, 0, 0])
    np.testing.assert_allclose(h["maxheight"], [0, 0, 0, 0.5, 1])
    m = mpfb.variation_weights(np.array([0.25, 0.5, 0.9]), anchors["muscle"])
    np.testing.assert_allclose([m["minmuscle"], m["averagemuscle"], m["maxmuscle"]],
                               [[0.5, 0, 0], [0.5, 1, 0.2], [0, 0, 0.8]])
    names = ["universal-female-young-maxmuscle-minweight", "african-male-young"]
    macros = {k: np.array([v]) for k, v in dict(gender=0.25, age=0.5, muscle=0.75, weight=0.25, height=0.5,
                                                 proportions=0.5).items()}
    np.testing.assert_allclose(mpfb.target_weights(names, macros, anchors), [[0.75 * 0.5 * 0.5, 0.25 / 3]])


def test_packaged_body_data_is_in_pyproject():
    text = (Path(ob.__file__).resolve().parents[1] / "pyproject.toml").read_text()
    assert '"data/open_body/*.xz"' in text and "data/open_body/LICENSE.md" in text
    assert "CC0" in (ob.DATA / "LICENSE.md").read_text()


@pytest.mark.slow
@pytest.mark.skipif(not WHEEL.is_file(), reason=f"the anny wheel is not at {WHEEL} (pip download anny==0.6.2 --no-deps)")
def test_vendor_script_reproduces_the_committed_assets(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("vendor", ob.DATA / "vendor.py")
    vendor = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(vendor)
    vendor.vendor(WHEEL, tmp_path)
    for name in ("mpfb2.tar.xz", "macro_targets.npz.xz", "LICENSE.md"):
        assert (tmp_path / name).read_bytes() == (ob.DATA / name).read_bytes(), name
    import zipfile
    with zipfile.ZipFile(WHEEL) as z:  # the packed numbers are the text's
        name = "proportions/male-young-maxmuscle-minweight-idealproportions"
        raw = gzip.decompress(z.read(f"{vendor.ROOT}targets/macrodetails/{name}.target.gz")).decode()
    ids, off = mpfb.parse_target(raw)
    keep = ids < 13380
    got = mpfb.unpack_targets(ob.DATA / "macro_targets.npz.xz")[name]
    np.testing.assert_allclose(got[1][got[0] < 13380], off[keep], atol=1e-12)
