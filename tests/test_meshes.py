"""Point-mesh distance and inside tests (geometry.meshes): exact against the naive reference and known solids."""
import numpy as np
import pytest

from articap.geometry.meshes import point_axis_distance, point_mesh_distance, points_inside
from articap.sim.objects import procedural_objects


@pytest.fixture(scope="module")
def objects():
    return procedural_objects()


def test_point_mesh_distance_matches_per_triangle_reference(objects, rng):
    from trimesh.triangles import closest_point

    from articap.geometry.meshes import point_mesh_distance_naive

    mesh = objects["scissors"].object.meshes["moving"]
    P = np.vstack([mesh.vertices.mean(0) + rng.normal(scale=0.05, size=(60, 3)),
                   mesh.vertices[:20] + rng.normal(scale=0.002, size=(20, 3))])  # near vertices and edges too
    best = np.full(len(P), np.inf)
    for tri in mesh.triangles:  # slow, obvious reference (trimesh's own point-triangle code)
        best = np.minimum(best, np.linalg.norm(closest_point(np.repeat(tri[None], len(P), 0), P) - P, axis=1))
    np.testing.assert_allclose(point_mesh_distance_naive(P, mesh), best, atol=1e-12)
    np.testing.assert_allclose(point_mesh_distance(P, mesh), best, atol=1e-12)


def test_points_inside_matches_the_box_itself(rng):
    import trimesh

    box = trimesh.creation.box(extents=(0.2, 0.1, 0.05))
    P = rng.uniform(-0.12, 0.12, (400, 3))
    assert np.array_equal(points_inside(P, box), (np.abs(P) < [0.1, 0.05, 0.025]).all(axis=1))


def test_point_axis_distance_is_the_perpendicular_distance_one_and_many():
    p, d = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 2.0])  # direction need not be unit
    assert point_axis_distance(np.array([3.0, 4.0, -7.0]), p, d) == pytest.approx(5.0)
    pts = np.array([[[1.0, 0.0, 0.0], [0.0, -2.0, 5.0]]] * 3)  # (3, 2, 3) -> (3, 2)
    np.testing.assert_allclose(point_axis_distance(pts, p, d), np.tile([1.0, 2.0], (3, 1)))


def test_wrong_shapes_are_refused_naming_the_argument(objects):
    from articap.geometry.meshes import point_mesh_distance_naive

    mesh = objects["box"].object.meshes["base"]
    bad = np.zeros((3, 2))   # reshaped, this would pass as two points
    for f in (point_mesh_distance, point_mesh_distance_naive, points_inside):
        with pytest.raises(ValueError, match=r"`points`.*\(N, 3\), got \(3, 2\)"):
            f(bad, mesh)
    with pytest.raises(ValueError, match="`points`"):
        point_mesh_distance(np.zeros(3), mesh)   # one point is (1, 3)
    with pytest.raises(ValueError, match="`axis_point`"):
        point_axis_distance(np.zeros((4, 3)), np.zeros(2), np.array([0.0, 0, 1]))
    with pytest.raises(ValueError, match="`axis_direction`"):
        point_axis_distance(np.zeros((4, 3)), np.zeros(3), np.ones((1, 3)))
    with pytest.raises(ValueError, match="`points`"):
        point_axis_distance(np.zeros((4, 2)), np.zeros(3), np.array([0.0, 0, 1]))
