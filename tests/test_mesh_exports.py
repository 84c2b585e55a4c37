"""Mesh exports: the GLB read back by a small numpy glTF reader (skinning, node animation, visibility)
matches articap's posed meshes, and so does three.js playing it (when installed: npm install -g three); the
Khronos validator (npm install -g gltf-validator) finds no issue; trimesh loads it; per-frame PLY files hold
the posed meshes."""
import json
import shutil
import struct
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh
from solved_folder import FIRST_FRAME, LEFT_INVALID, OBJECT_INVALID, solved_folder
from tree_models import tree_with_correctives

from articap.pipelines.files.sequence_folder import HandTrackData, load_hand_tracks, load_object_track, read_sequence
from articap.pipelines.outputs.meshes import glb_bytes, hand_skin, write_glb, write_ply_frames

FRAMES = 240
COMPONENT = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}
WIDTH = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return solved_folder(tmp_path_factory.mktemp("seq"), frames=FRAMES, contact=False)


# -- a numpy glTF reader (the test's own, independent of the writer) ---------------------------------

def read_glb(data: bytes):
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data)
    n_json, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON" and n_json % 4 == 0
    doc = json.loads(data[20:20 + n_json])
    n_bin, kind = struct.unpack_from("<I4s", data, 20 + n_json)
    assert kind == b"BIN\0"
    blob = data[28 + n_json:28 + n_json + n_bin]
    assert doc["buffers"][0]["byteLength"] == n_bin

    def accessor(i):
        a = doc["accessors"][i]
        v = doc["bufferViews"][a["bufferView"]]
        assert v["byteOffset"] % 4 == 0
        arr = np.frombuffer(blob, COMPONENT[a["componentType"]], a["count"] * WIDTH[a["type"]],
                            v["byteOffset"] + a.get("byteOffset", 0))
        return arr.reshape(a["count"], -1) if WIDTH[a["type"]] > 1 else arr
    return doc, accessor


def quat_matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def world_matrices(doc, accessor, time):
    """(N, 4, 4) world matrix of every node at `time` (a keyframe time): animation sampled, tree walked."""
    trs = [{"translation": np.array(n.get("translation", [0, 0, 0]), float),
            "rotation": np.array(n.get("rotation", [0, 0, 0, 1]), float),
            "scale": np.array(n.get("scale", [1, 1, 1]), float)} for n in doc["nodes"]]
    for anim in doc.get("animations", []):
        for ch in anim["channels"]:
            s = anim["samplers"][ch["sampler"]]
            t, out = accessor(s["input"]), accessor(s["output"])
            k = np.searchsorted(t, np.float32(time) + np.float32(1e-6), side="right") - 1   # a key, or STEP
            trs[ch["target"]["node"]][ch["target"]["path"]] = out[max(k, 0)].astype(float)
    local = []
    for n in trs:
        m = np.eye(4)
        m[:3, :3] = quat_matrix(n["rotation"]) * n["scale"]
        m[:3, 3] = n["translation"]
        local.append(m)
    world = [None] * len(local)
    parent = {c: i for i, n in enumerate(doc["nodes"]) for c in n.get("children", [])}

    def walk(i):
        if world[i] is None:
            world[i] = local[i] if i not in parent else walk(parent[i]) @ local[i]
        return world[i]
    return np.stack([walk(i) for i in range(len(local))])


def node_vertices(doc, accessor, name, time):
    """World vertices of the mesh node `name` at `time`: skinned when it has a skin, else node-transformed."""
    i = next(k for k, n in enumerate(doc["nodes"]) if n.get("name") == name)
    node = doc["nodes"][i]
    prim = doc["meshes"][node["mesh"]]["primitives"][0]
    v = accessor(prim["attributes"]["POSITION"]).astype(float)
    W = world_matrices(doc, accessor, time)
    vh = np.concatenate([v, np.ones((len(v), 1))], axis=1)
    if "skin" not in node:
        return (vh @ W[i].T)[:, :3]
    skin = doc["skins"][node["skin"]]
    ibm = accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1).astype(float)
    joint_m = W[skin["joints"]] @ ibm                                     # (J, 4, 4)
    sets = [k for k in range(8) if f"JOINTS_{k}" in prim["attributes"]]   # every weight set (a body has two)
    ids = np.concatenate([accessor(prim["attributes"][f"JOINTS_{k}"]).astype(int) for k in sets], axis=1)
    w = np.concatenate([accessor(prim["attributes"][f"WEIGHTS_{k}"]).astype(float) for k in sets], axis=1)
    blended = np.einsum("vk,vkab->vab", w, joint_m[ids])
    return np.einsum("vab,vb->va", blended, vh)[:, :3]


