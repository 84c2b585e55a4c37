"""Mesh exports of a solved-sequence folder: per-frame PLY meshes and one animated glTF 2.0 binary (GLB).

`write_ply_frames` writes one PLY per frame holding the posed hands, object parts and, when the folder has a
body.npz, the posed body mesh (`body_vertices`: its model's forward pass at the fitted pose, shape and
translation; vertex colours tell them apart; an invalid entity is left out of its frame, a frame with nothing
valid is not written).

`write_glb` writes the whole sequence as one small animated GLB that Blender and browser glTF viewers
play, written by hand (JSON chunk + binary chunk; trimesh's GLB export has no animation):

* object parts are rigid: one node each holding the canonical part mesh, animated by rotation
  (quaternion) and translation channels;
* hands are glTF skins: the rest mesh is the subject's shaped template (v_template + shapedirs beta),
  one node per joint in the model's tree (static rest offset, animated rotation; the root also animated
  translation), inverse bind matrices of the shaped rest joints, JOINTS_0 / WEIGHTS_0 from the model's
  LBS weights (the top 4 per vertex, renormalised). A viewer then skins exactly as articap.solvers.lbs
  does EXCEPT for the pose-corrective blendshapes (posedirs), which glTF cannot drive from joint
  rotations: they are not in the GLB. The open hand has none (error: float32 rounding, measured 0.0001
  mm on tests/test_mesh_exports.py's sequence); MANO's move vertices by up to a few mm in strong flexion. The
  file's asset.extras.pose_correctives_max_mm states the largest corrective offset dropped for the
  sequence, an upper bound of the skinned error it causes (skinning rotations do not stretch), and
  asset.extras.top4_weight_dropped the largest skinning weight the top-4 rule dropped;
* the body (body.npz) is a glTF skin as the hands are, on its model's shaped template (the open body: 54
  joint nodes named body_<joint>, 13 380 vertices; it has no pose correctives, so the viewer's skinning is
  articap's to float32 rounding), keyed at the same keyframes as the hands;
* markers (markers.npz) are small spheres, one node each with a translation channel, coloured as the
  object's, the hands' or the body's (body.npz's body_labels); a marker neither seen nor filled in a frame
  is scaled to 0 there;
* an invalid frame of an entity scales its node (a hand: its root joint) to 0; scale channels use STEP
  interpolation with keys only where visibility changes, so they cost almost nothing.

Keyframes are the capture's frames (or every k-th of them for `rate`), times in seconds from the first
frame, so the animation plays in real time. Measured (bench/bench_exports.py: 2800 frames, two hands, a
two-part object, 56 markers): 3.8 MB with every frame a key, 1.1 MB at 30 Hz keyframes, 0.1 s to write.
tests/test_mesh_exports.py checks the file with the Khronos validator and plays it with three.js.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from articap import __version__
from articap.errors import ArticapError

MARKERS_NPZ = "markers.npz"
#: RGBA 0..1 of each entity, the same in the PLY vertex colours and the GLB materials
COLOURS = {"base": (0.45, 0.58, 0.78, 1.0), "moving": (0.92, 0.56, 0.22, 1.0), "left": (0.86, 0.67, 0.55, 1.0),
           "right": (0.80, 0.60, 0.50, 1.0), "object marker": (0.10, 0.75, 0.30, 1.0),
           "hand marker": (0.85, 0.15, 0.55, 1.0), "body": (0.70, 0.70, 0.66, 1.0),
           "body marker": (0.20, 0.45, 0.90, 1.0)}
MARKER_RADIUS_M = 0.004
_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


# -- what both exports pose ------------------------------------------------------------------------

def hand_vertices(track, rows) -> np.ndarray:
    """(n, V, 3) posed vertices, metres, of a HandTrackData (articap.pipelines.files.sequence_folder) at `rows`, NaN
    in invalid frames. HandTrackData.vertices() poses every frame at once; this poses only the rows asked
    for, in chunks (HandTrackData.vertices_at), so a few stills of a long capture stay cheap."""
    return track.vertices_at(rows)


def body_mesh(seq) -> tuple | None:
    """(model, body.npz arrays) of a sequence folder with a body.npz, None without one. The model is the one
    body.npz names (body_model_spec: "open" or a model file, relative to the subject folder when not absolute)."""
    from articap.pipelines.files.body_file import read_body
    from articap.solvers.body_models import load_body_model

    body = read_body(seq.folder, absent_ok=True)
    if body is None:
        return None
    spec = str(body["body_model_spec"])
    if spec.strip().lower() != "open" and not Path(spec).is_absolute() and seq.subject_dir is not None:
        spec = str(Path(seq.subject_dir) / spec)
    try:
        model = load_body_model(spec)
    except ArticapError as e:
        raise ArticapError(f"{seq.folder / 'body.npz'}: {e}") from None
    if np.asarray(body["body_pose"]).shape[1:] != (3 * model.n_joints,):
        raise ArticapError(f"{seq.folder / 'body.npz'}: body_pose {np.asarray(body['body_pose']).shape} does not fit "
                           f"model {model.name} ({model.n_joints} joints)")
    if len(body["body_valid"]) != seq.frames:
        raise ArticapError(f"{seq.folder / 'body.npz'}: {len(body['body_valid'])} frames, the sequence {seq.frames}; "
                           "solve the body again")
    return model, body


def body_vertices(model, body: dict, rows) -> np.ndarray:
    """(n, V, 3) metres, the posed body mesh at rows (NaN where the body is invalid), in pieces of frames."""
    from articap.solvers.lbs import forward

    rows = np.asarray(rows, dtype=np.int64)
    out = np.full((len(rows), model.n_vertices, 3), np.nan)
    ok = np.flatnonzero(np.asarray(body["body_valid"], bool)[rows])
    for a in range(0, len(ok), 64):
        i = ok[a:a + 64]
        r = rows[i]
        out[i] = forward(model, body["body_pose"][r], body["body_shape"], body["body_trans"][r]).vertices
    return out


def sequence_markers(folder, first_frame: int, frames: int) -> dict | None:
    """markers.npz of a sequence folder aligned to the sequence's rows (by the capture's frame numbers):
    {"positions" (T, M, 3) m NaN where neither seen nor filled, "visible" (T, M), "filled" (T, M),
    "labels" (M,)}; None when the file is absent. Rows the capture does not cover are unseen."""
    path = Path(folder) / MARKERS_NPZ
    if not path.is_file():
        return None
    from articap.pipelines.files.npz import read_npz

    z = read_npz(path)
    if missing := [k for k in ("positions", "visible", "labels") if k not in z]:
        raise ArticapError(f"{path}: lacks {missing}")
    pos, vis, labels = z["positions"], z["visible"].astype(bool), [str(s) for s in z["labels"]]
    filled = z["filled"].astype(bool) if "filled" in z else np.zeros_like(vis)
    first = int(z["first_frame"]) if "first_frame" in z else first_frame
    if pos.ndim != 3 or pos.shape[2] != 3 or vis.shape != pos.shape[:2] or len(labels) != pos.shape[1]:
        raise ArticapError(f"{path}: positions {pos.shape}, visible {vis.shape} and {len(labels)} labels disagree")
    if first == first_frame and len(pos) == frames:   # the rows already: no aligned copy of a long capture
        return {"positions": pos.astype(np.float64, copy=False), "visible": vis, "filled": filled, "labels": labels}
    M = pos.shape[1]
    out = {"positions": np.full((frames, M, 3), np.nan), "visible": np.zeros((frames, M), bool),
           "filled": np.zeros((frames, M), bool), "labels": labels}
    src = np.arange(frames) + (first_frame - first)        # the capture's row of each sequence row
    ok = (src >= 0) & (src < len(pos))
    out["positions"][ok], out["visible"][ok], out["filled"][ok] = pos[src[ok]], vis[src[ok]], filled[src[ok]]
    return out


def _load(seq_dir):
    from articap.pipelines.files.sequence_folder import opened

    seq = opened(seq_dir)
    return seq, seq.object_track, seq.hand_tracks


# -- PLY -------------------------------------------------------------------------------------------

def write_ply_frames(seq_dir, folder, frames=None) -> list[Path]:
    """Write folder/<sequence>_<frame>.ply per frame: the valid hands and object parts of that frame in one
    mesh, vertex-coloured by entity (COLOURS), metres, world frame. <frame> is zero-padded to the width of
    the capture's last frame number, so the names sort in frame order. frames: the capture's own frame
    numbers (an iterable of int) or None for all. Each file is written atomically; a frame where nothing
    is valid is skipped. -> the paths written, in frame order."""
    import trimesh

    from articap.capture.formats.atomic import write_bytes

    seq, track, hands = _load(seq_dir)
    rows = np.arange(seq.frames) if frames is None else np.asarray(list(frames), dtype=np.int64) - seq.first_frame
    if rows.size and (rows.min() < 0 or rows.max() >= seq.frames):
        raise ArticapError(f"{seq.folder}: frames must lie in {seq.first_frame}..{seq.first_frame + seq.frames - 1} "
                           "(the capture's frame numbers)")
    entities = []      # (name, (n, V, 3) posed vertices at rows, faces)
    if track is not None:
        for part, mesh in track.obj.meshes.items():
            R, t = track.part_pose(part)
            v = np.einsum("nij,vj->nvi", R[rows], np.asarray(mesh.vertices, dtype=np.float64)) + t[rows, None]
            entities.append((part, v, np.asarray(mesh.faces)))
    for side, d in hands.items():
        entities.append((side, hand_vertices(d, rows), np.asarray(d.model.faces)))
    body = body_mesh(seq)
    if body is not None:
        entities.append(("body", body_vertices(body[0], body[1], rows), np.asarray(body[0].faces)))
    folder = Path(folder)
    width = len(str(seq.first_frame + seq.frames - 1))
    written = []
    for i, row in enumerate(rows):
        verts, faces, colours, n = [], [], [], 0
        for name, v, f in entities:
            if not np.isfinite(v[i]).all():
                continue
            verts.append(v[i])
            faces.append(f + n)
            colours.append(np.tile(np.round(255 * np.asarray(COLOURS[name])).astype(np.uint8), (len(v[i]), 1)))
            n += len(v[i])
        if not verts:
            continue
        mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces),
                               vertex_colors=np.concatenate(colours), process=False)
        path = folder / f"{seq.name}_{seq.first_frame + int(row):0{width}d}.ply"
        write_bytes(path, mesh.export(file_type="ply"))
        written.append(path)
    return written


# -- glTF building blocks --------------------------------------------------------------------------

class _Gltf:
    """A glTF document being built: one binary buffer, one buffer view per accessor."""

    def __init__(self):
        self.doc = {"asset": {"version": "2.0", "generator": f"articap {__version__}"}, "scene": 0,
                    "scenes": [{"nodes": []}], "nodes": [], "meshes": [], "materials": [], "accessors": [],
                    "bufferViews": [], "skins": [], "animations": [{"name": "sequence", "channels": [],
                                                                    "samplers": []}]}
        self.blob = bytearray()
        self._materials = {}

    def accessor(self, data, kind: str, *, target=None, minmax=False) -> int:
        """Append data (count, ...) float32 / uint8 / uint16 / uint32 as one accessor of type kind."""
        data = np.ascontiguousarray(data)
        comp = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint8): _UBYTE, np.dtype(np.uint16): _USHORT,
                np.dtype(np.uint32): _UINT}[data.dtype]
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": data.nbytes}
        if target is not None:
            view["target"] = target
        self.blob += data.tobytes()
        self.blob += b"\0" * (-len(self.blob) % 4)           # every view starts 4-byte aligned
        self.doc["bufferViews"].append(view)
        acc = {"bufferView": len(self.doc["bufferViews"]) - 1, "componentType": comp, "count": int(len(data)),
               "type": kind}
        if minmax:
            flat = data.reshape(len(data), -1)
            acc["min"], acc["max"] = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def material(self, name: str) -> int:
        if name not in self._materials:
            self.doc["materials"].append({"name": name, "doubleSided": True, "pbrMetallicRoughness": {
                "baseColorFactor": list(COLOURS[name]), "metallicFactor": 0.0, "roughnessFactor": 0.8}})
            self._materials[name] = len(self.doc["materials"]) - 1
        return self._materials[name]

    def mesh(self, name: str, vertices, faces, normals, material: str, extra: dict | None = None) -> int:
        v = np.asarray(vertices, dtype=np.float32)
        idx = np.asarray(faces).astype(np.uint16 if len(v) < 65535 else np.uint32).reshape(-1)
        attributes = {"POSITION": self.accessor(v, "VEC3", target=_ARRAY_BUFFER, minmax=True),
                      "NORMAL": self.accessor(np.asarray(normals, dtype=np.float32), "VEC3", target=_ARRAY_BUFFER)}
        for key, (data, kind) in (extra or {}).items():
            attributes[key] = self.accessor(data, kind, target=_ARRAY_BUFFER)
        prim = {"attributes": attributes, "indices": self.accessor(idx, "SCALAR", target=_ELEMENT_ARRAY_BUFFER),
                "material": self.material(material), "mode": 4}
        self.doc["meshes"].append({"name": name, "primitives": [prim]})
        return len(self.doc["meshes"]) - 1

    def node(self, node: dict, *, root: bool = False) -> int:
        self.doc["nodes"].append(node)
        if root:
            self.doc["scenes"][0]["nodes"].append(len(self.doc["nodes"]) - 1)
        return len(self.doc["nodes"]) - 1

    def channel(self, node: int, path: str, times: int, values, interpolation: str = "LINEAR") -> None:
        anim = self.doc["animations"][0]
        kind = {"rotation": "VEC4", "translation": "VEC3", "scale": "VEC3"}[path]
        anim["samplers"].append({"input": times, "output": self.accessor(np.asarray(values, np.float32), kind),
                                 "interpolation": interpolation})
        anim["channels"].append({"sampler": len(anim["samplers"]) - 1, "target": {"node": node, "path": path}})

    def visibility(self, node: int, visible: np.ndarray, rate: float) -> None:
        """Scale `node` to 0 where visible (T,) is False: STEP keys at row 0 and at every change only,
        half a frame early so that a viewer sampling at a frame's own time (float32 rounding either way)
        gets that frame's value."""
        visible = np.asarray(visible, dtype=bool)
        if visible.all():
            return
        keys = np.concatenate([[0], np.flatnonzero(visible[1:] != visible[:-1]) + 1])
        at = np.maximum(keys - 0.5, 0.0) / rate
        times = self.accessor(at.astype(np.float32), "SCALAR", minmax=True)
        self.channel(node, "scale", times, np.repeat(visible[keys, None].astype(np.float32), 3, axis=1), "STEP")

    def glb(self) -> bytes:
        doc = {k: v for k, v in self.doc.items() if v != []}
        if not self.doc["animations"][0]["channels"]:
            doc.pop("animations", None)
        doc["buffers"] = [{"byteLength": len(self.blob)}]
        js = json.dumps(doc, separators=(",", ":")).encode()
        js += b" " * (-len(js) % 4)
        blob = bytes(self.blob)
        total = 12 + 8 + len(js) + 8 + len(blob)
        return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
                + struct.pack("<I4s", len(blob), b"BIN\0") + blob)


