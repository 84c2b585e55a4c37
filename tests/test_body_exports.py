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
