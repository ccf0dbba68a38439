"""Pairs of points within a radius by cells, and footprint normals, against brute force over all pairs."""

import numpy as np
import pytest

from core.candidates import OPPOSITE, footprint_frames
from core.sampling import NeighbourCells


def brute_pairs(points, radius):
    d = ((points[:, None] - points[None]) ** 2).sum(-1) <= radius * radius
    return sorted(zip(*(x.tolist() for x in np.nonzero(d))))


@pytest.mark.parametrize("flat_axes", [(), (2,), (1, 2)])
@pytest.mark.parametrize("radius", [0.02, 0.1, 0.5])
def test_pairs_are_every_close_pair_once(flat_axes, radius):
    # Flat axes make the grid one or two cells thick, where unguarded neighbour keys would alias.
    rng = np.random.default_rng(len(flat_axes) * 10 + int(radius * 100))
    points = rng.random((700, 3))
    points[:, list(flat_axes)] = 0.0
    cells = NeighbourCells(points, radius)
    found = []
    for i, j in cells.pairs(chunk=97):
        found += zip(i.tolist(), j.tolist())
    assert sorted(found) == brute_pairs(points, radius)          # as a list: no pair twice
    assert cells.candidate_pairs() >= len(found)


@pytest.mark.parametrize("radius", [0.03, 3.0])   # the cell path, and the dense path of a wide footprint
def test_footprint_normals_equal_the_weighted_mean_over_all_pairs(radius):
    rng = np.random.default_rng(4)
    points = rng.random((900, 3))
    normals = rng.normal(size=(900, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    weights = rng.random(900)
    near = ((points[:, None] - points[None]) ** 2).sum(-1) <= radius * radius
    near &= normals @ normals.T > OPPOSITE              # the back of a sheet is not the same surface
    expected = (near * weights[None]) @ normals
    expected /= np.linalg.norm(expected, axis=1)[:, None]
    np.testing.assert_allclose(footprint_frames(points, normals, weights, radius)[0], expected, atol=1e-12)
