"""Prepared surfaces: exact band-limited signed distance, caps, winding repair, the union of shells."""
import warnings

import numpy as np
import pytest
import trimesh
from conftest import shared_data

from articap.geometry.meshes import point_mesh_distance, points_inside
from articap.geometry.surfaces import posed_surface, signed_distance
from articap.geometry.topology import SurfaceTopology
from articap.solvers.contact import HandSurface, PartSurface
from articap.solvers.open_hand import open_hand

MAX_D = 0.02


def reference(points, mesh, max_d=MAX_D):
    """The slow obvious answer: distance to every near triangle, sign by the winding number."""
    u = point_mesh_distance(points, mesh)
    return np.clip(np.where(points_inside(points, mesh), -u, u), -max_d, max_d)


@pytest.mark.slow
def test_sphere_matches_reference_and_clamps(rng):
    m = trimesh.creation.icosphere(3, radius=0.05)
    surf = posed_surface(SurfaceTopology.from_faces(m.faces, len(m.vertices), "sphere"), m.vertices)
    q = rng.uniform(-0.09, 0.09, (3000, 3))
    d = signed_distance(surf, q, None, MAX_D)
    np.testing.assert_allclose(d, reference(q, m), atol=1e-12)
    assert (d == MAX_D).any() and (d == -MAX_D).any()  # far outside and deep inside are clamped
    # points just off the surface along the vertex normals: the sign at vertices and edges
    v = m.vertices[:200]
    for eps in (1e-7, -1e-7, 1e-4, -1e-4):
        p = v * (1 + eps / 0.05)
        d = signed_distance(surf, p, None, MAX_D)
        assert np.all(np.sign(d) == np.sign(eps))
        np.testing.assert_allclose(d, reference(p, m), atol=1e-15)


def test_open_cylinder_is_capped_like_the_closed_one(rng):
    closed = trimesh.creation.cylinder(radius=0.02, height=0.05, sections=32)  # caps are fans about a centre
    centre = np.argmax(closed.vertices[:, 2] - np.abs(closed.vertices[:, :2]).sum(1))  # the top cap centre
    keep = ~(closed.faces == centre).any(axis=1)
    topo = SurfaceTopology.from_faces(closed.faces[keep], len(closed.vertices), "open cylinder")
    assert len(topo.cap_loops) == 1 and len(topo.cap_loops[0]) == 32 and topo.watertight.all()
    np.testing.assert_allclose(topo.with_caps(closed.vertices)[-1], closed.vertices[centre], atol=1e-12)
    surf = posed_surface(topo, closed.vertices)
    q = rng.uniform(-0.045, 0.045, (3000, 3))
    np.testing.assert_allclose(signed_distance(surf, q, None, MAX_D), reference(q, closed), atol=1e-12)


def test_open_hemisphere_gets_one_cap():
    m = trimesh.creation.icosphere(3, radius=0.03)
    keep = (m.vertices[m.faces][:, :, 2] >= -1e-9).all(axis=1)
    topo = SurfaceTopology.from_faces(m.faces[keep], len(m.vertices), "hemisphere")
    assert len(topo.cap_loops) == 1 and topo.watertight.all() and topo.n_shells == 1
    surf = posed_surface(topo, m.vertices)
    z = np.array([[0, 0, 0.001], [0, 0, 0.015], [0, 0, 0.029], [0, 0, 0.031], [0, 0, -0.002], [0.0, 0.02, 0.01]])
    d = signed_distance(surf, z, None, MAX_D)
    assert (d[[0, 1, 2, 5]] < 0).all() and (d[[3, 4]] > 0).all()
    capped = trimesh.Trimesh(topo.with_caps(m.vertices), topo.faces, process=False)
    assert capped.is_watertight and capped.is_winding_consistent
    np.testing.assert_allclose(d, reference(z, capped), atol=1e-12)


def test_inverted_and_inconsistent_winding_give_the_same_distances(rng):
    m = trimesh.creation.icosphere(2, radius=0.04)
    faces = m.faces.copy()
    faces[::3] = faces[::3, ::-1]  # a third of the faces flipped: inconsistent
    q = rng.uniform(-0.06, 0.06, (1000, 3))
    want = reference(q, m)
    for f in (faces, m.faces[:, ::-1]):  # inconsistent, and consistently inward
        topo = SurfaceTopology.from_faces(f, len(m.vertices), "sphere")
        np.testing.assert_allclose(signed_distance(posed_surface(topo, m.vertices), q, None, MAX_D), want, atol=1e-12)


def test_laptop_meshes_with_inconsistent_winding(rng):
    folder = shared_data("arctic", "objects", "laptop")
    for part in ("bottom", "top"):
        mesh = trimesh.load(folder / f"{part}.obj", process=False)
        surf = PartSurface.from_mesh(mesh, f"laptop {part}")
        fixed = trimesh.Trimesh(mesh.vertices, surf.topo.faces, process=False)
        assert fixed.is_winding_consistent and surf.watertight
        if fixed.volume < 0:
            fixed.invert()
        q = rng.uniform(mesh.bounds[0] - 0.02, mesh.bounds[1] + 0.02, (1500, 3))
        np.testing.assert_allclose(signed_distance(surf.posed, q, None, MAX_D), reference(q, fixed), atol=1e-12)
    assert not trimesh.load(folder / "bottom.obj", process=False).is_winding_consistent


