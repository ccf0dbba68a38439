"""The farthest-point selection shared by the surface sampler and the tripod grid, against brute force."""

import numpy as np
import pytest

from core import sampling
from core.sampling import farthest_point_indices


def brute_force_farthest_points(points, count, start):
    """Plain farthest-point loop over every point: lowest index on ties, the earliest pick owns a point."""
    to_picked = np.full(len(points), np.inf)
    picks = [start]
    while True:
        to_picked = np.minimum(to_picked, ((points - points[picks[-1]]) ** 2).sum(axis=1))
        if len(picks) == count:
            break
        picks.append(int(np.flatnonzero(to_picked == to_picked.max())[0]))
    d2 = ((points[:, None, :] - points[None, picks, :]) ** 2).sum(axis=2)
    owner = np.array([np.flatnonzero(row == row.min())[0] for row in d2])
    return np.array(picks), owner


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("cell", [None, 0.02, 0.1])
def test_matches_brute_force_on_random_points(seed, cell, monkeypatch):
    # A wavy sheet like a surface sample; with cells the later picks measure only nearby cells.
    rng = np.random.default_rng(seed)
    xy = rng.random((4000, 2))
    points = np.column_stack([xy, 0.1 * np.sin(6 * xy[:, 0]) + 0.01 * rng.random(4000)])
    start = int(rng.integers(len(points)))
    measured, within = [], sampling._Grid.within

    def spy(grid, centre, radius):
        out = within(grid, centre, radius)
        measured.append(len(out))
        return out

    monkeypatch.setattr(sampling._Grid, "within", spy)
    indices, owner = farthest_point_indices(points, 400, start, cell=cell)
    assert indices.dtype == np.int64 and indices.shape == (400,) and owner.shape == (4000,)
    expected, expected_owner = brute_force_farthest_points(points, 400, start)
    np.testing.assert_array_equal(indices, expected)
    np.testing.assert_array_equal(owner, expected_owner)
    assert (cell is None) == (not measured) and (cell is None or min(measured) < len(points) / 10)


@pytest.mark.parametrize("cell", [None, 1.0, 2.5])
def test_ties_go_to_the_lowest_index_on_a_lattice(cell):
    # Integer coordinates: squared distances are exact, so many candidates tie at every step.
    g = np.arange(5.0)
    points = np.stack(np.meshgrid(g, g, [0.0, 1.0], indexing="ij"), axis=-1).reshape(-1, 3)
    expected, expected_owner = brute_force_farthest_points(points, 20, 17)
    indices, owner = farthest_point_indices(points, 20, 17, cell=cell)
    np.testing.assert_array_equal(indices, expected)
    np.testing.assert_array_equal(owner, expected_owner)


def test_picking_every_point_owns_each_by_itself_and_reports_steps():
    points = np.random.default_rng(5).normal(size=(70, 3))
    steps = []
    indices, owner = farthest_point_indices(points, 70, 3, cell=0.5, on_step=steps.append)
    assert sorted(indices.tolist()) == list(range(70))
    np.testing.assert_array_equal(owner[indices], np.arange(70))
    assert steps == [0, 32, 64]
