"""Mesh topology for the prepared surfaces (geometry.topology): caps, winding repair, shells, bad input."""
import numpy as np
import pytest
import trimesh

from articap.geometry.topology import SurfaceTopology


def test_two_spheres_are_two_closed_shells_with_their_winding_repaired():
    a = trimesh.creation.icosphere(2, radius=0.03)
    b = a.copy()
    b.apply_translation([0.1, 0, 0])
    faces = np.vstack([a.faces, b.faces[:, ::-1] + len(a.vertices)])   # the second one wound inward
    faces[::7] = faces[::7, ::-1]                                      # and every 7th face flipped
    topo = SurfaceTopology.from_faces(faces, 2 * len(a.vertices), "two spheres")
    assert topo.n_shells == 2 and topo.watertight.all() and not topo.cap_loops and topo.reoriented > 0
    assert set(topo.vertex_shell[:len(a.vertices)]) == {0} and set(topo.vertex_shell[len(a.vertices):]) == {1}
    fixed = trimesh.Trimesh(np.vstack([a.vertices, b.vertices]), topo.faces, process=False)
    assert fixed.is_winding_consistent


def test_wrong_faces_and_vertices_are_refused_naming_the_argument():
    m = trimesh.creation.icosphere(1, radius=0.03)
    with pytest.raises(ValueError, match=r"`faces`.*\(F, 3\), got \(80, 4\)"):
        SurfaceTopology.from_faces(np.c_[m.faces, m.faces[:, :1]], len(m.vertices))
    with pytest.raises(ValueError, match="`faces`"):
        SurfaceTopology.from_faces(m.faces.ravel(), len(m.vertices))   # flat: no longer reshaped silently
    with pytest.raises(ValueError, match=r"`faces`.*`n_vertices`"):
        SurfaceTopology.from_faces(m.faces, len(m.vertices) - 1)
    with pytest.raises(ValueError, match="`faces`"):
        SurfaceTopology.from_faces(np.zeros((0, 3), int), 3)
    topo = SurfaceTopology.from_faces(m.faces, len(m.vertices))
    with pytest.raises(ValueError, match=r"`vertices`.*\(\.\.\., 42, 3\), got \(41, 3\)"):
        topo.with_caps(m.vertices[:-1])
