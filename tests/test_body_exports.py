"""The body in the mesh exports: a folder with body.npz gets the posed body mesh in its PLY frames, equal to the
model's forward pass at the fitted numbers (checked to 0.01 mm on a few frames)."""
import numpy as np
import trimesh

from articap.pipelines.files.body_file import save_body
from articap.pipelines.files.sequence_folder import write_sequence
from articap.pipelines.outputs.meshes import write_ply_frames
from articap.sim.bodies import body_npz, reach_hold_motion
from articap.solvers.lbs import forward
from articap.solvers.open_body import open_body


def test_ply_frames_hold_the_posed_body_to_0_01_mm(tmp_path):
    model = open_body()
    rng = np.random.default_rng(1)
    T = 6
    pose, trans = reach_hold_motion(model, T, 120.0, rng)
    shape = rng.normal(size=model.n_shape)
    truth = {"pose": pose, "trans": trans, "shape": shape,
             "joints": forward(model, pose, shape, trans, vertex_ids=[]).joints}
    arrays = body_npz(model, truth)
    arrays["body_valid"][2] = False
    arrays["body_model_spec"] = np.array("open")
    write_sequence(tmp_path, name="s", rate=120.0, first_frame=1, frames=T)
    save_body(tmp_path, arrays)
    paths = write_ply_frames(tmp_path, tmp_path / "meshes", frames=[1, 3, 4, 6])
    assert [p.name for p in paths] == ["s_1.ply", "s_4.ply", "s_6.ply"]   # frame 3: the body invalid, nothing else
    for p, row in zip(paths, (0, 3, 5)):
        m = trimesh.load(p, process=False)
        want = forward(model, pose[row], shape, trans[row]).vertices
        assert m.vertices.shape == want.shape and len(m.faces) == len(model.faces)
        assert np.abs(m.vertices - want).max() < 1e-5      # 0.01 mm (PLY float32)


def _body_folder(tmp_path, T=8):
    from articap.sim.bodies import body_model, simulate_body

    model, layout = body_model()
    rng = np.random.default_rng(2)
    pose, trans = reach_hold_motion(model, T, 120.0, rng)
    shape = rng.normal(size=model.n_shape)
    stream, truth = simulate_body(model, layout, pose, shape, trans, 120.0, rng, gap_fraction=0.0)
    arrays = body_npz(model, truth)
    arrays["body_valid"][3] = False
    arrays["body_model_spec"] = np.array("open")
    arrays["body_labels"] = np.array(stream.labels, dtype=str)
    write_sequence(tmp_path, name="s", rate=120.0, first_frame=1, frames=T)
    save_body(tmp_path, arrays)
    np.savez(tmp_path / "markers.npz", positions=stream.positions, visible=stream.visible,
             labels=np.array(stream.labels, dtype=str), first_frame=np.int64(1))
    return model, pose, shape, trans, stream


def test_glb_skins_the_body_onto_its_posed_mesh_and_colours_its_markers(tmp_path):
    from test_mesh_exports import node_vertices, read_glb

    from articap.pipelines.outputs.meshes import COLOURS, write_glb

    model, pose, shape, trans, stream = _body_folder(tmp_path)
    doc, accessor = read_glb(write_glb(tmp_path, tmp_path / "s.glb").read_bytes())
    assert sum(n.get("name", "").startswith("body_") for n in doc["nodes"]) == model.n_joints
    for row in (0, 5, 7):
        got = node_vertices(doc, accessor, "body", row / 120.0)
        want = forward(model, pose[row], shape, trans[row]).vertices
        assert np.abs(got - want).max() < 2e-5                   # metres: float32, no pose correctives
    assert np.ptp(node_vertices(doc, accessor, "body", 3 / 120.0), axis=0).max() < 1e-6   # invalid: hidden
    kinds = {m["name"]: m["pbrMetallicRoughness"]["baseColorFactor"] for m in doc["materials"]}
    assert kinds["body marker"] == list(COLOURS["body marker"])
    marker_nodes = [n for n in doc["nodes"] if n.get("name", "").startswith("marker_")]
    assert len(marker_nodes) == len(stream.labels)
    body_mesh = next(i for i, m in enumerate(doc["meshes"]) if m["name"] == "body marker")
    assert all(n["mesh"] == body_mesh for n in marker_nodes)
    assert doc["asset"]["extras"]["pose_correctives_max_mm"]["body"] == 0.0


def test_glb_with_the_body_is_valid_for_the_khronos_validator(tmp_path):
    import json
    import subprocess

    from test_mesh_exports import node_with

    from articap.pipelines.outputs.meshes import write_glb

    node, root = node_with("gltf-validator")
    _body_folder(tmp_path)
    script = ("const v=require('gltf-validator');const d=new Uint8Array(require('fs').readFileSync(process.argv[1]));"
              "v.validateBytes(d).then(r=>console.log(JSON.stringify(r.issues)))")
    path = write_glb(tmp_path, tmp_path / "s.glb")
    out = subprocess.run([node, "-e", script, str(path)], capture_output=True, text=True,
                         env={"NODE_PATH": str(root)}, check=True)
    issues = json.loads(out.stdout)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