def _held(values: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """values (T, ...) with each row where ok is False replaced by the last ok row before it (the first ok
    row before any): animation channels need finite numbers everywhere, the scale channel hides them."""
    T = len(ok)
    if not ok.any():
        return np.zeros_like(values)
    idx = np.where(ok, np.arange(T), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = np.flatnonzero(ok)[0]
    return values[idx]


def _continuous(q: np.ndarray) -> np.ndarray:
    """Quaternions (T, ..., 4) with signs flipped so that each is in the hemisphere of the one before:
    viewers interpolate between neighbouring keys, and q, -q are the same rotation."""
    if len(q) < 2:
        return q
    flip = np.sign(np.sum(q[1:] * q[:-1], axis=-1))
    flip[flip == 0] = 1
    sign = np.concatenate([np.ones_like(flip[:1]), np.cumprod(flip, axis=0)])
    return q * sign[..., None]


def joint_names(model) -> list[str]:
    """MANO joint names (wrist, index1..3, middle1..3, pinky1..3, ring1..3, thumb1..3); j<n> for other trees."""
    from articap.sim.hands import joint_finger

    if model.n_joints != 16:
        return [f"j{j}" for j in range(model.n_joints)]
    return ["wrist"] + [f"{joint_finger(j)}{(j - 1) % 3 + 1}" for j in range(1, 16)]


def hand_skin(model, shape) -> dict:
    """The glTF skin of a hand or body model with shape coefficients (S,):
    rest (V, 3) float64 m, the shaped template (no pose correctives); joints (J, 3) its rest joints;
    joint_ids (V, K) uint8 and weights (V, K) float32, K = 4 when no vertex has more than 4 LBS weights, else
    8 (two glTF sets, JOINTS_0/WEIGHTS_0 then JOINTS_1/WEIGHTS_1: the open body has up to 7 per vertex, and
    its top 4 alone misplace vertices by up to 2 cm in a seated pose); the heaviest first, renormalised over
    the K kept so the float32 sum is 1; an unused slot: joint 0, weight 0. A viewer that reads only the first
    set and normalises it (three.js does) skins with the top 4. dropped: the largest weight beyond K;
    inverse_bind (J, 4, 4): translation by -joint (rest rotations are the identity)."""
    from articap.solvers.lbs import shaped_rest

    v, J = shaped_rest(model, shape)
    W = np.asarray(model.weights, dtype=np.float64)
    K = 4 if (W > 0).sum(axis=1).max() <= 4 else 8
    order = np.argsort(-W, axis=1, kind="stable")
    if W.shape[1] < K:
        order = np.pad(order, ((0, 0), (0, K - W.shape[1])))
    ids = order[:, :K].copy()
    w = np.take_along_axis(W, ids, axis=1)
    w[:, W.shape[1]:] = 0.0
    dropped = float(np.take_along_axis(W, order[:, K:], axis=1).max()) if W.shape[1] > K else 0.0
    w32 = (w / w.sum(axis=1, keepdims=True)).astype(np.float32)
    w32[:, 0] = np.float32(1) - w32[:, 1:].sum(axis=1, dtype=np.float32)
    ids[w32 == 0] = 0                        # glTF: an unused joint slot names joint 0
    ibm = np.tile(np.eye(4), (len(J[0]), 1, 1))
    ibm[:, :3, 3] = -J[0]
    return {"rest": v[0], "joints": J[0], "joint_ids": ids.astype(np.uint8), "weights": w32,
            "dropped": dropped, "inverse_bind": ibm}


def pose_correctives_max_mm(model, rot, pose, valid) -> float:
    """The largest pose-corrective vertex offset (mm) over the valid frames: |posedirs (R_j - I)|."""
    from articap.geometry.rotations import axis_angle_to_matrix

    P = np.asarray(model.posedirs)
    if not valid.any() or not np.any(P):
        return 0.0
    best = 0.0
    theta = np.concatenate([rot, pose], axis=1)[valid] + model.pose_mean
    for start in range(0, len(theta), 256):
        R = axis_angle_to_matrix(theta[start:start + 256].reshape(-1, model.n_joints, 3))
        feat = (R[:, 1:] - np.eye(3)).reshape(len(R), -1)
        best = max(best, float(np.linalg.norm(np.einsum("vcp,tp->tvc", P, feat), axis=-1).max()))
    return 1e3 * best


def _add_skinned(g: _Gltf, name: str, material: str, model, shape, theta, trans, valid, rows, rate: float,
                 times: int, names) -> float:
    """A skinned mesh node `name` and its joint tree (one node per joint, named `names`); theta (T, 3 J) absolute
    axis-angle (pose_mean added), trans (T, 3) metres, valid (T,) -> the largest weight the top-4 rule dropped."""
    from scipy.spatial.transform import Rotation

    from articap.solvers.lbs import vertex_normals

    skin = hand_skin(model, shape)
    Jn = model.n_joints
    quat = _continuous(Rotation.from_rotvec(_held(theta, valid)[rows].reshape(-1, 3)).as_quat()
                       .reshape(len(rows), Jn, 4))
    root_t = skin["joints"][0] + _held(trans, valid)[rows]
    first = len(g.doc["nodes"])               # joint j is node first + j
    parents = np.asarray(model.parents)
    for j in range(Jn):
        offset = skin["joints"][j] - (skin["joints"][parents[j]] if j else 0.0)
        node = {"name": names[j], "translation": (root_t[0] if j == 0 else offset).tolist(),
                "rotation": quat[0, j].tolist()}
        children = [first + k for k in np.flatnonzero(parents == j)]
        if children:
            node["children"] = [int(c) for c in children]
        g.node(node, root=j == 0)
    for j in range(Jn):
        g.channel(first + j, "rotation", times, quat[:, j])
    g.channel(first, "translation", times, root_t)
    g.visibility(first, valid, rate)
    g.doc["skins"].append({"name": name, "joints": list(range(first, first + Jn)), "skeleton": first,
                           "inverseBindMatrices": g.accessor(np.transpose(skin["inverse_bind"], (0, 2, 1))
                                                             .reshape(Jn, 16).astype(np.float32), "MAT4")})
    normals = vertex_normals(skin["rest"], model.faces)
    sets = {}
    for k in range(skin["weights"].shape[1] // 4):
        sets[f"JOINTS_{k}"] = (np.ascontiguousarray(skin["joint_ids"][:, 4 * k:4 * k + 4]), "VEC4")
        sets[f"WEIGHTS_{k}"] = (np.ascontiguousarray(skin["weights"][:, 4 * k:4 * k + 4]), "VEC4")
    mesh = g.mesh(name, skin["rest"], model.faces, normals, material, sets)
    g.node({"name": name, "mesh": mesh, "skin": len(g.doc["skins"]) - 1}, root=True)
    return skin["dropped"]


def _add_hand(g: _Gltf, side: str, d, rows, rate: float, times: int) -> tuple[float, float]:
    """The hand of HandTrackData d as a skinned mesh and its joint tree; -> (the corrective bound (mm),
    the largest weight dropped)."""
    model = d.model
    theta = np.concatenate([d.rot, d.pose], axis=1) + model.pose_mean
    dropped = _add_skinned(g, f"{side}_hand", side, model, d.shape, theta, d.trans, d.valid, rows, rate, times,
                           [f"{side}_{n}" for n in joint_names(model)])
    return pose_correctives_max_mm(model, d.rot, d.pose, d.valid), dropped


def _add_body(g: _Gltf, model, body: dict, rows, rate: float, times: int) -> tuple[float, float]:
    """The body of body.npz as a skinned mesh (node "body") and its joint tree (body_<joint>); -> (the
    corrective bound (mm), the largest weight dropped)."""
    from articap.solvers.body_fit import joint_names as body_joint_names

    valid = np.asarray(body["body_valid"], bool)
    pose = np.nan_to_num(np.asarray(body["body_pose"], float))
    dropped = _add_skinned(g, "body", "body", model, body["body_shape"], pose + model.pose_mean,
                           np.nan_to_num(np.asarray(body["body_trans"], float)), valid, rows, rate, times,
                           [f"body_{n}" for n in body_joint_names(model)])
    return pose_correctives_max_mm(model, pose[:, :3], pose[:, 3:], valid), dropped


def _add_part(g: _Gltf, part: str, mesh, R, t, valid, rows, rate: float, times: int) -> None:
    from scipy.spatial.transform import Rotation

    eye = np.broadcast_to(np.eye(3), R.shape)
    q = _continuous(Rotation.from_matrix(_held(np.where(valid[:, None, None], R, eye), valid)[rows]).as_quat())
    tt = _held(np.nan_to_num(t), valid)[rows]
    m = g.mesh(part, mesh.vertices, mesh.faces, mesh.vertex_normals, part)
    node = g.node({"name": part, "mesh": m, "rotation": q[0].tolist(), "translation": tt[0].tolist()}, root=True)
    g.channel(node, "rotation", times, q)
    g.channel(node, "translation", times, tt)
    g.visibility(node, valid, rate)


def _add_markers(g: _Gltf, markers: dict, object_labels, rows, rate: float, times: int, body_labels=()) -> None:
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=1, radius=MARKER_RADIUS_M)
    meshes = {}
    body_labels = set(body_labels)
    for kind in ("object marker", "hand marker") + (("body marker",) if body_labels else ()):
        meshes[kind] = g.mesh(kind, sphere.vertices, sphere.faces, sphere.vertex_normals, kind)
    pos = markers["positions"]
    seen = np.isfinite(pos).all(axis=2)
    for m, label in enumerate(markers["labels"]):
        kind = "object marker" if label in object_labels else "body marker" if label in body_labels else "hand marker"
        p = _held(pos[:, m], seen[:, m])[rows]
        node = g.node({"name": f"marker_{label}", "mesh": meshes[kind], "translation": p[0].tolist()}, root=True)
        g.channel(node, "translation", times, p)
        g.visibility(node, seen[:, m], rate)


def glb_bytes(seq, track, hands: dict, markers: dict | None, *, rate: float | None = None,
              body: tuple | None = None) -> bytes:
    """The GLB of a sequence (read_sequence's Sequence, its ObjectTrack or None, {side: HandTrackData},
    sequence_markers' dict or None, body_mesh's (model, body.npz arrays) or None); keyframes at `rate` Hz
    (default: every frame)."""
    T = seq.frames
    if T == 0:
        raise ArticapError(f"{seq.folder}: the sequence has no frames; nothing to export")
    if rate is not None and not (np.isfinite(rate) and rate > 0):
        raise ArticapError(f"GLB export: rate must be a positive number (Hz), got {rate!r}")
    step = 1 if rate is None else max(1, int(round(seq.rate / rate)))
    rows = np.arange(0, T, step)
    if rows[-1] != T - 1:
        rows = np.append(rows, T - 1)          # the animation lasts the whole capture
    g = _Gltf()
    times = g.accessor((rows / seq.rate).astype(np.float32), "SCALAR", minmax=True)
    if track is not None:
        for part, mesh in track.obj.meshes.items():
            R, t = track.part_pose(part)
            _add_part(g, part, mesh, R, t, track.valid, rows, seq.rate, times)
    correctives, dropped = {}, {}
    for side, d in hands.items():
        correctives[side], dropped[side] = _add_hand(g, side, d, rows, seq.rate, times)
    if body is not None:
        correctives["body"], dropped["body"] = _add_body(g, body[0], body[1], rows, seq.rate, times)
    if markers is not None:
        labels = set(track.obj.marker_labels) if track is not None else set()
        body_labels = [str(x) for x in body[1].get("body_labels", ())] if body is not None else ()
        _add_markers(g, markers, labels, rows, seq.rate, times, body_labels)
    g.doc["asset"]["extras"] = {"sequence": seq.name, "first_frame": seq.first_frame, "rate": seq.rate,
                                "keyframe_step": step, "pose_correctives_max_mm": correctives,
                                "top4_weight_dropped": dropped}
    return g.glb()


def write_glb(seq_dir, path, *, rate: float | None = None) -> Path:
    """Write the animated GLB of a solved-sequence folder (module docstring) atomically to `path`.
    rate : keyframes per second (every k-th capture frame, k = round(capture rate / rate)); None: every
    frame. The parts, hands, body and markers absent from the folder are simply not in the file."""
    from articap.capture.formats.atomic import write_bytes

    seq, track, hands = _load(seq_dir)
    markers = sequence_markers(seq.folder, seq.first_frame, seq.frames)
    body = body_mesh(seq)
    if track is None and not hands and markers is None and body is None:
        raise ArticapError(f"{seq.folder}: no object.npz, hands.npz, body.npz or markers.npz; nothing to export")
    path = Path(path)
    write_bytes(path, glb_bytes(seq, track, hands, markers, rate=rate, body=body))
    return path
