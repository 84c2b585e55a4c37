"""MANO / SMPL-X loaders on small fake files written with the real files' structure (the licensed
models are not here): MANO_*.pkl as distributed is a Python 2 era pickle whose arrays are chumpy `Ch`
objects and whose J_regressor is an old scipy.sparse.csc.csc_matrix."""
import io
import json
import pickle
import struct
import sys
import types
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse

from articap.errors import ArticapError, ModelError
from articap.solvers.hand_models import left_shapedirs_fix, load_hand_model
from articap.solvers.lbs import forward
from articap.solvers.model_files import MANO_TIP_VERTICES, load_mano, load_smplx, read_model_arrays
from articap.solvers.open_hand import open_hand

FLIP = np.array([-1.0, 1.0, 1.0])
MANO_PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])


def fake_mano_arrays(rng, side="right"):
    """MANO-shaped arrays (778 vertices) cut from the open hand, with random correctives and mean."""
    hand = open_hand("right")
    V = 778
    v = hand.v_template[:V].copy()
    J_reg = hand.J_regressor[:, :V].copy()
    J_reg[J_reg.sum(1) == 0, 0] = 1.0  # pinky rings lie past vertex 778: any row must sum to 1
    J_reg /= J_reg.sum(1, keepdims=True)
    weights = hand.weights[:V].copy()
    faces = hand.faces[(hand.faces < V).all(1)].astype(np.uint32)
    shapedirs = hand.shapedirs[:V].copy()
    if side == "left":  # as distributed: template mirrored, shapedirs left as the right hand's
        v = v * FLIP
        faces = faces[:, ::-1].copy()
    kintree = np.stack([np.where(MANO_PARENTS < 0, 4294967295, MANO_PARENTS), np.arange(16)]).astype(np.int64)
    return {
        "v_template": v, "shapedirs": shapedirs, "posedirs": rng.normal(scale=1e-3, size=(V, 3, 135)),
        "J_regressor": J_reg, "weights": weights, "kintree_table": kintree, "f": faces,
        "hands_mean": rng.normal(scale=0.3, size=45), "hands_components": np.eye(45),
        "hands_coeffs": rng.normal(size=(10, 45)), "J": J_reg @ v, "bs_style": "lbs", "bs_type": "lrotmin",
    }


@pytest.fixture
def old_modules(monkeypatch):
    """Fake `chumpy.ch.Ch` and an old-style `scipy.sparse.csc.csc_matrix`, registered only while dumping."""
    ch_pkg, ch_mod = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x, dtype=np.float64)
            self._dirty_vars, self._itr, self._depends_on_deps = set(), None, {}
            self._make_dense, self._make_sparse = False, False

        def __getstate__(self):  # chumpy drops its weak caches from the pickled __dict__
            return dict(self.__dict__)

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    ch_mod.Ch = Ch
    ch_pkg.ch = ch_mod
    csc_mod = types.ModuleType("scipy.sparse.csc")

    class csc_matrix:
        def __init__(self, dense):
            m = scipy.sparse.csc_matrix(dense)
            self.data, self.indices, self.indptr = m.data, m.indices, m.indptr
            self._shape, self.maxprint = m.shape, 50

    csc_matrix.__module__, csc_matrix.__qualname__ = "scipy.sparse.csc", "csc_matrix"
    csc_mod.csc_matrix = csc_matrix

    def install():
        monkeypatch.setitem(sys.modules, "chumpy", ch_pkg)
        monkeypatch.setitem(sys.modules, "chumpy.ch", ch_mod)
        monkeypatch.setitem(sys.modules, "scipy.sparse.csc", csc_mod)

    def remove():
        monkeypatch.delitem(sys.modules, "chumpy")
        monkeypatch.delitem(sys.modules, "chumpy.ch")
        monkeypatch.undo()

    return types.SimpleNamespace(Ch=Ch, csc_matrix=csc_matrix, install=install, remove=remove)