def test_non_watertight_mesh_warns_once_naming_it(rng):
    m = trimesh.creation.box((0.04, 0.04, 0.04))
    fin = np.array([[0.02, 0.02, 0.02], [0.02, -0.02, 0.02]])
    # a fin on one box edge: that edge now has three faces
    a, b = (np.argmin(np.linalg.norm(m.vertices - p, axis=1)) for p in fin)
    v = np.vstack([m.vertices, [0.05, 0.0, 0.05]])
    faces = np.vstack([m.faces, [a, b, len(v) - 1]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        surf = PartSurface.from_mesh(trimesh.Trimesh(v, faces, process=False), "finned box")
    msgs = [str(w.message) for w in caught]
    assert len(msgs) == 1 and msgs[0].startswith("finned box: not watertight")
    q = rng.uniform(-0.03, 0.03, (500, 3))
    d = signed_distance(surf.posed, q, None, MAX_D)
    inside = (np.abs(q) < 0.02).all(axis=1)
    assert (d[inside] < 0).all() and (d[~inside] > 0).all()  # winding number fallback keeps the sign right


@pytest.mark.slow
def test_open_hand_shells_and_union(rng):
    model = open_hand("right")
    hs = HandSurface.from_faces(model.faces, model.n_vertices)
    assert hs.topo.n_shells == 6 and hs.topo.watertight.all() and not hs.topo.cap_loops
    surf = posed_surface(hs.topo, model.v_template)
    q = rng.uniform(model.v_template.min(0) - 0.01, model.v_template.max(0) + 0.01, (2000, 3))
    d, per = signed_distance(surf, q, None, MAX_D, detail=True)
    shells = [trimesh.Trimesh(model.v_template, model.faces[hs.topo.shell_of_face == s], process=False)
              for s in range(6)]
    for s in shells:
        s.remove_unreferenced_vertices()  # the reference's nearest-vertex bound must see this shell only
    want = np.stack([reference(q, s) for s in shells], axis=1)
    np.testing.assert_allclose(per, want, atol=1e-12)
    np.testing.assert_allclose(d, want.min(axis=1), atol=1e-12)
    assert ((per < 0).sum(axis=1) >= 2).any()  # some points lie where a digit overlaps the palm


def test_frames_are_kept_apart(rng):
    model = open_hand("right")
    hs = HandSurface.from_faces(model.faces, model.n_vertices)
    shift = np.array([[0.0, 0, 0], [0.3, 0, 0]])
    surf = posed_surface(hs.topo, model.v_template[None] + shift[:, None])
    q = model.v_template[:50] + 0.001
    d0 = signed_distance(surf, q, np.zeros(50, int), MAX_D)
    d1 = signed_distance(surf, q + shift[1], np.ones(50, int), MAX_D)
    np.testing.assert_allclose(d0, d1, atol=1e-12)
    assert np.abs(signed_distance(surf, q, np.ones(50, int), MAX_D)).min() == MAX_D  # pose 1 is far away


def test_wrong_shapes_are_refused_naming_the_argument():
    import pytest

    from articap.geometry.surfaces import point_groups, signed_distance_blocks

    m = trimesh.creation.icosphere(2, radius=0.05)
    topo = SurfaceTopology.from_faces(m.faces, len(m.vertices), "sphere")
    surf = posed_surface(topo, m.vertices)
    with pytest.raises(ValueError, match=r"`points`.*\(N, 3\), got \(3, 2\)"):
        signed_distance(surf, np.zeros((3, 2)), None, MAX_D)   # reshaped, this would pass as two points
    with pytest.raises(ValueError, match=r"`frames`.*\(4,\), got \(3,\)"):
        signed_distance(surf, np.zeros((4, 3)), np.zeros(3, int), MAX_D)
    with pytest.raises(ValueError, match="`frames`"):
        signed_distance(surf, np.zeros((4, 3)), np.ones(4, int), MAX_D)   # one pose only
    with pytest.raises(ValueError, match="`max_distance`"):
        signed_distance(surf, np.zeros((4, 3)), None, 0.0)
    with pytest.raises(ValueError, match=r"`vertices`.*\(162, 3\) or \(B, 162, 3\), got \(161, 3\)"):
        posed_surface(topo, m.vertices[:-1])
    with pytest.raises(ValueError, match="`points`"):
        point_groups(np.zeros((10, 2)))
    q = np.zeros((2, 10, 3))
    groups = point_groups(q[0])
    with pytest.raises(ValueError, match=r"`points`.*\(n, M, 3\), got \(10, 3\)"):
        signed_distance_blocks(surf, q[0], None, MAX_D, groups)
    with pytest.raises(ValueError, match="`frames`"):
        signed_distance_blocks(surf, q, np.zeros(3, int), MAX_D, groups)
    with pytest.raises(ValueError, match=r"`groups\[0\]`"):
        signed_distance_blocks(surf, q[:, :9], None, MAX_D, groups)   # the groups of 10 points, not 9
    with pytest.raises(ValueError, match=r"`groups\[1\]`"):
        signed_distance_blocks(surf, q, None, MAX_D, (groups[0], groups[1][:-1]))
