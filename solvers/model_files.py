"""Loaders for licensed body/hand model files: MANO .pkl (as distributed or "cleaned"), MANO .npz,
SMPL-X .npz, into `LBSModel` arrays.

The MANO .pkl as distributed is a Python 2 pickle (read with encoding latin1) of a dict whose
`shapedirs` (and sometimes other arrays) are chumpy `Ch` objects and whose `J_regressor` is a scipy
sparse matrix. chumpy is not needed: a restricted unpickler maps every chumpy class to a stand-in that
keeps the pickled state (a `Ch` stores its value as `x`) and maps scipy's sparse matrices to a stand-in
that keeps `data`, `indices`, `indptr` and the shape; both become plain ndarrays. Only numpy's array
names, these stand-ins and a few builtins may be referenced, through the pure-Python unpickler of
articap.capture.formats.safe_pickle that rebuilds arrays itself: a model file cannot run code, and a
damaged one is a ModelError.

Two known pitfalls are handled:

* `flat_hand_mean`: MANO poses are often stored relative to the mean hand `hands_mean` (smplx's default
  flat_hand_mean=False, and ARCTIC's data). With flat_hand_mean=False the model's pose_mean is
  [0, 0, 0, hands_mean]; with True it is zero, so a zero pose is the flat template hand.
* the left-hand shape basis: the distributed MANO_LEFT.pkl carries the right hand's `shapedirs`
  unchanged although its template is mirrored (x -> -x), so the same betas give different left and
  right shapes (a known defect of the release). The fix, as ARCTIC's and InterHand2.6M's code
  apply it, negates the x rows: shapedirs[:, 0, :] *= -1. Whether a left file needs it is decided by
  `decide_left_fix` from the left model's arrays and the subject's right model's (or None), in this
  order: an explicit choice (subject.json "fix_left_shapedirs": true | false) wins; else the x rows are
  compared with the right model's, whatever its file is called (fix when they agree more than they
  oppose: an already mirrored basis is never flipped twice); else, with no right model to compare
  with, the fix is applied (the file is taken to be the distributed one) with a one-line warning
  saying how to override it. articap.solvers.hand_models finds the subject's right model (the
  "right" of subject.json's "model", MANO_RIGHT in a model folder, or a MANO_RIGHT file beside a
  lone left file); `load_mano(fix_left_shapedirs=None)` compares with `right` or such a sibling file.
  False leaves the file's basis untouched (to replay data fitted with the unfixed left basis).
"""
from __future__ import annotations

import builtins
import io
import pickle
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from articap.capture.formats import safe_pickle
from articap.errors import ModelError

from .lbs import LBSModel

MANO_URL = "https://mano.is.tue.mpg.de"
SMPLX_URL = "https://smpl-x.is.tue.mpg.de"
#: SMPL-X's 55 joints in its order (smplx's JOINT_NAMES): body 0-21, jaw and eyes 22-24, then the left and
#: right hands' 15 joints each in MANO order (index, middle, pinky, ring, thumb; 1 = the knuckle)
_FINGERS = [f"{f}{k}" for f in ("index", "middle", "pinky", "ring", "thumb") for k in (1, 2, 3)]
SMPLX_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle", "right_ankle",
    "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "jaw", "left_eye_smplhf",
    "right_eye_smplhf", *(f"left_{f}" for f in _FINGERS), *(f"right_{f}" for f in _FINGERS))
# fingertip vertices of MANO (both sides), order thumb, index, middle, ring, pinky (as smplx's vertex_ids)
MANO_TIP_VERTICES = np.array([744, 320, 443, 554, 671])


def _where_to_get(path: Path) -> str:
    name = path.name.lower()
    if "smplx" in name or "smpl-x" in name or "smpl_x" in name:
        return (f"the SMPL-X model is licensed: download it from {SMPLX_URL} and point articap at it with "
                "--model PATH")
    return (f"the MANO model is licensed: download it from {MANO_URL} and point articap at it with "
            'subject.json {"model": {"left": ..., "right": ...}} or --model PATH')


def _fail(path: Path, what: str) -> ModelError:
    what = " ".join(str(what).split())  # one line: some unpickling errors span two
    return ModelError(f"{path}: {what}; {_where_to_get(path)}")


# --------------------------------------------------------------------------------------------------
# restricted unpickling of chumpy / scipy objects
# --------------------------------------------------------------------------------------------------