# -- the GLB -----------------------------------------------------------------------------------------

def test_glb_hands_skinned_by_the_reader_match_articaps_posed_vertices(folder, tmp_path):
    path = write_glb(folder, tmp_path / "s.glb")
    doc, accessor = read_glb(path.read_bytes())
    seq = read_sequence(folder)
    hands = load_hand_tracks(seq)
    assert {s["name"] for s in doc["skins"]} == {"left_hand", "right_hand"}
    worst = 0.0
    for side, track in hands.items():
        posed = track.vertices()
        for row in (0, 57, 150, FRAMES - 1):
            got = node_vertices(doc, accessor, f"{side}_hand", row / seq.rate)
            worst = max(worst, np.abs(got - posed[row]).max())
    # the open hand has no pose correctives: float32 rounding only (measured 0.0005 mm); 0.01 mm bound
    assert worst * 1e3 < 0.01
    assert doc["asset"]["extras"]["pose_correctives_max_mm"] == {"left": 0.0, "right": 0.0}


def test_glb_object_parts_follow_the_track_within_1e_5_m(folder, tmp_path):
    doc, accessor = read_glb(write_glb(folder, tmp_path / "s.glb").read_bytes())
    seq = read_sequence(folder)
    track = load_object_track(seq)
    for part in ("base", "moving"):
        posed = track.vertices(part)
        for row in (0, 30, 120, 239):
            got = node_vertices(doc, accessor, part, row / seq.rate)
            np.testing.assert_allclose(got, posed[row], atol=1e-5)      # 0.01 mm


def test_invalid_frames_and_unseen_markers_are_scaled_to_zero(folder, tmp_path):
    doc, accessor = read_glb(write_glb(folder, tmp_path / "s.glb").read_bytes())
    seq = read_sequence(folder)
    names = [n.get("name") for n in doc["nodes"]]

    def scale(name, row):
        W = world_matrices(doc, accessor, row / seq.rate)
        return np.linalg.norm(W[names.index(name)][:3, :3], axis=0).max()
    bad = OBJECT_INVALID[0].start
    assert scale("base", bad) == 0 and scale("moving", bad) == 0 and scale("base", bad - 1) == pytest.approx(1)
    left = LEFT_INVALID[0]
    assert scale("left_wrist", left.start) == 0 and scale("left_wrist", left.stop - 1) == 0
    assert scale("left_wrist", left.stop) == pytest.approx(1) and scale("right_wrist", left.start) == pytest.approx(1)
    with np.load(folder / "markers.npz") as z:
        seen = np.isfinite(z["positions"]).all(axis=2)
        labels = [str(s) for s in z["labels"]]
        pos = z["positions"]
    m = int(np.argmin(seen.sum(axis=0)))                   # the marker missing most
    row_off, row_on = int(np.flatnonzero(~seen[:, m])[0]), int(np.flatnonzero(seen[:, m])[0])
    assert scale(f"marker_{labels[m]}", row_off) == 0 and scale(f"marker_{labels[m]}", row_on) == pytest.approx(1)
    W = world_matrices(doc, accessor, row_on / seq.rate)
    np.testing.assert_allclose(W[names.index(f"marker_{labels[m]}")][:3, 3], pos[row_on, m], atol=1e-6)


