"""Target mesh validation and the surface sampling's weights, spread and determinism."""

import numpy as np
import pytest

from core.errors import PlanInputError
from core.mesh import TargetMesh
from core.sampling import sample_surface, uniform_points
from helpers import box, merge, quad

SQUARE = quad((0, 0, 0), (0, 0, 1), 1.0)


def test_mesh_refuses_nan_coordinates():
    v, f = SQUARE
    v = v.copy()
    v[1, 2] = np.nan
    with pytest.raises(PlanInputError, match="1 vertices with NaN or infinite coordinates"):
        TargetMesh.from_arrays(v, f, name="bad")


def test_mesh_refuses_indices_out_of_range_and_no_faces():
    v, f = SQUARE
    with pytest.raises(PlanInputError, match=r"face indices must lie in \[0, 3\]"):
        TargetMesh.from_arrays(v, f + 1)
    with pytest.raises(PlanInputError, match="mesh 'empty' has no faces"):
        TargetMesh.from_arrays(v, np.zeros((0, 3), int), name="empty")


def test_degenerate_faces_are_dropped_and_counted():
    v, f = SQUARE
    v2 = np.vstack([v, [[5, 5, 5]]])
    f2 = np.vstack([f, [[0, 0, 1], [4, 4, 4], [0, 1, 0]]])
    mesh = TargetMesh.from_arrays(v2, f2)
    assert mesh.degenerate_dropped == 3
    assert len(mesh.faces) == 2
    assert mesh.area == pytest.approx(1.0)
    with pytest.raises(PlanInputError, match="all 2 faces are degenerate"):
        TargetMesh.from_arrays(v2, [[0, 0, 1], [4, 4, 4]])


def test_weights_sum_to_the_area_and_points_lie_on_their_faces():
    mesh = TargetMesh.from_arrays(*box((0, 0, 0), (1, 2, 3)))
    s = sample_surface(mesh, 500, seed=3)
    assert s.weights.sum() == pytest.approx(mesh.area, rel=1e-12)
    assert mesh.area == pytest.approx(2 * (2 + 3 + 6))
    assert np.all(s.weights > 0)
    # each point lies in the plane of its face, with the face's normal
    tri = mesh.vertices[mesh.faces[s.faces]]
    offset = np.einsum("ij,ij->i", s.points - tri[:, 0], mesh.face_normals[s.faces])
    assert np.abs(offset).max() < 1e-12
    np.testing.assert_array_equal(s.normals, mesh.face_normals[s.faces])
    # area-uniform: the weight on each of the six sides is close to that side's area
    side_area = np.bincount(s.faces // 2, weights=s.weights, minlength=6)
    np.testing.assert_allclose(np.sort(side_area), [2, 2, 3, 3, 6, 6], rtol=0.1)


def _min_neighbour_distance(points):
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1)


def test_samples_are_well_spread_compared_with_plain_random():
    mesh = TargetMesh.from_arrays(*SQUARE)          # a sheet: sampled on both sides, each side spread alone
    n = 400
    s = sample_surface(mesh, n, seed=1)
    spacing = np.sqrt(2 * mesh.area / n)
    spread = np.concatenate([_min_neighbour_distance(s.points[s.back == side]) for side in (False, True)])
    plain, _ = uniform_points(mesh, n, np.random.default_rng(1))
    random_spread = _min_neighbour_distance(plain)
    assert spread.min() > 0.6 * spacing            # Poisson-disk-like: no two samples close together
    assert random_spread.min() < 0.2 * spacing     # plain random always has near-duplicates
    assert s.weights.std() / s.weights.mean() < 0.35


def test_sampling_is_deterministic_by_seed():
    mesh = TargetMesh.from_arrays(*merge(SQUARE, quad((0, 0, 1), (0, 1, 0), 0.5)))
    a, b, c = sample_surface(mesh, 200, seed=5), sample_surface(mesh, 200, seed=5), sample_surface(mesh, 200, seed=6)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert not np.array_equal(a.points, c.points)


@pytest.mark.parametrize("count", [0, -5])
def test_sample_count_must_be_positive(count):
    with pytest.raises(PlanInputError, match="samples must be a positive whole number"):
        sample_surface(TargetMesh.from_arrays(*SQUARE), count)


def test_unused_vertices_are_dropped_so_the_bbox_is_the_faces():
    v, f = SQUARE
    v2 = np.vstack([v, [[100.0, 100.0, 100.0]]])        # a loose vertex far away
    mesh = TargetMesh.from_arrays(v2, f)
    assert len(mesh.vertices) == 4
    np.testing.assert_allclose(mesh.bbox_max, v.max(axis=0))
    np.testing.assert_allclose(mesh.vertices[mesh.faces], v[f])