class _ChumpyStandIn:
    """Takes the place of any chumpy class while unpickling; keeps the pickled state."""

    state: dict = {}
    args: tuple = ()

    def __new__(cls, *args, **kwargs):
        obj = object.__new__(cls)
        obj.state = {}
        obj.args = args
        return obj

    def __setstate__(self, state):
        state = safe_pickle.materialise(state)
        self.state = state if isinstance(state, dict) else {"x": state}

    def to_array(self, key: str) -> np.ndarray:
        for name in ("x", "r", "a"):  # Ch keeps its value in x; simple wrappers in a
            if name in self.state:
                value = self.state[name]
                return _to_array(value, key)
        if self.args:
            return _to_array(self.args[0], key)
        raise ValueError(f"{key} is a chumpy expression without a stored value")


class _SparseStandIn:
    """Takes the place of scipy.sparse csc/csr/coo matrices; becomes a dense ndarray."""

    kind = "csc"
    state: dict = {}

    def __new__(cls, *args, **kwargs):
        obj = object.__new__(cls)
        obj.state = {}
        return obj

    def __setstate__(self, state):
        self.state = safe_pickle.materialise(dict(state))

    def to_array(self, key: str) -> np.ndarray:
        s = self.state
        shape = tuple(int(n) for n in s.get("_shape", s.get("shape")))
        data = np.asarray(s["data"], dtype=np.float64)
        if self.kind == "coo":
            out = np.zeros(shape)
            np.add.at(out, (np.asarray(s["row"]), np.asarray(s["col"])), data)
            return out
        indices, indptr = np.asarray(s["indices"]), np.asarray(s["indptr"])
        out = np.zeros(shape)
        major = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
        if self.kind == "csc":
            np.add.at(out, (indices, major), data)
        else:
            np.add.at(out, (major, indices), data)
        return out


def _sparse_class(kind: str):
    return type(f"_Sparse_{kind}", (_SparseStandIn,), {"kind": kind})


_BUILTINS = {"set", "frozenset", "object", "list", "dict", "tuple", "slice", "complex", "int", "float",
             "bytearray", "bytes", "str", "bool", "range"}


class _Py2Array(safe_pickle.ArrayStandIn):
    """numpy array stand-in that also takes Python 2's array bytes, which arrive as latin1 str."""

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 5 and isinstance(state[4], str):
            state = state[:4] + (state[4].encode("latin1"),)
        super().__setstate__(state)


def _py2_scalar(dtype, data=None):
    return safe_pickle.scalar(dtype, data.encode("latin1") if isinstance(data, str) else data)


def _reconstructor(cls, base, state=None):
    """copy_reg._reconstructor, for the stand-ins only (it would call any class's __new__)."""
    if not (isinstance(cls, type) and issubclass(cls, (_ChumpyStandIn, _SparseStandIn))):
        raise pickle.UnpicklingError(f"refusing to rebuild {cls!r} from a model file")
    return cls.__new__(cls)


_NUMPY = {"_reconstruct": _Py2Array, "ndarray": _Py2Array, "scalar": _py2_scalar}


class _ModelUnpickler(safe_pickle.Unpickler):
    """safe_pickle's pure-Python, allow-list unpickler (arrays rebuilt with frombuffer after their
    shape, dtype and byte count agree; a damaged file cannot reach numpy's C __setstate__ or run code),
    plus the chumpy / scipy.sparse stand-ins and the builtins of Python 2 era pickles."""

    def find_class(self, module, name):
        root = module.split(".")[0]
        if root == "chumpy":
            return _ChumpyStandIn
        if module.startswith("scipy.sparse"):
            for kind in ("csc", "csr", "coo"):
                if name == f"{kind}_matrix" or name == f"{kind}_array":
                    return _sparse_class(kind)
            raise pickle.UnpicklingError(f"unsupported scipy object {module}.{name}")
        if root == "numpy" and name in _NUMPY:
            return _NUMPY[name]
        if module in ("copy_reg", "copyreg") and name == "_reconstructor":
            return _reconstructor
        if module in ("__builtin__", "builtins") and name in _BUILTINS:
            return getattr(builtins, name)
        try:
            return super().find_class(module, name)
        except pickle.UnpicklingError:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a model file") from None


def _to_array(value, key: str) -> np.ndarray:
    value = safe_pickle.materialise(value)
    if isinstance(value, (_ChumpyStandIn, _SparseStandIn)):
        return value.to_array(key)
    if hasattr(value, "toarray"):  # a real scipy sparse matrix (cleaned pickles written today)
        return np.asarray(value.toarray())
    return np.asarray(value)