class _Py2Pickler(pickle._Pickler):
    """Writes bytes as Python 2 did (SHORT_BINSTRING / BINSTRING: a `str` of latin1 when read back)."""

    def save_bytes(self, obj):
        n = len(obj)
        self.write((pickle.SHORT_BINSTRING + bytes([n])) if n < 256 else (pickle.BINSTRING + struct.pack("<i", n)))
        self.write(obj)
        self.memoize(obj)

    dispatch = dict(pickle._Pickler.dispatch)
    dispatch[bytes] = save_bytes


def write_chumpy_pickle(path, arrays, old, *, py2_strings=False):
    """Write like the distributed file: Ch objects, old sparse class, numpy.core globals, protocol 2
    (py2_strings: array bytes as Python 2 str, as the distributed MANO_*.pkl holds them)."""
    old.install()
    d = dict(arrays)
    for key in ("v_template", "shapedirs", "J"):
        d[key] = old.Ch(d[key])
    d["J_regressor"] = old.csc_matrix(d["J_regressor"])
    if py2_strings:
        buf = io.BytesIO()
        _Py2Pickler(buf, protocol=2).dump(d)
        data = buf.getvalue()
    else:
        data = pickle.dumps(d, protocol=2)
    old.remove()
    assert "chumpy" not in sys.modules
    path.write_bytes(data.replace(b"numpy._core.multiarray", b"numpy.core.multiarray"))
    return path


def test_distributed_mano_pickle_loads_without_chumpy(tmp_path, rng, old_modules):
    arrays = fake_mano_arrays(rng)
    path = write_chumpy_pickle(tmp_path / "MANO_RIGHT.pkl", arrays, old_modules)
    assert b"chumpy.ch" in path.read_bytes() and b"scipy.sparse.csc" in path.read_bytes()
    m = load_mano(path)
    assert m.side == "right" and m.n_vertices == 778 and m.n_shape == 10
    np.testing.assert_array_equal(m.v_template, arrays["v_template"])
    np.testing.assert_array_equal(m.shapedirs, arrays["shapedirs"])
    np.testing.assert_allclose(m.J_regressor, arrays["J_regressor"], atol=1e-15)
    np.testing.assert_array_equal(m.posedirs, arrays["posedirs"])
    np.testing.assert_array_equal(m.parents, MANO_PARENTS)
    np.testing.assert_array_equal(m.tip_vertices, MANO_TIP_VERTICES)
    np.testing.assert_array_equal(m.pose_mean, 0.0)  # flat_hand_mean=True by default
    raw = read_model_arrays(path)
    assert raw["bs_style"] == "lbs" and raw["hands_components"].shape == (45, 45)


def test_python2_era_pickle_with_array_bytes_as_latin1_str_loads_the_same(tmp_path, rng, old_modules):
    arrays = fake_mano_arrays(rng)
    (tmp_path / "a").mkdir()
    a = load_mano(write_chumpy_pickle(tmp_path / "a" / "MANO_RIGHT.pkl", arrays, old_modules))
    (tmp_path / "b").mkdir()
    path = write_chumpy_pickle(tmp_path / "b" / "MANO_RIGHT.pkl", arrays, old_modules, py2_strings=True)
    assert b"_codecs" not in path.read_bytes()  # no Python 3 bytes in it
    b = load_mano(path)
    for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "faces", "parents"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))