def node_with(module):
    """(node, global node_modules folder) when `module` is installed there (npm install -g MODULE), else skip."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip(f"node/npm absent: {module} cannot run")
    root = subprocess.run([npm, "root", "-g"], capture_output=True, text=True).stdout.strip()
    if not (root and (Path(root) / module / "package.json").is_file()):
        pytest.skip(f"{module} is not installed (npm install -g {module}; looked in {root!r})")
    return node, Path(root)


def test_glb_is_valid_for_the_khronos_validator(folder, tmp_path):
    node, root = node_with("gltf-validator")
    script = ("const v=require('gltf-validator');const d=new Uint8Array(require('fs').readFileSync(process.argv[1]));"
              "v.validateBytes(d).then(r=>console.log(JSON.stringify(r.issues)))")
    path = write_glb(folder, tmp_path / "s.glb", rate=30.0)
    out = subprocess.run([node, "-e", script, str(path)], capture_output=True, text=True,
                         env={"NODE_PATH": str(root)}, check=True)
    issues = json.loads(out.stdout)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]


# three.js (a browser glTF viewer's engine) plays the animation and skins the meshes itself
THREE_PLAY = """
import fs from 'fs';
import * as THREE from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
const [,, file, ...times] = process.argv;
const buf = fs.readFileSync(file);
new GLTFLoader().parse(buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength), '', (gltf) => {
  const mixer = new THREE.AnimationMixer(gltf.scene);
  mixer.clipAction(gltf.animations[0]).play();
  const out = {duration: gltf.animations[0].duration, frames: []};
  for (const t of times.map(Number)) {
    mixer.setTime(t);
    gltf.scene.updateMatrixWorld(true);
    const f = {};
    gltf.scene.traverse((o) => {
      if (!o.isMesh) return;
      const pos = o.geometry.attributes.position, v = new THREE.Vector3(), xyz = [];
      for (let i = 0; i < pos.count; i++) {
        v.fromBufferAttribute(pos, i);
        if (o.isSkinnedMesh) o.applyBoneTransform(i, v);
        v.applyMatrix4(o.matrixWorld);
        xyz.push(v.x, v.y, v.z);
      }
      f[o.name] = xyz;
    });
    out.frames.push(f);
  }
  console.log(JSON.stringify(out));
}, (e) => { console.error(e); process.exit(1); });
"""


def test_threejs_plays_the_glb_onto_articaps_posed_meshes(folder, tmp_path):
    node, root = node_with("three")
    (tmp_path / "node_modules").symlink_to(root)              # ES modules ignore NODE_PATH
    (tmp_path / "play.mjs").write_text(THREE_PLAY)
    path = write_glb(folder, tmp_path / "s.glb")
    seq = read_sequence(folder)
    rows = [0, OBJECT_INVALID[0].start, LEFT_INVALID[0].start + 3, FRAMES - 1]
    out = subprocess.run([node, str(tmp_path / "play.mjs"), str(path)] + [str(r / seq.rate) for r in rows],
                         capture_output=True, text=True, check=True, timeout=120)
    played = json.loads(out.stdout)
    assert played["duration"] == pytest.approx((FRAMES - 1) / seq.rate, abs=1e-4)
    track, hands = load_object_track(seq), load_hand_tracks(seq)
    want = {"base": track.vertices("base"), "moving": track.vertices("moving"),
            "left_hand": hands["left"].vertices(), "right_hand": hands["right"].vertices()}
    for k, row in enumerate(rows):
        for name, posed in want.items():
            got = np.asarray(played["frames"][k][name]).reshape(-1, 3)
            if np.isfinite(posed[row]).all():
                np.testing.assert_allclose(got, posed[row], atol=1e-5, err_msg=f"{name} at row {row}")
            else:                                             # hidden: scaled to a point
                assert np.ptp(got, axis=0).max() < 1e-6, f"{name} visible at invalid row {row}"


def test_glb_loads_in_trimesh_and_a_lower_rate_makes_it_smaller(folder, tmp_path):
    full = write_glb(folder, tmp_path / "full.glb")
    low = write_glb(folder, tmp_path / "low.glb", rate=30.0)
    scene = trimesh.load(full)
    assert isinstance(scene, trimesh.Scene) and len(scene.geometry) >= 6    # 2 parts, 2 hands, 2 marker spheres
    doc, accessor = read_glb(low.read_bytes())
    t = accessor(doc["animations"][0]["samplers"][0]["input"])
    assert doc["asset"]["extras"]["keyframe_step"] == 4 and t[-1] == pytest.approx((FRAMES - 1) / 120.0)
    assert low.stat().st_size < 0.6 * full.stat().st_size


def test_dropped_pose_correctives_stay_within_the_bound_the_file_states(rng):
    """A model with pose correctives: the GLB's skin differs from articap's LBS by the correctives only,
    and by no more than the bound the file states (measured: 28.16 mm against a stated 28.31 mm)."""
    from articap.solvers.lbs import forward

    model = tree_with_correctives(rng)
    V = model.n_vertices
    model = replace(model, faces=np.arange(V - V % 3).reshape(-1, 3))     # the tree has points only
    T = 12
    track = HandTrackData(model=model, rot=rng.normal(scale=0.5, size=(T, 3)),
                          pose=rng.normal(scale=0.3, size=(T, 3 * model.n_joints - 3)),
                          trans=rng.normal(scale=0.1, size=(T, 3)), shape=rng.normal(size=model.n_shape),
                          valid=np.ones(T, bool))

    class Seq:
        folder, name, rate, first_frame, frames = "x", "tree", 30.0, 0, T
    doc, accessor = read_glb(glb_bytes(Seq, None, {"right": track}, None))
    stated = doc["asset"]["extras"]["pose_correctives_max_mm"]["right"]
    skin = hand_skin(model, track.shape)
    assert stated > 1.0 and skin["dropped"] == 0                 # at most 4 weights per vertex: correctives only
    posed = forward(model, np.concatenate([track.rot, track.pose], 1), track.shape, track.trans).vertices
    errors = [1e3 * np.linalg.norm(node_vertices(doc, accessor, "right_hand", row / Seq.rate) - posed[row], axis=1).max()
              for row in range(T)]
    assert 0.5 * stated < max(errors) <= stated + 1e-3
    assert np.allclose(skin["weights"].sum(axis=1, dtype=np.float32), 1.0, atol=1e-7)


# -- PLY ---------------------------------------------------------------------------------------------

def test_ply_frames_hold_the_valid_posed_meshes_named_by_capture_frame(folder, tmp_path):
    seq = read_sequence(folder)
    track, hands = load_object_track(seq), load_hand_tracks(seq)
    bad_obj, bad_left = OBJECT_INVALID[0].start, LEFT_INVALID[0].start
    frames = [FIRST_FRAME + r for r in (0, bad_obj, bad_left)]
    paths = write_ply_frames(folder, tmp_path / "meshes", frames)
    assert [p.name for p in paths] == [f"box_use_01_{f}.ply" for f in frames]
    meshes = [trimesh.load(p, process=False) for p in paths]
    n = {k: len(track.obj.meshes[k].vertices) for k in ("base", "moving")}
    n.update({s: hands[s].model.n_vertices for s in hands})
    assert len(meshes[0].vertices) == sum(n.values())
    assert len(meshes[1].vertices) == n["left"] + n["right"]                 # object invalid: hands only
    assert len(meshes[2].vertices) == sum(n.values()) - n["left"]
    want = np.concatenate([track.vertices("base")[0], track.vertices("moving")[0], hands["left"].vertices()[0],
                           hands["right"].vertices()[0]])
    np.testing.assert_allclose(meshes[0].vertices, want, atol=1e-6)
    assert not list((tmp_path / "meshes").glob(".*.part"))
    from articap.errors import ArticapError
    with pytest.raises(ArticapError, match="frames must lie in"):
        write_ply_frames(folder, tmp_path / "meshes", [0])


def test_ply_names_are_zero_padded_to_the_last_frame_number(folder, tmp_path):
    """Frames 0..239: 000 .. 239, so a file browser's (or glob's) order is the frame order."""
    seq = tmp_path / "from_zero"
    shutil.copytree(folder, seq)
    spec = json.loads((seq / "sequence.json").read_text())
    spec["first_frame"] = 0
    (seq / "sequence.json").write_text(json.dumps(spec))
    frames = [0, 7, 95, 100, 239]
    paths = write_ply_frames(seq, tmp_path / "meshes", frames)
    assert [p.name for p in paths] == ["box_use_01_000.ply", "box_use_01_007.ply", "box_use_01_095.ply",
                                       "box_use_01_100.ply", "box_use_01_239.ply"]
    assert sorted(p.name for p in paths) == [p.name for p in paths]
