"""The open body: a whole-body LBS model with fingers from the CC0 MakeHuman / MPFB2 assets (no licence,
no torch), the default body as the open hand is the default hand.

Built at load time (once per process, `open_body` is cached) from the vendored raw assets in
solvers/data/open_body/ (the base mesh, the standard rig and its skinning weights, the adult macro
targets; see that folder's README and vendor.py), by articap.solvers.mpfb's readers.

* frame: metres, Z up, the body facing -Y, its left on +X (the captures are Vicon's, Z up, so an identity
  root rotation stands the body upright in them; MakeHuman's decimetres, Y up, facing +Z are rotated by
  +90 degrees about X, as anny and Blender do). Rest pose: MakeHuman's A pose (arms ~45 degrees down).
* mesh: the base mesh's "body" group only (helper geometry, eyes, teeth, tongue, clothes helpers
  dropped): 13 380 vertices, 26 756 triangles (its quads split), closed except the eye sockets and mouth.
* joints (54, JOINT_NAMES): pelvis, five spine joints, neck, head; per side hip, knee, ankle; collar
  (clavicle.*), scapula (shoulder01.*), shoulder (upperarm01.*), elbow (lowerarm01.*), wrist; and 15
  finger joints a hand in MANO's order: index 1-3, middle 1-3, pinky 1-3, ring 1-3, thumb 1-3, where
  MPFB's finger2-*, finger3-*, finger5-*, finger4-*, finger1-* bones are index, middle, pinky, ring,
  thumb and "1" is the bone's head nearest the palm (the thumb's 1 is its CMC joint: MPFB's finger1-1 is
  the thumb metacarpal, as MANO's thumb1). MPFB bones not kept give their skinning weights to their
  nearest kept ancestor: twist bones (upperarm02, lowerarm02, upperleg02, lowerleg02) to the limb
  joint above them, metacarpals to the wrist, toes to the ankle, neck02/03 to the neck, breasts to the
  top spine joint, pelvis.* and the rig's root to the pelvis, every face bone (jaw, eyes, tongue,
  expression bones) to the head: the face stays at rest.
* tip_vertices: 10 surface vertices, the left hand's fingertips then the right's, each in the order
  thumb, index, middle, ring, pinky (joints J..J+9 of lbs.forward).
* J_regressor: each row reproduces the rig's own joint (the mean of its MPFB joint-cube vertices, helper
  geometry that the targets move; the thoracic and lumbar ones moved deeper, see _DEEP_SPINE) from the
  256 body vertices nearest to it: exactly at the mean shape, and along the shape directions to 2.3 mm
  at one standard deviation (see _regressor), so the joints follow shape as MakeHuman's do.
* shape: up to 20 principal components of the adult macro shapes (the population of POPULATION),
  coefficient 1 = one standard deviation of that population, its sign chosen so that +1 enlarges the
  body; v_template is the population mean (1.665 m tall). What each coefficient does (largest vertex
  move at +1, and its correlation with the macro settings over the population):
    0  stature: +110 mm taller (height r = 0.91, gender 0.37), shoulders and hips scale with it
    1  sex: 19 mm; male build (gender r = 0.86), broader shoulders, flatter chest
    2  proportions: 14 mm; uncommon vs ideal proportions (r = -0.82), some weight (0.38)
    3  girth: 17 mm; body weight (r = 0.72) and proportions (0.45): belly, thighs, upper arms
    4  muscularity: 9 mm; less muscle (muscle r = -0.78), some weight (-0.38)
    5-9  3-6 mm each; the mixed muscle-by-weight terms of the macro targets
  The PCA reproduces macro settings drawn from the population to 1.3 mm RMS vertex error on average
  (3.4 mm at worst in 20 draws) with 10 coefficients (tests/test_open_body.py).
  `phenotype_shape(...)` gives the coefficients of a macro setting (gender, muscle, ...).
* no pose correctives (posedirs has P = 0); pose_mean is zero.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from articap.errors import ModelError

from . import mpfb
from .lbs import LBSModel

DATA = Path(__file__).resolve().parent / "data" / "open_body"
N_SHAPE_MAX = 20
_TO_METRES_Z_UP = 0.1 * np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # Rx(+90 deg) of decimetres

#: the population the shape space is the PCA of: each macro value uniform on [low, high] (MakeHuman
#: units 0..1, 0.5 neutral), race an equal mix, age 0.5 (25 years: the vendored targets are the young
#: adult ones). Height 0.3-0.65 spans 1.45-1.84 m for a woman (gender 0) and 1.58-1.98 m for a man
#: (at 0.5: 1.59 and 1.73 m); MakeHuman's 0 and 1 are 1.22 m and 2.45 m, beyond adults.
POPULATION = {"gender": (0.0, 1.0), "age": (0.5, 0.5), "muscle": (0.0, 1.0), "weight": (0.0, 1.0),
              "height": (0.3, 0.65), "proportions": (0.0, 1.0)}
N_SAMPLES = 4000

_FINGER_BONES = {"index": "finger2", "middle": "finger3", "pinky": "finger5", "ring": "finger4", "thumb": "finger1"}
_MANO_FINGERS = ("index", "middle", "pinky", "ring", "thumb")
_TIP_ORDER = ("thumb", "index", "middle", "ring", "pinky")


def _joint_table() -> list[tuple[str, str]]:
    """[(articap joint name, MPFB bone)] in model order (every parent before its children)."""
    rows = [("pelvis", "root"), ("spine1", "spine05"), ("spine2", "spine04"), ("spine3", "spine03"),
            ("spine4", "spine02"), ("spine5", "spine01"), ("neck", "neck01"), ("head", "head")]
    for side, s in (("left", "L"), ("right", "R")):
        rows += [(f"{side}_hip", f"upperleg01.{s}"), (f"{side}_knee", f"lowerleg01.{s}"), (f"{side}_ankle", f"foot.{s}")]
    for side, s in (("left", "L"), ("right", "R")):
        rows += [(f"{side}_collar", f"clavicle.{s}"), (f"{side}_scapula", f"shoulder01.{s}"),
                 (f"{side}_shoulder", f"upperarm01.{s}"), (f"{side}_elbow", f"lowerarm01.{s}"),
                 (f"{side}_wrist", f"wrist.{s}")]
    for side, s in (("left", "L"), ("right", "R")):
        rows += [(f"{side}_{f}{k}", f"{_FINGER_BONES[f]}-{k}.{s}") for f in _MANO_FINGERS for k in (1, 2, 3)]
    return rows


JOINTS = _joint_table()
JOINT_NAMES = tuple(n for n, _ in JOINTS)
LEFT_WRIST, RIGHT_WRIST = JOINT_NAMES.index("left_wrist"), JOINT_NAMES.index("right_wrist")
#: the 15 finger joints of each hand, in MANO order (MANO joints 1..15; MANO's joint 0 is the wrist)
LEFT_FINGERS = np.arange(JOINT_NAMES.index("left_index1"), JOINT_NAMES.index("left_index1") + 15)
RIGHT_FINGERS = np.arange(JOINT_NAMES.index("right_index1"), JOINT_NAMES.index("right_index1") + 15)
# MPFB's thoracic and lumbar joint cubes sit 2-4 cm under the back skin and do not follow the weight
# targets, so a thin body's back passes them: these joints are taken halfway between the cube and the
# middle of the trunk (the mean of its midline skin, front and back, at the cube's height), ~6 cm deep
_DEEP_SPINE = ("spine2", "spine3", "spine4", "spine5")
# the root bone's own head is a ground vertex; the pelvis pivots at the pelvis joint cube
_HEAD_OVERRIDE = {"root": {"strategy": "CUBE", "cube_name": "joint-pelvis"}}


@dataclass(frozen=True, eq=False)
class ShapeSpace:
    """How macro settings map to the shape coefficients (kept to answer `phenotype_shape`).

    names : (K,) target names ; mean : (K,) mean target weights of the population
    directions : (K, S) target weights per unit shape coefficient ; gram : (K, K) inner products of the
    targets over the body's vertices (m^2) ; variance : (S,) m^2 per component ; anchors : macro.json's
    """

    names: tuple
    mean: np.ndarray
    directions: np.ndarray
    gram: np.ndarray
    variance: np.ndarray
    anchors: dict


def _ids(spec: dict, groups: dict, src) -> np.ndarray:
    """Vertex ids whose mean is a bone end (the rig's CUBE / VERTEX / MEAN strategies)."""
    kind = spec.get("strategy")
    if kind == "CUBE":
        if spec.get("cube_name") not in groups:
            raise ModelError(f"{src}: joint cube {spec.get('cube_name')!r} is not a vertex group")
        return np.concatenate([np.arange(a, b + 1) for a, b in groups[spec["cube_name"]]])
    if kind == "VERTEX":
        return np.array([int(spec["vertex_index"])])
    if kind == "MEAN":
        return np.asarray(spec["vertex_indices"], dtype=np.int64)
    raise ModelError(f"{src}: unknown joint strategy {kind!r}")


def _kept_ancestor(rig: dict, src) -> dict[str, int]:
    """{MPFB bone: index of the kept joint it belongs to (itself or its nearest kept ancestor)}."""
    kept = {bone: j for j, (_, bone) in enumerate(JOINTS)}
    out = {}
    for bone in rig:
        b, seen = bone, 0
        while b not in kept:
            b = rig[b].get("parent") or ""
            seen += 1
            if not b or b not in rig or seen > len(rig):
                raise ModelError(f"{src}: bone {bone} has no kept ancestor (is {JOINTS[0][1]!r} the root?)")
        out[bone] = kept[b]
    return out


def _parents(rig: dict, src) -> np.ndarray:
    anc = _kept_ancestor(rig, src)
    return np.array([-1] + [anc[rig[bone]["parent"]] for _, bone in JOINTS[1:]])


def _sample_macros(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {k: rng.uniform(lo, hi, n) for k, (lo, hi) in POPULATION.items()}


def _regressor(v_full, dirs_full, body, centres, support=256, ridge=1e-6):
    """(J, len(body)) rows that give each rig joint (centres: (vertex ids, weights summing to 1)) from the
    `support` body vertices nearest to it: exact at the mean shape (sum 1, affine), and along the shape
    directions dirs_full (N, 3, S) as closely as a ridge of `ridge` (per unit weight squared, m^2) towards
    those rest-exact weights allows: 2.3 mm at one standard deviation of the first component, 4.6 mm at
    two (the rig's joint cubes follow shape less smoothly than any local mean of skin vertices can)."""
    vb = v_full[body]
    R = np.zeros((len(centres), len(body)))
    for j, (ids, wc) in enumerate(centres):
        c, cd = wc @ v_full[ids], np.einsum("i,ics->cs", wc, dirs_full[ids])  # (3,), (3, S)
        d = np.linalg.norm(vb - c, axis=1)
        near = np.argpartition(d, support)[:support]
        r0 = 1.0 / np.maximum(d[near], 1e-4)
        r0 /= r0.sum()
        Ar = np.concatenate([vb[near].T, np.ones((1, support))])  # rest position and sum, exactly
        r0 = r0 + np.linalg.lstsq(Ar, np.concatenate([c, [1.0]]) - Ar @ r0, rcond=None)[0]
        Ad = dirs_full[body[near]].reshape(support, -1).T  # (3 S, k)
        null = np.linalg.qr(Ar.T, mode="complete")[0][:, 4:]  # moves that keep the rest constraints
        H = null.T @ (Ad.T @ Ad + ridge * np.eye(support)) @ null
        R[j, near] = r0 + null @ np.linalg.solve(H, null.T @ (Ad.T @ (cd.reshape(-1) - Ad @ r0)))
    return R


def _tips(v, weights, joints, parents) -> np.ndarray:
    """Fingertip vertices: on each distal phalanx, the vertex farthest along the bone (joint 3 onward)."""
    out = []
    for side in ("left", "right"):
        for f in _TIP_ORDER:
            j3 = JOINT_NAMES.index(f"{side}_{f}3")
            axis = joints[j3] - joints[parents[j3]]
            cand = np.flatnonzero(weights[:, j3] > 0.5)
            out.append(int(cand[np.argmax((v[cand] - joints[j3]) @ axis)]))
    return np.array(out, dtype=np.int64)


#: the files the open body is built from: its cache entry's key (articap.solvers.model_cache)
_SOURCES = (DATA / "mpfb2.tar.xz", DATA / "macro_targets.npz.xz", Path(__file__), Path(mpfb.__file__))


@lru_cache(maxsize=1)
def _build():
    """(v, shapedirs, J_regressor, weights, parents, faces, tips, ShapeSpace), from the user's cache folder
    when an earlier process built them from the same assets and code, else built (_construct) and kept."""
    import json

    from .model_cache import cached_arrays, source_key

    def build():
        v, dirs, J_reg, W, parents, faces, tips, space = _construct()
        jr, jc = np.nonzero(J_reg)
        wr, wc = np.nonzero(W)   # both sparse: 2 % and 0.3 % non-zero
        return {"v": v, "dirs": dirs, "J_reg_rc": np.stack([jr, jc]), "J_reg_val": J_reg[jr, jc],
                "W_rc": np.stack([wr, wc]), "W_val": W[wr, wc], "parents": parents, "faces": faces, "tips": tips,
                "space_names": np.array(space.names, dtype=str), "space_mean": space.mean,
                "space_directions": space.directions, "space_gram": space.gram, "space_variance": space.variance,
                "space_anchors": np.array(json.dumps(space.anchors))}

    a = cached_arrays("open_body", source_key(*_SOURCES), build)
    V, J = len(a["v"]), len(a["parents"])
    J_reg, W = np.zeros((J, V)), np.zeros((V, J))
    J_reg[tuple(a["J_reg_rc"])] = a["J_reg_val"]
    W[tuple(a["W_rc"])] = a["W_val"]
    anchors = {k: [tuple(x) for x in rows] for k, rows in json.loads(str(a["space_anchors"])).items()}
    space = ShapeSpace(tuple(str(n) for n in a["space_names"]), a["space_mean"], a["space_directions"],
                       a["space_gram"], a["space_variance"], anchors)
    return (a["v"], a["dirs"], J_reg, W, a["parents"].astype(np.int64), a["faces"].astype(np.int64),
            a["tips"].astype(np.int64), space)


def _construct():
    """The open body's arrays built from the vendored assets (the module docstring)."""
    assets = mpfb.Assets(DATA / "mpfb2.tar.xz", DATA / "macro_targets.npz.xz")
    src_obj, src_rig = f"{assets.raw}:3dobjs/base.obj", f"{assets.raw}:rigs/standard/rig.default.json"
    src_w = f"{assets.raw}:rigs/standard/weights.default.json"
    v_dm, faces_by_group = mpfb.parse_obj(assets.text("3dobjs/base.obj"), src_obj)
    groups = assets.json("mesh_metadata/basemesh_vertex_groups.json")
    rig = assets.json("rigs/standard/rig.default.json")
    rig = rig.get("bones", rig)
    wjson = assets.json("rigs/standard/weights.default.json").get("weights", {})
    anchors = mpfb.macro_anchors(assets.json("targets/macrodetails/macro.json"), f"{assets.raw}:macro.json")
    targets = assets.macro_targets()
    if "body" not in faces_by_group or "body" not in groups:
        raise ModelError(f"{src_obj}: no 'body' group")
    body = np.concatenate([np.arange(a, b + 1) for a, b in groups["body"]])
    N = len(v_dm)

    # the targets as a dense (K, N, 3) array, metres, Z up
    names = tuple(sorted(targets))
    B = np.zeros((len(names), N, 3))
    for k, n in enumerate(names):
        ids, off = targets[n]
        if ids.size and ids.max() >= N:
            raise ModelError(f"{assets.targets}: target {n} refers to vertex {ids.max()}, the mesh has {N}")
        B[k, ids] = off @ _TO_METRES_Z_UP.T
    v_full = v_dm @ _TO_METRES_Z_UP.T

    # PCA of the population's body shapes, in target-weight space (the shapes lie in the targets' span)
    rng = np.random.default_rng(0)
    try:
        C = mpfb.target_weights(names, _sample_macros(rng, N_SAMPLES), anchors)
    except ValueError as exc:
        raise ModelError(f"{assets.targets}: {exc}") from None
    mean = C.mean(0)
    Bb = B[:, body].reshape(len(names), -1)
    G = Bb @ Bb.T
    d, P = np.linalg.eigh(G)
    keep = d > d.max() * 1e-12
    P, d = P[:, keep], d[keep]
    L = P * np.sqrt(d)
    Cc = C - mean
    M = L.T @ (Cc.T @ Cc / len(C)) @ L
    lam, E = np.linalg.eigh(M)
    order = np.argsort(lam)[::-1][:N_SHAPE_MAX]
    lam, E = lam[order], E[:, order]
    directions = (P / np.sqrt(d)) @ E * np.sqrt(lam)  # (K, S): one standard deviation each
    v_full = v_full + np.einsum("k,knc->nc", mean, B)
    dirs_full = (B.reshape(len(names), -1).T @ directions).reshape(N, 3, -1)  # (N, 3, S)
    # sign: +1 makes the body bigger (its displacement points away from the body's centroid)
    vb = v_full[body]
    sign = np.sign(np.einsum("nc,ncs->s", vb - vb.mean(0), dirs_full[body]))
    directions, dirs_full = directions * sign, dirs_full * sign

    # skinning weights, merged onto the kept joints
    anc = _kept_ancestor(rig, src_rig)
    J = len(JOINTS)
    W = np.zeros((N, J))
    for bone, rows in wjson.items():
        if bone not in anc:
            raise ModelError(f"{src_w}: weights for bone {bone!r}, which the rig lacks")
        a = np.asarray(rows, dtype=np.float64).reshape(-1, 2)
        if a.size and (a[:, 0].min() < 0 or a[:, 0].max() >= N or not np.isfinite(a).all()):
            raise ModelError(f"{src_w}: bone {bone} has weights outside the mesh's vertices or not finite")
        ids = a[:, 0].astype(np.int64)
        if len(np.unique(ids)) != len(ids):
            raise ModelError(f"{src_w}: bone {bone} lists a vertex twice")
        W[ids, anc[bone]] += a[:, 1]
    W = W[body]
    s = W.sum(1, keepdims=True)
    if np.any(s <= 0):
        raise ModelError(f"{src_w}: {int(np.sum(s <= 0))} body vertices have no skinning weight")
    W /= s

    centres = []
    for name, bone in JOINTS:
        ids = _ids(_HEAD_OVERRIDE.get(bone, rig[bone]["head"]), groups, src_rig)
        c = np.full(len(ids), 1.0 / len(ids))
        if name in _DEEP_SPINE:  # halfway to the middle of the trunk's midline slice (see _DEEP_SPINE)
            z = v_full[ids, 2].mean()
            sl = body[(np.abs(v_full[body, 2] - z) < 0.015) & (np.abs(v_full[body, 0]) < 0.04)]
            ids, c = np.concatenate([ids, sl]), np.concatenate([c / 2, np.full(len(sl), 0.5 / len(sl))])
        centres.append((ids, c))
    J_reg = _regressor(v_full, dirs_full, body, centres)
    # the body's own vertex numbering: body ids are 0..n-1 in the base mesh, so the faces keep theirs
    remap = np.full(N, -1)
    remap[body] = np.arange(len(body))
    faces = remap[mpfb.triangulate(faces_by_group["body"])]
    if np.any(faces < 0):
        raise ModelError(f"{src_obj}: the body group's faces use vertices outside the body")
    v = v_full[body]
    tri = v[faces]
    if np.einsum("fi,fi->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) < 0:  # outward normals
        faces = faces[:, ::-1].copy()
    parents = _parents(rig, src_rig)
    joints = J_reg @ v
    tips = _tips(v, W, joints, parents)
    space = ShapeSpace(names, mean, directions, G, lam, anchors)
    return v, dirs_full[body], J_reg, W, parents, faces, tips, space


def open_body(n_shape: int = 10) -> LBSModel:
    """The open body (see the module docstring): metres, Z up, 54 joints, n_shape (<= 20) coefficients."""
    if not 0 <= n_shape <= N_SHAPE_MAX:
        raise ModelError(f"open body: n_shape={n_shape}, expected 0..{N_SHAPE_MAX}")
    return _model(n_shape)


@lru_cache(maxsize=4)
def _model(n_shape: int) -> LBSModel:
    v, dirs, J_reg, W, parents, faces, tips, _ = _build()
    arrays = dict(v_template=v, shapedirs=dirs[:, :, :n_shape].copy(), posedirs=np.zeros((len(v), 3, 0)),
                  J_regressor=J_reg, weights=W, parents=parents, faces=faces, tip_vertices=tips,
                  pose_mean=np.zeros(3 * len(parents)))
    for a in arrays.values():
        a.setflags(write=False)  # shared by every caller: cached
    return LBSModel(**arrays, name="open-body", side=None, joint_names=JOINT_NAMES)


def shape_space() -> ShapeSpace:
    """The macro-to-coefficient map of the open body's shape space (see ShapeSpace)."""
    return _build()[7]


def phenotype_shape(n_shape: int = 10, **macros) -> tuple[np.ndarray, float]:
    """Shape coefficients (n_shape,) nearest to a MakeHuman macro setting, and the RMS vertex distance
    (metres) between that setting's body and the coefficients' body.

    macros : gender (0 female .. 1 male), muscle, weight, height, proportions (each 0 .. 1, 0.5 is
             MakeHuman's neutral; unspecified ones are 0.5); age is 25 years (the vendored targets)
    """
    space = shape_space()
    known = set(POPULATION) - {"age"}
    unknown = set(macros) - known
    if unknown:
        raise ModelError(f"open body: unknown macro setting(s) {sorted(unknown)}; known {sorted(known)}")
    vals = {k: np.atleast_1d(np.asarray(macros.get(k, 0.5), dtype=np.float64)) for k in POPULATION}
    c = mpfb.target_weights(space.names, vals, space.anchors)[0] - space.mean
    Dk = space.directions[:, :n_shape]
    beta = (Dk.T @ space.gram @ c) / space.variance[:n_shape]  # the directions are orthogonal
    r = c - Dk @ beta
    n_body = open_body(0).n_vertices
    return beta, float(np.sqrt(max(r @ space.gram @ r, 0.0) / n_body))