def _read_pickle(path: Path) -> dict:
    data = path.read_bytes()
    if not data:
        raise _fail(path, "empty file")
    try:
        obj = safe_pickle.materialise(_ModelUnpickler(io.BytesIO(data), encoding="latin1").load())
    except safe_pickle.LOAD_ERRORS as exc:  # measured on 20000 damaged MANO-like pickles too: the same types
        raise _fail(path, f"unreadable model pickle ({exc or type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise _fail(path, f"expected a pickled dict of model arrays, found {type(obj).__name__}")
    return {str(k): v for k, v in obj.items()}


def _read_npz(path: Path) -> dict:
    """Arrays of an .npz; object arrays (SMPL-X's joint2num, part2num) are skipped, never unpickled."""
    try:
        out = {}
        with np.load(path, allow_pickle=False) as z:
            for k in z.files:
                try:
                    out[k] = z[k]
                except ValueError:  # an object array: would need pickle
                    continue
        return out
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise _fail(path, f"unreadable .npz ({exc})") from None


def read_model_arrays(path) -> dict:
    """The raw arrays of a model file (.pkl or .npz) as a dict of ndarrays (sparse made dense).

    Raises ModelError naming the file (and where to get the licensed model) if it is missing or unreadable.
    """
    path = Path(path)
    if not path.is_file():
        raise _fail(path, "not found" if not path.exists() else "not a file")
    suffix = path.suffix.lower()
    raw = _read_npz(path) if suffix == ".npz" else _read_pickle(path)
    out = {}
    for key, value in raw.items():
        if isinstance(value, (str, bytes, int, float)) or value is None:
            out[key] = value
            continue
        try:
            out[key] = _to_array(value, key)
        except (ValueError, KeyError, TypeError) as exc:
            raise _fail(path, f"cannot read {key!r} ({exc})") from None
    return out


def _need(path: Path, arrays: dict, key: str, ndim: int) -> np.ndarray:
    if key not in arrays:
        raise _fail(path, f"no {key!r} array (not a MANO/SMPL-X model file?)")
    a = np.asarray(arrays[key])
    if a.ndim != ndim:
        raise _fail(path, f"{key!r} has shape {a.shape}, expected {ndim} dimensions")
    return a


def _parents_from_kintree(path: Path, kintree: np.ndarray) -> np.ndarray:
    kintree = np.asarray(kintree, dtype=np.int64)
    if kintree.ndim != 2 or kintree.shape[0] != 2:
        raise _fail(path, f"kintree_table has shape {kintree.shape}, expected (2, J)")
    index = {int(i): k for k, i in enumerate(kintree[1])}
    parents = np.array([index.get(int(p), -1) for p in kintree[0]], dtype=np.int64)
    parents[0] = -1
    return parents


def _hand_side(v_template: np.ndarray, J_regressor: np.ndarray) -> str:
    """MANO's right hand points its fingers along -x (wrist joint 0 -> middle MCP joint 4)."""
    J = J_regressor @ v_template
    return "right" if J[4, 0] - J[0, 0] < 0 else "left"


def _wrong_side(path: Path, found: str, side: str) -> ModelError:
    return ModelError(f"{path}: holds a {found} hand, but it was given as the {side} hand (for both hands "
                      "give a folder holding MANO_LEFT.pkl and MANO_RIGHT.pkl, or subject.json "
                      '{"model": {"left": ..., "right": ...}})')


def _sibling_right(path: Path) -> Path | None:
    """A right-hand MANO file beside a left one (MANO_RIGHT.pkl / .npz), or None."""
    for name in ("MANO_RIGHT.pkl", "MANO_RIGHT.npz", "mano_right.pkl", "mano_right.npz"):
        p = path.with_name(name)
        if p.is_file() and p != path:
            return p
    return None


#: how to decide the left-hand fix by hand, for the messages
FIX_HINT = 'set "fix_left_shapedirs": true (negate) or false (keep) in subject.json to decide it'


@dataclass(frozen=True)
class LeftShapedirsFix:
    """Whether a left MANO model's shapedirs x rows were negated, and why: "override" (the subject's
    explicit "fix_left_shapedirs"), "compared with <right model file>", or "heuristic" (nothing to
    compare with: the file is taken to be the distributed MANO_LEFT.pkl)."""

    applied: bool
    why: str

    def to_dict(self) -> dict:
        """The JSON of sequence.json's "left_shapedirs_fix"."""
        return {"applied": bool(self.applied), "why": str(self.why)}


def decide_left_fix(left: dict, right: dict | None = None, *, override: bool | None = None,
                    left_name: str = "the left hand model", right_name: str = "the right hand model") -> LeftShapedirsFix:
    """Whether the left model's shapedirs need the fix (their x rows negated), see the module docstring.

    left, right : the arrays of the left model and of the subject's right model (None: no right model);
        only "shapedirs" (V, 3, S) is used
    override : True / False decide it (subject.json "fix_left_shapedirs"); None: compare, else the heuristic
    left_name, right_name : the files, for the warning and the reason recorded
    """
    if override is not None:
        if not isinstance(override, (bool, np.bool_)):
            raise ModelError(f"{left_name}: fix_left_shapedirs must be True, False or None, got {override!r}")
        return LeftShapedirsFix(bool(override), "override")
    ls = np.asarray(left["shapedirs"], dtype=np.float64)
    if right is None:
        reason = "no right hand model to compare its shapedirs with"
    else:
        rs = np.asarray(right.get("shapedirs"), dtype=np.float64)
        if ls.ndim == 3 and rs.ndim == 3 and rs.shape[:2] == ls.shape[:2]:
            k = min(ls.shape[2], rs.shape[2])
            lx, rx = ls[:, 0, :k], rs[:, 0, :k]
            # ARCTIC's test (fix when sum |left x - right x| < 1), made scale-free: the distributed left file
            # repeats the right hand's x rows (agree 0), a mirrored one negates them (oppose 0)
            agree, oppose = np.abs(lx - rx).sum(), np.abs(lx + rx).sum()
            return LeftShapedirsFix(bool(agree < oppose), f"compared with {right_name}")
        reason = f"the right hand model {right_name} has shapedirs {rs.shape}, not comparable with {ls.shape}"
    warnings.warn(f"{left_name}: {reason}: its x rows are negated, taking it for the distributed MANO_LEFT.pkl; "
                  f"{FIX_HINT}", stacklevel=2)
    return LeftShapedirsFix(True, "heuristic")


def right_model_arrays(path, *, for_left=None) -> dict:
    """The arrays of a right-hand model file read to decide a left file's fix; a ModelError when it is
    unreadable or holds a left hand (the message says how to decide the fix without it)."""
    path = Path(path)
    why = (f" (read to decide the shapedirs fix of {for_left}; {FIX_HINT})" if for_left is not None else "")
    try:
        r = read_model_arrays(path)
        v, J_reg = _need(path, r, "v_template", 2), _need(path, r, "J_regressor", 2)
        side = _hand_side(v.astype(np.float64), J_reg.astype(np.float64)) if J_reg.shape[1] == v.shape[0] else None
    except ModelError as e:
        raise ModelError(f"{e}{why}") from None
    if side == "left":
        raise ModelError(f"{_wrong_side(path, 'left', 'right')}{why}")
    return r


def mano_left_fix(path, right=None, *, override: bool | None = None, arrays: dict | None = None) -> LeftShapedirsFix:
    """The fix decision for the left MANO file `path` against the right-hand file `right` (None: a MANO_RIGHT
    file beside it, if any; else the heuristic). arrays : the left file's arrays when already read."""
    path = Path(path)
    if override is not None:
        return decide_left_fix({}, override=override, left_name=str(path))
    a = arrays if arrays is not None else read_model_arrays(path)
    _need(path, a, "shapedirs", 3)
    v, J_reg = _need(path, a, "v_template", 2), _need(path, a, "J_regressor", 2)
    if J_reg.shape[1] == v.shape[0] and _hand_side(v.astype(np.float64), J_reg.astype(np.float64)) == "right":
        raise _wrong_side(path, "right", "left")
    right = Path(right) if right is not None else _sibling_right(path)
    r = right_model_arrays(right, for_left=path) if right is not None else None
    return decide_left_fix(a, r, left_name=str(path), right_name=str(right))


def _skinning_arrays(path: Path, a: dict):
    """The arrays every SMPL-family file holds, as float64 / int64 with their dimensions checked."""
    return (_need(path, a, "v_template", 2).astype(np.float64),
            _need(path, a, "shapedirs", 3).astype(np.float64),
            _need(path, a, "posedirs", 3).astype(np.float64),
            _need(path, a, "J_regressor", 2).astype(np.float64),
            _need(path, a, "weights", 2).astype(np.float64),
            _need(path, a, "f", 2).astype(np.int64),
            _parents_from_kintree(path, _need(path, a, "kintree_table", 2)))


def _model(path: Path, **arrays) -> LBSModel:
    """LBSModel(**arrays), its consistency errors naming the file."""
    try:
        return LBSModel(**arrays)
    except ModelError as e:
        raise ModelError(f"{path}: {e}") from None


def load_mano(path, side: str | None = None, *, flat_hand_mean: bool = True, n_shape: int = 10,
              fix_left_shapedirs: bool | None = None, right=None) -> LBSModel:
    """A MANO hand from MANO_RIGHT.pkl / MANO_LEFT.pkl (chumpy pickle), a cleaned .pkl or an .npz.

    side : "right", "left" or None (read from the geometry: the right hand's fingers point along -x);
           a file holding the other hand is a ModelError
    flat_hand_mean : True -> pose_mean zero; False -> pose_mean = [0, 0, 0, hands_mean]
    n_shape : number of shape components kept (MANO has 10)
    fix_left_shapedirs : see the module docstring (None = decided by mano_left_fix)
    right : for a left file with fix_left_shapedirs None, the right-hand file to compare with (None: a
           MANO_RIGHT file beside it, else the heuristic with a warning)
    """
    path = Path(path)
    a = read_model_arrays(path)
    v, shapedirs, posedirs, J_reg, weights, faces, parents = _skinning_arrays(path, a)
    if v.shape[1] != 3 or J_reg.shape[1] != v.shape[0]:
        raise _fail(path, f"v_template {v.shape} and J_regressor {J_reg.shape} do not fit")
    found = _hand_side(v, J_reg)
    if side is not None and side != found:
        raise _wrong_side(path, found, side)
    if found == "left":
        fix = fix_left_shapedirs
        if fix is None:
            fix = mano_left_fix(path, right, arrays=a).applied
        elif not isinstance(fix, (bool, np.bool_)):
            raise ModelError(f"{path}: fix_left_shapedirs must be True, False or None, got {fix!r}")
        if fix:
            shapedirs = shapedirs.copy()
            shapedirs[:, 0, :] *= -1.0
    J = J_reg.shape[0]
    pose_mean = np.zeros(3 * J)
    if not flat_hand_mean:
        if "hands_mean" not in a:
            raise _fail(path, "flat_hand_mean=False needs 'hands_mean', which the file lacks")
        hm = np.asarray(a["hands_mean"], dtype=np.float64).reshape(-1)
        if hm.size != 3 * (J - 1):
            raise _fail(path, f"hands_mean has {hm.size} numbers, expected {3 * (J - 1)}")
        pose_mean[3:] = hm
    tips = MANO_TIP_VERTICES if v.shape[0] == 778 else np.zeros(0, dtype=np.int64)
    return _model(path, v_template=v, shapedirs=shapedirs[:, :, :n_shape], posedirs=posedirs, J_regressor=J_reg,
                    weights=weights, parents=parents, faces=faces, tip_vertices=tips, pose_mean=pose_mean,
                    name=f"mano:{path.name}", side=found)


def load_smplx(path, *, n_shape: int = 10) -> LBSModel:
    """An SMPL-X body from SMPLX_NEUTRAL.npz (or MALE / FEMALE): 55 joints, no fingertip joints.

    shapedirs holds 300 shape then 100 expression components; the first n_shape (<= 300) are kept.
    pose_mean is zero (hand poses in full axis-angle, flat hands).
    """
    path = Path(path)
    a = read_model_arrays(path)
    v, shapedirs, posedirs, J_reg, weights, faces, parents = _skinning_arrays(path, a)
    n_body = min(shapedirs.shape[2], 300)
    if n_shape > n_body:
        raise _fail(path, f"n_shape={n_shape} asked, the file has {n_body} shape components")
    J = J_reg.shape[0]
    return _model(path, v_template=v, shapedirs=shapedirs[:, :, :n_shape], posedirs=posedirs, J_regressor=J_reg,
                    weights=weights, parents=parents, faces=faces, tip_vertices=np.zeros(0, dtype=np.int64),
                    pose_mean=np.zeros(3 * J), name=f"smplx:{path.name}", side=None,
                    joint_names=SMPLX_JOINT_NAMES if J == len(SMPLX_JOINT_NAMES) else ())