def test_damaged_model_pickles_are_model_errors_never_crashes(tmp_path, rng, old_modules):
    """Byte-flipped and truncated copies of a small MANO-like pickle (a fuzzer found LookupError,
    SystemError and numpy-internal RuntimeErrors through the C unpickler and numpy's __setstate__)."""
    arrays = {k: v for k, v in fake_mano_arrays(rng).items() if k in ("v_template", "shapedirs", "J", "J_regressor", "f", "kintree_table")}
    arrays.update(v_template=arrays["v_template"][:40], shapedirs=arrays["shapedirs"][:40, :, :2], J_regressor=arrays["J_regressor"][:, :40])
    good = bytearray(write_chumpy_pickle(tmp_path / "MANO_RIGHT.pkl", arrays, old_modules).read_bytes())
    bad = tmp_path / "bad.pkl"
    assert b"latin1" in good
    bad.write_bytes(bytes(good).replace(b"latin1", b"latinB", 1))  # was an uncaught LookupError
    with pytest.raises(ModelError, match="bad.pkl: unreadable model pickle"):
        load_mano(bad)
    for i in range(150):
        d = bytearray(good)
        for _ in range(int(rng.integers(1, 5))):
            d[int(rng.integers(min(len(d), 400)))] = int(rng.integers(256))  # the opcodes and headers
        bad.write_bytes(bytes(d[:int(rng.integers(len(d) // 2, len(d) + 1))]))
        try:
            load_mano(bad)
        except ModelError:
            pass


def test_flat_hand_mean_false_adds_hands_mean(tmp_path, rng, old_modules):
    arrays = fake_mano_arrays(rng)
    path = write_chumpy_pickle(tmp_path / "MANO_RIGHT.pkl", arrays, old_modules)
    flat = load_mano(path, "right", flat_hand_mean=True)
    mean = load_mano(path, "right", flat_hand_mean=False)
    np.testing.assert_array_equal(mean.pose_mean, np.concatenate([np.zeros(3), arrays["hands_mean"]]))
    pose = rng.normal(scale=0.2, size=48)
    np.testing.assert_allclose(forward(mean, pose).vertices, forward(flat, pose + mean.pose_mean).vertices,
                               atol=1e-14)


def test_left_hand_shapedirs_fix_mirrors_the_right_shape(tmp_path, rng, old_modules):
    right_arrays = fake_mano_arrays(rng)
    left_arrays = fake_mano_arrays(np.random.default_rng(1), side="left")
    write_chumpy_pickle(tmp_path / "MANO_RIGHT.pkl", right_arrays, old_modules)
    write_chumpy_pickle(tmp_path / "MANO_LEFT.pkl", left_arrays, old_modules)
    right = load_mano(tmp_path / "MANO_RIGHT.pkl")
    left = load_mano(tmp_path / "MANO_LEFT.pkl")
    assert left.side == "left"
    np.testing.assert_array_equal(left.shapedirs[:, 0], -right.shapedirs[:, 0])  # [:, 0, :] *= -1
    beta = rng.normal(size=10)
    np.testing.assert_allclose(forward(left, np.zeros(48), beta).vertices,
                               forward(right, np.zeros(48), beta).vertices * FLIP, atol=1e-12)
    raw = load_mano(tmp_path / "MANO_LEFT.pkl", fix_left_shapedirs=False)
    np.testing.assert_array_equal(raw.shapedirs, left_arrays["shapedirs"])
    # a left file whose basis is already mirrored is not flipped twice (the comparison with the right)
    fixed = dict(left_arrays, shapedirs=left_arrays["shapedirs"] * FLIP[None, :, None])
    write_chumpy_pickle(tmp_path / "MANO_LEFT.pkl", fixed, old_modules)
    np.testing.assert_array_equal(load_mano(tmp_path / "MANO_LEFT.pkl").shapedirs, fixed["shapedirs"])
    # alone (no right file beside it) the distributed left file is fixed
    alone = tmp_path / "alone"
    alone.mkdir()
    write_chumpy_pickle(alone / "MANO_LEFT.pkl", left_arrays, old_modules)
    with pytest.warns(UserWarning, match="no right hand model to compare"):
        np.testing.assert_array_equal(load_mano(alone / "MANO_LEFT.pkl").shapedirs[:, 0], -left_arrays["shapedirs"][:, 0])


# -- the left-hand shapedirs fix: decided against the subject's right model, whatever its file name (issue 18)
MM = 1e-3
BETA = 2.0 * np.random.default_rng(3).normal(size=10)   # a MANO-sized shape: the wrong basis moves joints 30-80 mm


def _rest_joints(model, beta=BETA):
    """The 21 joints (fingertips too) of the shaped hand in its rest pose (whatever its pose_mean), metres."""
    return forward(model, -model.pose_mean, beta).joints


def _mirror_mm(left, right, beta=BETA) -> float:
    """Largest distance (mm) between the left hand's rest joints and the right hand's mirrored, same betas:
    0 when the left basis is the right one's mirror image."""
    return float(np.abs(_rest_joints(left, beta) - _rest_joints(right, beta) * FLIP).max() / MM)


def _save_npz(path, arrays):
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **{k: v for k, v in arrays.items() if not isinstance(v, str)})
    return path


def _mano_pair(rng):
    """A MANO-layout pair: the right hand's arrays, the left as distributed (the right's shapedirs with a mirrored
    template) and the left already mirrored (its shapedirs' x rows negated, as a cleaned release has them)."""
    right = fake_mano_arrays(rng)
    left = fake_mano_arrays(np.random.default_rng(1), side="left")
    return right, left, dict(left, shapedirs=left["shapedirs"] * FLIP[None, :, None])


def test_left_fix_with_the_standard_names_compares_with_mano_right(tmp_path, rng, old_modules):
    right_a, distributed, mirrored = _mano_pair(rng)
    for name, left_a, applied in (("dist", distributed, True), ("clean", mirrored, False)):
        folder = tmp_path / name
        folder.mkdir()
        write_chumpy_pickle(folder / "MANO_RIGHT.pkl", right_a, old_modules)
        write_chumpy_pickle(folder / "MANO_LEFT.pkl", left_a, old_modules)
        with warnings.catch_warnings():
            warnings.simplefilter("error")   # a comparison made is not warned about
            fix = left_shapedirs_fix(folder)
            left, right = load_hand_model(folder, "left"), load_hand_model(folder, "right")
        assert fix.to_dict() == {"applied": applied, "why": f"compared with {folder / 'MANO_RIGHT.pkl'}"}
        assert _mirror_mm(left, right) < 1e-6   # the left hand is the right one mirrored, to 1e-6 mm
        # the other choice would have moved the left joints by tens of millimetres
        assert _mirror_mm(load_hand_model(folder, "left", fix_left_shapedirs=not applied), right) > 20.0


def test_left_fix_under_other_names_compares_with_the_right_model_given(tmp_path, rng, old_modules):
    """subject.json names lh.pkl / rh.npz: the right model given is the one compared with (was: ignored, and an
    already mirrored left basis flipped, moving the left joints by tens of millimetres)."""
    from articap.pipelines.files.project import read_subject
    from articap.pipelines.operations.hands import hand_models, left_fix_record

    right_a, distributed, mirrored = _mano_pair(rng)
    rh = _save_npz(tmp_path / "right_models" / "rh.npz", right_a)
    broken = dict(right_a, shapedirs=right_a["shapedirs"] * FLIP[None, :, None])
    for name, left_a, applied in (("clean", mirrored, False), ("dist", distributed, True)):
        (tmp_path / name).mkdir()
        write_chumpy_pickle(tmp_path / name / "lh.pkl", left_a, old_modules)
        # a decoy beside the left file (x rows negated): the subject's own right model wins over it
        _save_npz(tmp_path / name / "MANO_RIGHT.npz", broken)
        sub = tmp_path / name / "subject"
        sub.mkdir()
        (sub / "subject.json").write_text(json.dumps({"model": {"left": "../lh.pkl", "right": str(rh)}, "markers": {
            "L_A": {"side": "left", "vertex": 3, "offset": 0.002}, "R_A": {"side": "right", "vertex": 3, "offset": 0.002}}}))
        subject = read_subject(sub)
        assert subject.fix_left_shapedirs is None
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            record = left_fix_record(subject)
            models = hand_models(subject)
        assert record == {"applied": applied, "why": f"compared with {rh}"}
        assert _mirror_mm(models["left"], models["right"]) < 1e-6
        wrong = load_hand_model(subject.model, "left", fix_left_shapedirs=not applied)
        assert _mirror_mm(wrong, models["right"]) > 20.0
        assert np.abs(_rest_joints(wrong) - _rest_joints(models["left"])).max() / MM > 20.0   # the other choice
    # the right model named must be there and be a right hand: else one line saying how to decide by hand
    lh = str(tmp_path / "clean" / "lh.pkl")
    with pytest.raises(ModelError, match=r"nowhere\.npz: not found.*decide the shapedirs fix of .*lh\.pkl.*"
                                         r"\"fix_left_shapedirs\": true"):
        left_shapedirs_fix({"left": lh, "right": str(tmp_path / "nowhere.npz")})
    with pytest.raises(ModelError, match=r"lh\.pkl: holds a left hand, but it was given as the right hand"):
        load_hand_model({"left": lh, "right": lh}, "left")


def test_a_left_model_alone_gets_the_fix_with_a_warning_saying_how_to_override(tmp_path, rng, old_modules):
    right_a, distributed, _ = _mano_pair(rng)
    right = load_mano(_save_npz(tmp_path / "elsewhere" / "rh.npz", right_a))
    (tmp_path / "alone").mkdir()
    lh = write_chumpy_pickle(tmp_path / "alone" / "left_hand.pkl", distributed, old_modules)
    for spec in ({"left": str(lh), "right": "open"}, {"left": str(lh)}, lh, tmp_path / "alone"):
        if isinstance(spec, Path) and spec.is_dir():
            (spec / "MANO_LEFT.pkl").write_bytes(lh.read_bytes())
        with pytest.warns(UserWarning) as caught:
            fix = left_shapedirs_fix(spec)
        assert fix.to_dict() == {"applied": True, "why": "heuristic"}
        (w,) = caught
        msg = str(w.message)
        assert "\n" not in msg and "no right hand model to compare" in msg and "negated" in msg
        assert '"fix_left_shapedirs": true' in msg and "false" in msg and "subject.json" in msg
        with pytest.warns(UserWarning, match="fix_left_shapedirs"):
            left = load_hand_model(spec, "left")
        assert _mirror_mm(left, right) < 1e-6   # right for the distributed file


def test_subject_json_fix_left_shapedirs_overrides_the_comparison_and_the_heuristic(tmp_path, rng, old_modules):
    from articap.errors import LayoutError
    from articap.pipelines.files.project import read_subject, read_subject_left_fix, subject_json
    from articap.pipelines.operations.hands import hand_models, left_fix_record

    right_a, distributed, mirrored = _mano_pair(rng)
    write_chumpy_pickle(tmp_path / "MANO_RIGHT.pkl", right_a, old_modules)
    write_chumpy_pickle(tmp_path / "MANO_LEFT.pkl", distributed, old_modules)
    (tmp_path / "alone").mkdir()
    write_chumpy_pickle(tmp_path / "alone" / "mirrored.pkl", mirrored, old_modules)
    write_chumpy_pickle(tmp_path / "alone" / "distributed.pkl", distributed, old_modules)
    right = load_mano(tmp_path / "MANO_RIGHT.pkl")
    markers = {"L_A": {"side": "left", "vertex": 3, "offset": 0.002}}
    cases = (({"left": "../MANO_LEFT.pkl", "right": "../MANO_RIGHT.pkl"}, False, distributed),   # compare says True
             ({"left": "../alone/mirrored.pkl"}, False, mirrored),      # the heuristic would say True (and warn)
             ({"left": "../alone/distributed.pkl"}, True, distributed))  # as the heuristic, without its warning
    for i, (model, override, left_a) in enumerate(cases):
        sub = tmp_path / f"s{i}"
        sub.mkdir()
        (sub / "subject.json").write_text(json.dumps({"model": model, "markers": markers, "fix_left_shapedirs": override}))
        subject = read_subject(sub)
        assert subject.fix_left_shapedirs is override and read_subject_left_fix(sub) is override
        assert subject_json(subject)["fix_left_shapedirs"] is override   # kept when subject.json is rewritten
        with warnings.catch_warnings():
            warnings.simplefilter("error")   # an explicit choice is not warned about
            assert left_fix_record(subject) == {"applied": override, "why": "override"}
            left = hand_models(subject, ("left",))["left"]
        np.testing.assert_array_equal(left.shapedirs, left_a["shapedirs"] * (FLIP[None, :, None] if override else 1.0))
        # as asked, even against the comparison: false keeps the distributed file's unfixed basis (to replay fits
        # made with it), tens of mm from the mirrored right hand; the other two are the right hand mirrored
        assert _mirror_mm(left, right) > 20.0 if i == 0 else _mirror_mm(left, right) < 1e-6
    for bad in ('"yes"', "1", "null", "[true]"):
        (tmp_path / "s0" / "subject.json").write_text(
            '{"model": {"left": "../MANO_LEFT.pkl"}, "markers": %s, "fix_left_shapedirs": %s}' % (json.dumps(markers), bad))
        for read in (read_subject, read_subject_left_fix):
            with pytest.raises(LayoutError, match=r"s0/subject\.json: \"fix_left_shapedirs\" must be true .* or false"
                               ) as e:
                read(tmp_path / "s0")
            assert "\n" not in str(e.value)


def test_cleaned_pickle_and_npz_load_to_the_same_model(tmp_path, rng, old_modules):
    arrays = fake_mano_arrays(rng)
    ref = load_mano(write_chumpy_pickle(tmp_path / "MANO_RIGHT.pkl", arrays, old_modules), flat_hand_mean=False)
    cleaned = dict(arrays, J_regressor=scipy.sparse.csc_matrix(arrays["J_regressor"]))
    (tmp_path / "clean.pkl").write_bytes(pickle.dumps(cleaned))
    np.savez(tmp_path / "mano_right.npz", **{k: v for k, v in arrays.items() if not isinstance(v, str)})
    for path in (tmp_path / "clean.pkl", tmp_path / "mano_right.npz"):
        m = load_mano(path, "right", flat_hand_mean=False)
        for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "faces", "parents", "pose_mean"):
            np.testing.assert_allclose(getattr(m, key), getattr(ref, key), atol=1e-15, err_msg=f"{path.name} {key}")


def test_smplx_npz_keeps_the_first_body_shape_components(tmp_path, rng):
    V, J = 60, 55
    parents = np.concatenate([[-1], rng.integers(0, np.arange(1, J))])
    kintree = np.stack([np.where(parents < 0, 4294967295, parents), np.arange(J)]).astype(np.int64)
    W = rng.random((V, J))
    Jr = rng.random((J, V))
    shapedirs = rng.normal(size=(V, 3, 400))
    np.savez(tmp_path / "SMPLX_NEUTRAL.npz", v_template=rng.normal(size=(V, 3)), shapedirs=shapedirs,
             posedirs=rng.normal(size=(V, 3, 9 * (J - 1))), J_regressor=Jr / Jr.sum(1, keepdims=True),
             weights=W / W.sum(1, keepdims=True), kintree_table=kintree, f=rng.integers(0, V, (80, 3)),
             joint2num=np.array({"pelvis": 0}, dtype=object))  # an object array, never unpickled
    m = load_smplx(tmp_path / "SMPLX_NEUTRAL.npz", n_shape=16)
    assert m.n_joints == 55 and m.n_shape == 16 and m.side is None and len(m.tip_vertices) == 0
    np.testing.assert_array_equal(m.shapedirs, shapedirs[:, :, :16])
    np.testing.assert_array_equal(m.parents, parents)
    assert forward(m, np.zeros(165)).vertices.shape == (V, 3)
    with pytest.raises(ModelError, match="n_shape=301 asked, the file has 300 shape components"):
        load_smplx(tmp_path / "SMPLX_NEUTRAL.npz", n_shape=301)


def test_missing_or_unreadable_model_files_say_where_to_get_mano(tmp_path, rng, old_modules):
    with pytest.raises(ModelError, match=r"MANO_RIGHT\.pkl: not found; the MANO model is licensed: download it "
                                         r"from https://mano\.is\.tue\.mpg\.de and point articap at it with "
                                         r"subject\.json \{\"model\": \{\"left\": \.\.\., \"right\": \.\.\.\}\} "
                                         r"or --model PATH"):
        load_mano(tmp_path / "MANO_RIGHT.pkl")
    (tmp_path / "MANO_LEFT.pkl").write_bytes(b"\x80\x02this is not a pickle")
    with pytest.raises(ModelError, match="MANO_LEFT.pkl: unreadable model pickle"):
        load_mano(tmp_path / "MANO_LEFT.pkl")
    (tmp_path / "evil.pkl").write_bytes(b"cos\nsystem\n(S'echo hacked'\ntR.")
    with pytest.raises(ModelError, match="refusing to load os.system"):
        load_mano(tmp_path / "evil.pkl")
    (tmp_path / "MANO_RIGHT.png.pkl").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))  # an image renamed
    with pytest.raises(ModelError, match="MANO_RIGHT.png.pkl: unreadable model pickle") as e:
        load_mano(tmp_path / "MANO_RIGHT.png.pkl")
    assert "\n" not in str(e.value)  # the CLI prints one line
    (tmp_path / "text.pkl").write_text("hello world\n")
    with pytest.raises(ModelError, match="text.pkl: unreadable model pickle"):
        load_mano(tmp_path / "text.pkl")
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ModelError, match="bad.npz: unreadable .npz"):
        load_mano(tmp_path / "bad.npz")
    arrays = fake_mano_arrays(rng)
    del arrays["weights"]
    np.savez(tmp_path / "partial.npz", **{k: v for k, v in arrays.items() if not isinstance(v, str)})
    with pytest.raises(ModelError, match="partial.npz: no 'weights' array"):
        load_mano(tmp_path / "partial.npz")
    with pytest.raises(ModelError, match=r"SMPLX_MALE\.npz: not found; the SMPL-X model is licensed"):
        load_smplx(tmp_path / "SMPLX_MALE.npz")


def test_a_model_file_with_nan_or_faces_outside_its_vertices_is_a_model_error(tmp_path, rng):
    for key, bad, match in (("v_template", np.nan, "v_template holds NaN"), ("f", 99999, "faces refers to vertex 99999")):
        arrays = fake_mano_arrays(rng)
        arrays[key] = np.full_like(arrays[key], bad)
        np.savez(tmp_path / f"{key}.npz", **{k: v for k, v in arrays.items() if not isinstance(v, str)})
        with pytest.raises(ModelError, match=f"{key}.npz: .*{match}"):
            load_mano(tmp_path / f"{key}.npz")
    (tmp_path / "empty.pkl").write_bytes(b"")
    with pytest.raises(ModelError, match="empty.pkl: empty file"):
        load_mano(tmp_path / "empty.pkl")


def test_a_file_of_the_other_hand_is_refused(tmp_path, rng, old_modules):
    path = write_chumpy_pickle(tmp_path / "MANO_RIGHT.pkl", fake_mano_arrays(rng), old_modules)
    with pytest.raises(ModelError, match="holds a right hand, but it was given as the left hand"):
        load_mano(path, "left")


def test_load_hand_model_switches_between_open_and_mano_by_one_setting(tmp_path, rng, old_modules):
    assert load_hand_model("open", "left") is open_hand("left")
    assert load_hand_model(None, "right").name == "open"
    write_chumpy_pickle(tmp_path / "MANO_RIGHT.pkl", fake_mano_arrays(rng), old_modules)
    m = load_hand_model(tmp_path, "right")  # a folder of MANO files
    assert m.name == "mano:MANO_RIGHT.pkl" and m.side == "right"
    m = load_hand_model({"right": str(tmp_path / "MANO_RIGHT.pkl"), "left": "open"}, "right", flat_hand_mean=False)
    assert m.pose_mean[3:].any()
    assert load_hand_model({"right": str(tmp_path / "MANO_RIGHT.pkl"), "left": "open"}, "left").name == "open"
    with pytest.raises(ModelError, match=r"MANO_LEFT\.pkl: not found; the MANO model is licensed"):
        load_hand_model(tmp_path, "left")
    with pytest.raises(ArticapError, match="side must be 'right' or 'left'"):
        load_hand_model("open", "both")


def test_a_bug_inside_the_guarded_unpickling_escapes_as_itself(tmp_path, monkeypatch):
    from articap.capture.formats import safe_pickle

    p = tmp_path / "MANO_RIGHT.pkl"
    p.write_bytes(pickle.dumps({"v_template": np.zeros((3, 3))}, protocol=2))

    def bug(*args, **kwargs):
        raise ZeroDivisionError("a bug in articap")

    monkeypatch.setattr(safe_pickle, "materialise", bug)
    with pytest.raises(ZeroDivisionError, match="a bug in articap"):
        read_model_arrays(p)
